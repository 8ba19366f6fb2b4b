"""Real-time scan timing over OPC UA on 127.0.0.1: the block at the config's sample time
against the plant emulator's server free-running at the same period in another thread.

    python tools/opcua_jitter.py [CONFIG] [--seconds 60] [--port 48400]

Prints the scan-start lateness (p50, p99, max) and the overruns of the controller loop, and
the client's counters (stale scans: scans whose step count had not moved).
"""

import argparse
import dataclasses
import threading

from plant_sim.model import discretize
from scan_cycle.config import load_config
from scan_cycle.emulated_plant import EmulatedPlant
from scan_cycle.opcua.cli import run_opcua, settings_of
from scan_cycle.opcua.emulator import OpcUaPlantEmulator


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--port", type=int, default=48400)
    args = ap.parse_args()
    cfg = load_config(args.config)
    h = cfg.scan.sample_time
    settings = settings_of(cfg, f"opc.tcp://127.0.0.1:{args.port}")
    sim = EmulatedPlant(discretize(cfg.plant, h), cfg.process.operating_point)
    em = OpcUaPlantEmulator(sim, settings, settings.endpoint,
                            cfg.plant.gain * cfg.process.operating_point)
    steps = int(args.seconds / h) + 1000
    thread = threading.Thread(target=em.run, args=(steps, 20.0, True, h), daemon=True)
    thread.start()
    em.ready.wait(60.0)
    cfg = dataclasses.replace(cfg, scan=dataclasses.replace(cfg.scan, max_duration=args.seconds))
    try:
        x, io, timing = run_opcua(cfg, settings, realtime=True, wait_s=30.0, quiet=True)
    finally:
        em.stop()
        thread.join(10.0)
    print(f"controller: {timing.scans} scans of {1e3 * timing.period:.1f} ms, "
          f"lateness p50 {1e3 * timing.lateness_p50:.3f} ms, p99 {1e3 * timing.lateness_p99:.3f}"
          f" ms, max {1e3 * timing.lateness_max:.3f} ms, overruns {timing.overruns}")
    print(f"client: {io.counters}")
    print(f"block: status {x.result.status}, phases so far "
          f"{[p['phase'] for p in x.result.phases]}")


if __name__ == "__main__":
    main()
