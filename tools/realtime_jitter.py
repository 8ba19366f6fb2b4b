"""Real-time scan timing over the virtual CAN bus: the block at 10 ms against the plant
emulator free-running at 10 ms in another thread, for 60 s by default.

    python tools/realtime_jitter.py [--seconds 60] [--period 0.01]

Prints the scan-start lateness (p50, p99, max) and the overruns of the controller loop (and
of the emulator loop), and the bus counters.
"""

import argparse
import threading
import uuid

import can

from plant_sim.model import discretize
from scan_cycle.can.cli import run_realtime_session
from scan_cycle.can.emulator import PlantEmulator
from scan_cycle.config import load_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--period", type=float, default=0.01)
    ap.add_argument("config", nargs="?")
    args = ap.parse_args()
    cfg = load_config(args.config)
    channel = f"jitter-{uuid.uuid4()}"
    plant_bus = can.Bus(interface="virtual", channel=channel, fd=True)
    ctrl_bus = can.Bus(interface="virtual", channel=channel, fd=True)
    emulator = PlantEmulator(plant_bus, discretize(cfg.plant, args.period),
                             cfg.process.operating_point)
    done = threading.Event()
    result = {}
    steps = int(args.seconds / args.period) + 100
    thread = threading.Thread(
        target=lambda: result.update(t=emulator.run_realtime(args.period, steps, done.is_set)),
        daemon=True)
    thread.start()
    try:
        x, timing, counters = run_realtime_session(cfg, ctrl_bus, args.seconds)
    finally:
        done.set()
        thread.join(5.0)
        plant_bus.shutdown()
        ctrl_bus.shutdown()
    e = result.get("t")
    print(f"controller: {timing.scans} scans of {1e3 * timing.period:.1f} ms, "
          f"lateness p50 {1e3 * timing.lateness_p50:.3f} ms, p99 {1e3 * timing.lateness_p99:.3f}"
          f" ms, max {1e3 * timing.lateness_max:.3f} ms, overruns {timing.overruns}")
    if e:
        print(f"emulator:   {e.scans} steps, lateness p50 {1e3 * e.lateness_p50:.3f} ms, "
              f"p99 {1e3 * e.lateness_p99:.3f} ms, max {1e3 * e.lateness_max:.3f} ms, "
              f"overruns {e.overruns}")
    print(f"bus: {counters}")
    print(f"block: status {x.result.status}, phases so far "
          f"{[p['phase'] for p in x.result.phases]}")


if __name__ == "__main__":
    main()
