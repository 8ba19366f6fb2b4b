"""A whole simulated autotune from a Config: plant, block, loop, result and model quality."""

import functools
import math
import time
from dataclasses import dataclass

import numpy as np

from autotuner.function_block import FunctionBlock
from autotuner.result import Model, TuneResult
from plant_sim.conditions import SG_OFFSET, signal_tuple, spike_generator
from plant_sim.model import DiscretePlant, PlantSpec, discretize, measurement_noise
from plant_sim.quality import plant_reference, sopdt_index
from scan_cycle.config import Config
from scan_cycle.process_io import ProcessIO, SimulatedProcess
from scan_cycle.sim_loop import run_simulation
from scan_cycle.stepped import run_stepped
from scan_cycle.trace import Trace

TRACE_SCANS = 1 << 18
"""Scans of trace allocated first (4.5 MB; a paper plant's whole test at h = 0.01 s)."""


@dataclass(frozen=True)
class ExperimentResult:
    config: Config
    result: TuneResult
    trace: Trace | None  # None when run without a trace
    quality: dict  # index I (docs/method.md 8) of each model against the simulated plant
    wall_time_s: float  # the scan loop and its trace [s] (setup and the index I not included)
    scans: int  # scans run


@functools.lru_cache(maxsize=16)
def _discrete_plant(plant: PlantSpec, h: float) -> DiscretePlant:
    """discretize(plant, h), kept for the next experiment on the same plant (a sweep runs
    one plant with many seeds); the loops only read it, their state is a new PlantState."""
    return discretize(plant, h)


def signal_conditions(cfg: Config) -> tuple:
    """The process's signal conditions in the loops' form (plant_sim.conditions): an
    integrating plant's input is cv less the operating point (the output it rests at)."""
    p = cfg.process
    offset = p.operating_point if cfg.plant.integrating else 0.0
    return signal_tuple(p.quantization, p.spike_rate, p.spike_amplitude, p.drift,
                        p.rate_limit, p.backlash, cfg.scan.sample_time, offset)


def _setup(cfg: Config):
    """The simulation's inputs: discrete plant, scan counts, operating point and setpoint
    (the pv at the operating point: 0 for an integrating plant, which rests there)."""
    h = cfg.scan.sample_time
    dplant = _discrete_plant(cfg.plant, h)

    def scans(t: float) -> int:  # (the run ends at max_duration: a later time is never reached)
        return int(round(min(t, cfg.scan.max_duration) / h))

    max_scans = scans(cfg.scan.max_duration)
    u_init = cfg.process.operating_point
    sp = 0.0 if cfg.plant.integrating else cfg.plant.gain * u_init
    start_scan = scans(cfg.scan.start_time)
    post_scans = scans(cfg.scan.post_time)
    load_scan = scans(cfg.process.load_time) if cfg.process.load_step else max_scans
    return dplant, max_scans, u_init, sp, start_scan, post_scans, load_scan


def _index(reference, K, theta, a, b) -> float | None:
    """Index I of an SOPDT model against the plant's reference response; None if invalid."""
    i = sopdt_index(reference, K, theta, a, b)
    return None if math.isnan(i) else i


def _model_index(reference, m: Model | None) -> float | None:
    if m is None or m.a is None or m.b is None:
        return None
    return _index(reference, m.K, m.theta, m.a, m.b)


def model_quality(plant: PlantSpec, r: TuneResult) -> dict:
    """Index I of the models in r against the true plant (None where a model is missing;
    an integrating plant has no step response to compare with)."""
    if plant.integrating:
        return dict.fromkeys(("model", "model_closed_form", "model_refined",
                              "model_record_fit", "model_critical"))
    reference = plant_reference(plant)
    crit = r.model_critical
    critical = None
    if crit is not None and crit["theta_c"] is not None and crit["Tm"] is not None:
        tm = crit["Tm"]
        critical = _index(reference, crit["K"], crit["theta_c"], tm * tm, 2.0 * tm)
    return {
        "model": _model_index(reference, r.model),
        "model_closed_form": _model_index(reference, r.model_closed_form),
        "model_refined": _model_index(reference, r.model_refined),
        "model_record_fit": _model_index(reference, r.model_record_fit),
        "model_critical": critical,
    }


