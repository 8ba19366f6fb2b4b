"""`autotune can` and `autotune plant-emulator`: the block and the plant on a CAN bus."""

import contextlib
import sys
import threading

from .can_io import CanProcessIO, require_can
from .config import Config

FORBIDDEN_INTERFACES = {"udp_multicast"}  # sends through the default route, off the machine


class BusError(RuntimeError):
    """The bus could not be opened or is not allowed; one line for the user."""


def add_bus_arguments(parser) -> None:
    parser.add_argument("config", nargs="?", help="TOML config (see configs/)")
    parser.add_argument("--interface", default="socketcan",
                        help="python-can interface (socketcan, virtual, ...); default socketcan")
    parser.add_argument("--channel", default="vcan0", help="bus channel; default vcan0")


def open_bus(interface: str, channel: str):
    can, _ = require_can()
    if interface in FORBIDDEN_INTERFACES:
        raise BusError(f"interface {interface!r} leaves this machine and is not supported")
    try:
        return can.Bus(interface=interface, channel=channel, fd=True)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"cannot open {interface} bus on {channel!r}: {exc}") from None


class _LoggedIO(CanProcessIO):
    """CanProcessIO that also hands every frame it receives or sends to a python-can logger
    (.asc or .blf, readable by standard CAN tools)."""

    def __init__(self, bus, logger, **kw):
        super().__init__(bus, **kw)
        self.logger = logger

    def _accept(self, msg):
        self.logger.on_message_received(msg)
        return super()._accept(msg)

    def _send(self, frame_id, data):
        super()._send(frame_id, data)
        msg = self.can.Message(arbitration_id=frame_id, data=data, is_fd=True,
                               is_extended_id=False, is_rx=False)
        self.logger.on_message_received(msg)


def warm_up(cfg: Config) -> None:
    """Compile (or load from the cache) the block's kernels before any peer waits on us."""
    from autotuner.function_block import FunctionBlock

    sp = cfg.plant.gain * cfg.process.operating_point
    FunctionBlock(cfg.tuner, cfg.pid).scan(sp, sp)


def run_can(cfg: Config, interface: str, channel: str, log_path: str | None = None,
            emulate: bool = False):
    """The autotune over the bus in lockstep with a plant emulator (another process, or with
    ``emulate`` a thread of this one on its own bus object); returns the ExperimentResult
    (the index I is against the configured plant) and the adapter."""
    from .experiment import run_experiment

    can, _ = require_can()
    warm_up(cfg)
    bus = open_bus(interface, channel)
    with contextlib.ExitStack() as stack:
        stack.callback(bus.shutdown)
        if emulate:
            thread = threading.Thread(target=run_emulator, args=(cfg, interface, channel),
                                      daemon=True)
            thread.start()
            stack.callback(thread.join, 30.0)
        if not emulate:
            print(f"autotune: waiting for the plant on {interface} {channel}", file=sys.stderr,
                  flush=True)
        if log_path:
            logger = can.Logger(log_path)
            stack.callback(logger.stop)
            io = _LoggedIO(bus, logger, lockstep=True, timeout_s=1.0)
        else:
            io = CanProcessIO(bus, lockstep=True, timeout_s=1.0)
        x = run_experiment(cfg, process=io)
        io.send_status(x.result)
    return x, io


def run_emulator(cfg: Config, interface: str, channel: str, timeout_s: float = 20.0,
                 realtime: bool = False, **faults) -> int:
    """Serve the configured plant until the controller stops (lockstep), or free-running at
    the scan period for max_duration (real time); returns the steps made."""
    from plant_sim.model import discretize, measurement_noise

    from .plant_emulator import PlantEmulator

    bus = open_bus(interface, channel)
    try:
        steps = int(round(cfg.scan.max_duration / cfg.scan.sample_time))
        noise = measurement_noise(cfg.process.noise_std, cfg.process.seed, steps + 1)
        emulator = PlantEmulator(bus, discretize(cfg.plant, cfg.scan.sample_time),
                                 cfg.process.operating_point, noise=noise, **faults)
        if realtime:
            return emulator.run_realtime(cfg.scan.sample_time, steps).scans
        return emulator.run_lockstep(steps, timeout_s)
    finally:
        bus.shutdown()


def run_realtime_session(cfg: Config, controller_bus, duration_s: float | None = None,
                         start_s: float | None = None):
    """The block at the scan period against the bus in real time (monotonic clock, absolute
    deadlines) until the test has ended (or duration_s); returns (ExperimentResult, Timing,
    adapter counters). The index I is against the configured plant."""
    import numpy as np

    from autotuner.function_block import FunctionBlock

    from .experiment import ExperimentResult, model_quality
    from .realtime import run_fixed_period
    from .stepped import step_once
    from .trace import Trace

    h = cfg.scan.sample_time
    u0 = cfg.process.operating_point
    sp = cfg.plant.gain * u0
    warm_up(cfg)
    fb = FunctionBlock(cfg.tuner, cfg.pid)
    fb.settle(u0, sp)
    io = CanProcessIO(controller_bus, lockstep=False)
    io.block = fb
    start_scan = int(round((cfg.scan.start_time if start_s is None else start_s) / h))
    n = int(round((cfg.scan.max_duration if duration_s is None else duration_s) / h))
    pv, cv, ph = np.empty(n), np.empty(n), np.empty(n, dtype=np.int8)

    def scan(k):
        pv[k], cv[k] = step_once(fb, io, k, sp, u0, start_scan)
        ph[k] = fb.phase

    def ended():
        return duration_s is None and io.counters.sent > start_scan + 1 and not fb.busy

    timing = run_fixed_period(scan, h, n, stop=ended)
    k = timing.scans
    trace = Trace.from_arrays(h, sp, pv[:k], cv[:k], ph[:k])
    result = fb.result()
    x = ExperimentResult(cfg, result, trace, model_quality(cfg.plant, result), k * h, k)
    return x, timing, io.counters
