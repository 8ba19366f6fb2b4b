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


def _setup(cfg: Config):
    h = cfg.scan.sample_time
    dplant = discretize(cfg.plant, h)
    max_scans = int(round(cfg.scan.max_duration / h))
    noise = measurement_noise(cfg.process.noise_std, cfg.process.seed, max_scans)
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


def run_experiment(cfg: Config, stepped: bool = False, quality: bool = True,
                   process: ProcessIO | None = None) -> ExperimentResult:
    """Run the autotune: on the simulated plant with the jitted loop or the stepped Python
    loop, or, given ``process``, through that ProcessIO (e.g. a CAN bus) in the stepped loop.
    The index I is computed against the configured plant."""
    dplant, max_scans, noise, u_init, sp, start_scan, post_scans, load_scan = _setup(cfg)
    fb = FunctionBlock(cfg.tuner, cfg.pid)
    fb.settle(u_init, sp)
    ps = dplant.new_state(u_init)  # setup, like the discretisation: not in the wall time
    t0 = time.perf_counter()
    if process is not None:
        if hasattr(process, "block"):
            process.block = fb
        trace = run_stepped(fb, process, sp, u_init, start_scan, post_scans, max_scans)
    elif stepped:
        process = SimulatedProcess(dplant, u_init, noise, load_scan, cfg.process.load_step)
        trace = run_stepped(fb, process, sp, u_init, start_scan, post_scans, max_scans)
    else:
        pv_t = np.empty(max_scans)
        cv_t = np.empty(max_scans)
        ph_t = np.empty(max_scans, dtype=np.int64)
        n = run_simulation(
            fb.state,
            fb.tuner_params,
            fb.pid_params,
            fb.pid_state,
            *dplant.kernel_args(ps),
            noise,
            load_scan,
            cfg.process.load_step,
            sp,
            u_init,
            start_scan,
            post_scans,
            pv_t,
            cv_t,
            ph_t,
        )
        trace = Trace.from_arrays(
            cfg.scan.sample_time, np.full(n, sp), pv_t[:n], cv_t[:n], ph_t[:n]
        )
    wall = time.perf_counter() - t0
    result = fb.result()
    q = model_quality(cfg.plant, result) if quality else {}
    return ExperimentResult(cfg, result, trace, q, wall)
