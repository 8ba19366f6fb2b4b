"""`autotune opcua` and `autotune plant-emulator --opcua-server`: the block and the plant
on the two sides of an OPC UA session."""

import dataclasses
import sys

from scan_cycle.config import Config, ConfigError
from scan_cycle.opcua.settings import DEFAULT_ENDPOINT, OpcUaConfig, check_opcua
from scan_cycle.session import run_realtime, warm_up

FIRST_ANSWER_S = 120.0  # how long the controller waits for the server to come up [s]
EMULATOR_TIMEOUT_S = 20.0  # lockstep: the emulator's longest wait for the next cv write [s]


def settings_of(cfg: Config, endpoint: str | None = None, **nodes) -> OpcUaConfig:
    """The config's [opcua] settings with the command line's endpoint and node ids (those
    given, not None), checked together (ConfigError)."""
    changes = {k: v for k, v in nodes.items() if v is not None}
    if endpoint is not None:
        changes["endpoint"] = endpoint
    s = dataclasses.replace(cfg.opcua, **changes)
    check_opcua(s, ConfigError)
    return s


def run_opcua(cfg: Config, settings: OpcUaConfig, realtime: bool = False,
              wait_s: float = FIRST_ANSWER_S, quiet: bool = False):
    """The autotune through the server of settings.endpoint: in lockstep the stepped loop
    as fast as the plant answers, in real time at the scan period. Returns (ExperimentResult,
    adapter, Timing or None); an I/O fault ends the test with io_fault
    (adapter.counters.fault), the status node gets the block's error id if it still can
    (else adapter.counters.status_error)."""
    from scan_cycle.experiment import model_quality, run_experiment
    from scan_cycle.opcua.adapter import OpcUaProcessIO

    if not realtime and not settings.step:
        raise ConfigError("[opcua] lockstep needs the step node (or run with --realtime)")
    warm_up(cfg)
    io = OpcUaProcessIO(settings, lockstep=not realtime)
    if not quiet:
        print(f"autotune: connecting to {settings.endpoint}", file=sys.stderr, flush=True)
    io.connect(wait_s)
    timing = None
    try:
        if realtime:
            x, timing = run_realtime(cfg, io)
        else:
            x = run_experiment(cfg, process=io, quality=False)
            x = dataclasses.replace(x, quality=model_quality(cfg.plant, x.result))
        io.send_status(x.result)
    finally:
        io.close()
    return x, io, timing


def run_plant_server(cfg: Config, settings: OpcUaConfig, endpoint: str | None = None,
                     realtime: bool = False, timeout_s: float = EMULATOR_TIMEOUT_S,
                     bad_status_after: int | None = None, wrong_type_after: int | None = None,
                     first_wait_s: float | None = None, **faults):
    """Serve the configured plant at endpoint (default: settings.endpoint) until the
    controller's status (or no cv write for timeout_s [s]): one step per cv write
    (lockstep), or at the scan period for max_duration at most (real time);
    returns the OpcUaPlantEmulator (``k``, ``ended``, ``fault``). faults: those of
    scan_cycle.emulated_plant; first_wait_s [s]: the wait for the first cv write (lockstep,
    default 120 s)."""
    from plant_sim.model import discretize, measurement_noise
    from scan_cycle.emulated_plant import EmulatedPlant
    from scan_cycle.opcua.emulator import OpcUaPlantEmulator

    if settings.secure and not (settings.server_certificate and settings.server_private_key):
        raise ConfigError("[opcua] the emulator's security policy needs server_certificate "
                          "and server_private_key")
    h = cfg.scan.sample_time
    steps = int(round(cfg.scan.max_duration / h))
    noise = measurement_noise(cfg.process.noise_std, cfg.process.seed, steps + 1)
    sim = EmulatedPlant(discretize(cfg.plant, h), cfg.process.operating_point, noise, **faults)
    em = OpcUaPlantEmulator(sim, settings, endpoint or settings.endpoint or DEFAULT_ENDPOINT,
                            cfg.plant.gain * cfg.process.operating_point,
                            bad_status_after=bad_status_after,
                            wrong_type_after=wrong_type_after)
    wait = {} if first_wait_s is None else {"first_wait_s": first_wait_s}
    em.run(steps, timeout_s, realtime=realtime, period=h, **wait)
    return em
