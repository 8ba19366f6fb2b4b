"""A whole simulated autotune from a Config: plant, block, loop, result and model quality."""

import time
from dataclasses import dataclass

import numpy as np

from autotuner.function_block import FunctionBlock
from autotuner.result import Model, TuneResult
from plant_sim.model import PlantError, PlantSpec, discretize, measurement_noise
from plant_sim.quality import quality_index, sopdt

from .config import Config
from .process_io import ProcessIO, SimulatedProcess
from .sim_loop import run_simulation
from .stepped import run_stepped
from .trace import Trace

NOISE_BLOCK_SCANS = 1 << 18  # 2621 s at h = 0.01 s: longer than a whole test of plant 4


@dataclass(frozen=True)
class ExperimentResult:
    config: Config
    result: TuneResult
    trace: Trace
    quality: dict  # index I (METHOD.md) of each model against the simulated plant
    wall_time_s: float  # the scan loop and its trace [s] (setup and the index I not included)

    @property
    def scans(self) -> int:
        return len(self.trace)


def _setup(cfg: Config, noise_scans: int | None = None):
    """The simulation's inputs; the noise for max_scans (or the first noise_scans) scans."""
    h = cfg.scan.sample_time
    dplant = discretize(cfg.plant, h)
    max_scans = int(round(cfg.scan.max_duration / h))
    n_noise = max_scans if noise_scans is None else noise_scans
    noise = measurement_noise(cfg.process.noise_std, cfg.process.seed, n_noise)
    u_init = cfg.process.operating_point
    sp = cfg.plant.gain * u_init
    start_scan = int(round(cfg.scan.start_time / h))
    post_scans = int(round(cfg.scan.post_time / h))
    load_scan = int(round(cfg.process.load_time / h)) if cfg.process.load_step else max_scans
    return dplant, max_scans, noise, u_init, sp, start_scan, post_scans, load_scan


def _model_index(plant: PlantSpec, m: Model | None) -> float | None:
    if m is None or m.a is None or m.b is None:
        return None
    try:
        return quality_index(plant, sopdt(m.K, m.theta, a=m.a, b=m.b))
    except PlantError:
        return None


def model_quality(plant: PlantSpec, r: TuneResult) -> dict:
    """Index I of the models in r against the true plant (None where a model is missing)."""
    crit = r.model_critical
    critical = None
    if crit["theta_c"] is not None and crit["Tm"] is not None:
        critical = quality_index(
            plant, sopdt(crit["K"], crit["theta_c"], T1=crit["Tm"], T2=crit["Tm"])
        )
    return {
        "model": _model_index(plant, r.model),
        "model_closed_form": _model_index(plant, r.model_closed_form),
        "model_refined": _model_index(plant, r.model_refined),
        "model_critical": critical,
    }


def _block(cfg: Config, u_init: float, sp: float) -> FunctionBlock:
    fb = FunctionBlock(cfg.tuner, cfg.pid)
    fb.settle(u_init, sp)
    return fb


def _simulate(cfg: Config, setup, noise: np.ndarray, n_max: int):
    """The jitted loop for at most n_max scans on a fresh block and plant; returns (block,
    trace, wall time [s])."""
    dplant, _, _, u_init, sp, start_scan, post_scans, load_scan = setup
    fb = _block(cfg, u_init, sp)
    ps = dplant.new_state(u_init)
    pv_t, cv_t, ph_t = np.empty(n_max), np.empty(n_max), np.empty(n_max, dtype=np.int64)
    t0 = time.perf_counter()
    n = run_simulation(
        fb.state, fb.tuner_params, fb.pid_params, fb.pid_state, *dplant.kernel_args(ps),
        noise, load_scan, cfg.process.load_step, sp, u_init, start_scan, post_scans,
        pv_t, cv_t, ph_t,
    )
    trace = Trace.from_arrays(cfg.scan.sample_time, np.full(n, sp), pv_t[:n], cv_t[:n],
                              ph_t[:n])
    return fb, trace, time.perf_counter() - t0


def run_experiment(cfg: Config, stepped: bool = False, quality: bool = True,
                   process: ProcessIO | None = None) -> ExperimentResult:
    """Run the autotune: on the simulated plant with the jitted loop or the stepped Python
    loop, or, given ``process``, through that ProcessIO (e.g. a CAN bus) in the stepped loop.
    The index I is computed against the configured plant.

    The jitted loop first runs with noise drawn for NOISE_BLOCK_SCANS scans (max_duration
    is usually far longer than the test) and reruns with all of it only if the test outlives
    them: the generator gives the same first samples either way, so the result is the same."""
    if process is None and not stepped:
        first = min(NOISE_BLOCK_SCANS, int(round(cfg.scan.max_duration / cfg.scan.sample_time)))
        setup = _setup(cfg, first)
        fb, trace, wall = _simulate(cfg, setup, setup[2], first)
        if len(trace) == first and first < setup[1]:
            setup = _setup(cfg)
            fb, trace, wall = _simulate(cfg, setup, setup[2], setup[1])
    else:
        dplant, max_scans, noise, u_init, sp, start_scan, post_scans, load_scan = _setup(cfg)
        fb = _block(cfg, u_init, sp)
        t0 = time.perf_counter()
        if process is None:
            process = SimulatedProcess(dplant, u_init, noise, load_scan, cfg.process.load_step)
        elif hasattr(process, "block"):
            process.block = fb
        trace = run_stepped(fb, process, sp, u_init, start_scan, post_scans, max_scans)
        wall = time.perf_counter() - t0
    result = fb.result()
    q = model_quality(cfg.plant, result) if quality else {}
    return ExperimentResult(cfg, result, trace, q, wall)
