"""`autotune can` and `autotune plant-emulator`: the block and the plant on a CAN bus."""

import contextlib
import dataclasses
import sys
import threading

from scan_cycle.atomic import atomic_path
from scan_cycle.can.adapter import FIRST_FRAME_S, CanProcessIO, require_can
from scan_cycle.can.frames import load_dbc, protected_frames
from scan_cycle.config import Config
from scan_cycle.session import run_realtime, warm_up
from scan_cycle.stepped import ProcessFault

FORBIDDEN_INTERFACES = {"udp_multicast"}  # sends through the default route, off the machine
CONTROLLER_RECEIVES = ("PlantMeasurement",)
EMULATOR_RECEIVES = ("ControllerOutput", "TunerStatus")
EMULATOR_TIMEOUT_S = 20.0  # lockstep: the emulator's longest wait for the controller's frame


class BusError(RuntimeError):
    """The bus could not be opened or is not allowed; one line for the user."""


class NoPeer(BusError):
    """The other side never answered on the bus; one line for the user."""


def add_bus_arguments(parser) -> None:
    parser.add_argument("config", nargs="?", help="TOML config (see configs/)")
    parser.add_argument("--interface", default="socketcan",
                        help="python-can interface (socketcan, virtual, ...); default socketcan")
    parser.add_argument("--channel", default="vcan0", help="bus channel; default vcan0")


def open_bus(interface: str, channel: str, receive: tuple[str, ...] = ()):
    """The bus, with an acceptance filter (the kernel's on socketcan) that passes only the
    DBC frames named in receive, when given: a flood of other traffic then never queues in
    front of them (nor wakes this process)."""
    can, _ = require_can()
    if interface in FORBIDDEN_INTERFACES:
        raise BusError(f"interface {interface!r} leaves this machine and is not supported")
    frames = protected_frames(load_dbc())
    filters = [{"can_id": frames[n].frame_id, "can_mask": 0x7FF, "extended": False}
               for n in receive]
    try:
        return can.Bus(interface=interface, channel=channel, fd=True,
                       can_filters=filters or None)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"cannot open {interface} bus on {channel!r}: {exc}") from None


def _open_log(stack: contextlib.ExitStack, path: str):
    """A python-can logger (format by suffix: .asc, .blf, ...) writing a temporary file beside
    path, renamed over it when the stack closes without an exception."""
    can, _ = require_can()
    tmp = stack.enter_context(atomic_path(path))
    try:
        logger = can.Logger(str(tmp))
    except ValueError as exc:
        raise BusError(f"--log {path}: {exc}") from None
    stack.callback(logger.stop)
    return logger


def run_can(cfg: Config, interface: str, channel: str, log_path: str | None = None,
            emulate: bool = False, wait_s: float = FIRST_FRAME_S, timeout_s: float = 1.0):
    """The autotune over the bus in lockstep with a plant emulator (another process, or with
    ``emulate`` a thread of this one on its own bus object): waits up to wait_s [s] for the
    plant's first frame (NoPeer), then each scan up to timeout_s [s] for its measurement.
    Returns the ExperimentResult (the index I is against the configured plant) and the
    adapter; a bus error ends the test with io_fault (adapter.counters.fault)."""
    from scan_cycle.experiment import model_quality, run_experiment

    warm_up(cfg)
    bus = open_bus(interface, channel, CONTROLLER_RECEIVES)
    with contextlib.ExitStack() as stack:
        stack.callback(bus.shutdown)
        logger = _open_log(stack, log_path) if log_path else None
        thread = None
        if emulate:
            thread = threading.Thread(target=_emulator_thread, args=(cfg, interface, channel),
                                      daemon=True)
            thread.start()
        else:
            print(f"autotune: waiting for the plant on {interface} {channel}", file=sys.stderr,
                  flush=True)
        io = CanProcessIO(bus, lockstep=True, timeout_s=timeout_s, listener=logger)
        if not io.wait_for_plant(wait_s):
            raise NoPeer(f"no plant answered on {interface} {channel} within {wait_s:g} s")
        x = run_experiment(cfg, process=io, quality=False)
        with contextlib.suppress(ProcessFault):  # the fault is in io.counters already
            io.send_status(x.result)  # first: the emulator stops on it
        if thread is not None and io.counters.fault is None:
            thread.join(30.0)
    return dataclasses.replace(x, quality=model_quality(cfg.plant, x.result)), io


def _emulator_thread(cfg: Config, interface: str, channel: str) -> None:
    with contextlib.suppress(BusError):  # the controller reports its own side
        run_emulator(cfg, interface, channel)


def run_emulator(cfg: Config, interface: str, channel: str,
                 timeout_s: float = EMULATOR_TIMEOUT_S, realtime: bool = False, **faults):
    """Serve the configured plant until the controller stops (lockstep), or free-running at
    the scan period for max_duration (real time); returns the PlantEmulator (steps ``k``,
    ``counters``, ``ended``). NoPeer when no controller frame came within timeout_s [s]."""
    from plant_sim.model import discretize, measurement_noise
    from scan_cycle.can.emulator import PlantEmulator

    bus = open_bus(interface, channel, EMULATOR_RECEIVES)
    try:
        steps = int(round(cfg.scan.max_duration / cfg.scan.sample_time))
        noise = measurement_noise(cfg.process.noise_std, cfg.process.seed, steps + 1)
        emulator = PlantEmulator(bus, discretize(cfg.plant, cfg.scan.sample_time),
                                 cfg.process.operating_point, noise=noise, **faults)
        if realtime:
            emulator.run_realtime(cfg.scan.sample_time, steps)
        else:
            emulator.run_lockstep(steps, timeout_s)
    finally:
        bus.shutdown()
    if emulator.ended == "timeout" and emulator.k == 0:
        raise NoPeer(f"no controller answered on {interface} {channel} within {timeout_s:g} s")
    return emulator


def run_realtime_session(cfg: Config, controller_bus, duration_s: float | None = None,
                         start_s: float | None = None, wait_s: float = FIRST_FRAME_S):
    """The block at the scan period against the bus in real time (scan_cycle.session) from
    the plant's first frame (NoPeer after wait_s [s]) until the test has ended (or
    duration_s, or a bus error: io_fault); returns (ExperimentResult, Timing, adapter
    counters). The index I is against the configured plant."""
    warm_up(cfg)
    io = CanProcessIO(controller_bus, lockstep=False, timeout_s=0.5 * cfg.scan.sample_time)
    if not io.wait_for_plant(wait_s):
        raise NoPeer(f"no plant answered within {wait_s:g} s")
    x, timing = run_realtime(cfg, io, duration_s, start_s)
    return x, timing, io.counters