def _block(cfg: Config, u_init: float, sp: float) -> FunctionBlock:
    fb = FunctionBlock(cfg.tuner, cfg.pid)
    fb.settle(u_init, sp)
    return fb


def _grown(a: np.ndarray, n: int) -> np.ndarray:
    """A new array of n elements of a's dtype that starts with a."""
    out = np.empty(n, dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


def _simulate(cfg: Config, setup, trace: bool):
    """The jitted loop on a fresh block and plant; returns (block, trace or None, scans,
    wall time [s]). The trace starts at TRACE_SCANS scans and doubles while the test runs."""
    dplant, max_scans, u_init, sp, start_scan, post_scans, load_scan = setup
    fb = _block(cfg, u_init, sp)
    signal = signal_conditions(cfg)
    ps = dplant.new_state(u_init - signal[SG_OFFSET])
    n_trace = min(max_scans, TRACE_SCANS) if trace else 0
    pv_t, cv_t, ph_t = np.empty(n_trace), np.empty(n_trace), np.empty(n_trace, dtype=np.int8)
    rng = np.random.default_rng(cfg.process.seed)
    loop = np.array([0, max_scans], dtype=np.int64)
    args = (fb.state, fb.tuner_params, fb.pid_params, fb.pid_state, *dplant.kernel_args(ps),
            rng, cfg.process.noise_std, signal, np.array([u_init, u_init]),
            spike_generator(cfg.process.seed), load_scan, cfg.process.load_step, sp, u_init,
            start_scan, post_scans, max_scans)
    t0 = time.perf_counter()
    n = run_simulation(*args, pv_t, cv_t, ph_t, loop)
    while n < loop[1]:  # the trace is full
        n_trace = min(max_scans, 2 * n_trace)
        pv_t, cv_t, ph_t = (_grown(a, n_trace) for a in (pv_t, cv_t, ph_t))
        n = run_simulation(*args, pv_t, cv_t, ph_t, loop)
    tr = None
    if trace:
        tr = Trace.from_arrays(cfg.scan.sample_time, sp, pv_t[:n], cv_t[:n], ph_t[:n])
    return fb, tr, n, time.perf_counter() - t0


def compile_loop(cfg: Config) -> None:
    """Compile (or load from the on-disk cache) the jitted loop for cfg's plant as
    run_experiment calls it, running one scan of it (the kernels depend on the plant's order,
    not on the durations)."""
    dplant, _, u_init, sp, start_scan, post_scans, load_scan = _setup(cfg)
    _simulate(cfg, (dplant, 1, u_init, sp, start_scan, post_scans, load_scan), trace=True)


def run_experiment(cfg: Config, stepped: bool = False, quality: bool = True,
                   process: ProcessIO | None = None, trace: bool = True) -> ExperimentResult:
    """Run the autotune: on the simulated plant with the jitted loop or the stepped Python
    loop, or, given ``process``, through that ProcessIO (e.g. a CAN bus) in the stepped loop.
    The index I is computed against the configured plant. ``trace`` false skips the trace
    (jitted loop only: a batch needs the result alone)."""
    if process is None and not stepped:
        fb, tr, scans, wall = _simulate(cfg, _setup(cfg), trace)
    else:
        dplant, max_scans, u_init, sp, start_scan, post_scans, load_scan = _setup(cfg)
        fb = _block(cfg, u_init, sp)
        t0 = time.perf_counter()
        if process is None:
            noise = measurement_noise(cfg.process.noise_std, cfg.process.seed, max_scans)
            process = SimulatedProcess(dplant, u_init, noise, load_scan, cfg.process.load_step,
                                       signal_conditions(cfg), cfg.process.seed)
        elif hasattr(process, "block"):
            process.block = fb
        tr = run_stepped(fb, process, sp, u_init, start_scan, post_scans, max_scans)
        wall = time.perf_counter() - t0
        scans = len(tr)
    result = fb.result()
    q = model_quality(cfg.plant, result) if quality else {}
    return ExperimentResult(cfg, result, tr, q, wall, scans)
