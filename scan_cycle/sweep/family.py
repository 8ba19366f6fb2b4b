"""The plant family's experiments: a Config per plant (plant_sim.family), and one plant's
benchmark rows: the whole simulated autotune at each noise level, the index I_ar of the model
used for tuning against the best SOPDT approximation's I_best, the closed-loop stability and
Ms of the returned PID on the true plant, and the test length in ultimate periods.
"""

import math
import multiprocessing
import sys
import time

from threadpoolctl import threadpool_limits

from autotuner.phases import RELAY_DELAY_SCANS
from autotuner.settings import PidSettings, TunerSettings
from plant_sim.family import FamilyPlant, in_time_units
from plant_sim.model import PlantError
from plant_sim.reference import ar_index, ar_reference, best_sopdt, ultimate_period
from plant_sim.robustness import RobustnessError, loop_robustness
from scan_cycle.config import Config, ProcessConfig, ScanConfig
from scan_cycle.experiment import run_experiment
from scan_cycle.sweep.engine import run_status

NAN = math.nan
NOISE_FRACTIONS = (0.0, 0.01)  # of |K B|: noise-free and 1 % white noise
DERIV_FILTER = 10.0  # N of the block's derivative filter Td/N (PidSettings.deriv_filter)

PHASE_GROUPS = {  # the test's parts reported in Tu: group -> the block's phases
    "freeze": ("freeze",),
    "pretest": ("gain_pretest", "dead_time"),
    "relay1": ("relay1", "sat_relay1"),
    "relay2": ("relay2", "sat_relay2"),
    "rest": ("compute", "refine", "fit", "tune"),
}

COLUMNS = (
    "plant", "family", "shape", "noise_fraction", "noise_std", "seed",
    "K_true", "Tar", "delay", "h", "B", "u0", "Tu", "Tu_source",
    "status", "error", "warnings", "form", "K", "theta", "a", "b", "Kp", "Ti", "Td",
    "I_ar", "I_best", "I_ratio", "best_K", "best_theta", "best_a", "best_b",
    "stable", "Ms", "test_s", "test_Tu", *(f"{g}_Tu" for g in PHASE_GROUPS), "scans",
)


def family_config(fp: FamilyPlant, noise_fraction: float = 0.0, profile: str = "short") -> Config:
    """The experiment of plant fp as a user would set it up (plant_sim.family), with white
    measurement noise of noise_fraction |K B| [pv units] from the plant's noise seed, and the
    test profile ([autotune] profile)."""
    h = fp.sample_time
    scan = ScanConfig(sample_time=h, max_duration=fp.max_duration, start_time=fp.start_time)
    process = ProcessConfig(noise_std=noise_fraction * fp.kb, seed=fp.seed,
                            operating_point=fp.operating_point)
    tuner = TunerSettings(sample_time=h, relay_amplitude=fp.relay_amplitude,
                          freeze_time=fp.freeze_time, steady_window=fp.steady_window,
                          pretest_timeout=fp.pretest_timeout, profile=profile)
    # the loop's settings before the test: a cautious PI with the plant's sign
    pid = PidSettings(kp=0.5 / fp.gain, ti=fp.tar, deriv_filter=DERIV_FILTER,
                      out_min=fp.out_min, out_max=fp.out_max)
    return Config(scan, fp.plant, process, tuner, pid, source=fp.name)


def _f(v) -> float:
    return NAN if v is None else float(v)


def duration_of_test(result) -> float:
    """Time from the start of the first phase of the test to the end of the last [s]."""
    if not result.phases:
        return NAN
    start = min(p["start_s"] for p in result.phases)
    return max(p["start_s"] + p["duration_s"] for p in result.phases) - start


def phase_lengths(result, tu: float) -> dict:
    """{"<group>_Tu": time the test spent in that group of phases (PHASE_GROUPS) [Tu]}."""
    spent = dict.fromkeys(PHASE_GROUPS, 0.0)
    for p in result.phases:
        for group, names in PHASE_GROUPS.items():
            if p["phase"] in names:
                spent[group] += p["duration_s"]
    ok = math.isfinite(tu) and tu > 0.0
    return {f"{g}_Tu": (v / tu if ok else NAN) for g, v in spent.items()}


def plant_ultimate_period(fp: FamilyPlant) -> tuple[float, str]:
    """(Tu [s], source) of fp at its sample time (plant_sim.reference.ultimate_period, with
    the delay the block gives a relay that cycles on the sampling)."""
    return ultimate_period(fp.plant, fp.sample_time, RELAY_DELAY_SCANS * fp.sample_time)


def plant_rows(fp: FamilyPlant, noise_fractions=NOISE_FRACTIONS,
               profile: str = "short") -> list[dict]:
    """One row per noise level (fractions of |K B|) for plant fp (never raises for a bad
    run: a crash is a row with error ``exception: ...``)."""
    reference = ar_reference(fp.plant)
    try:
        best = best_sopdt(fp.plant, reference)
    except (ValueError, FloatingPointError):  # no fit: the rows go on without I_best
        best = dict.fromkeys(("K", "theta", "a", "b", "I"), NAN)
    tu, tu_source = plant_ultimate_period(fp)
    rows = []
    for frac in noise_fractions:
        cfg = family_config(fp, frac, profile)
        row = dict.fromkeys(COLUMNS, NAN)
        row.update(plant=fp.name, family=fp.family, shape=fp.shape, noise_fraction=frac,
                   noise_std=cfg.process.noise_std, seed=fp.seed, K_true=fp.gain, Tar=fp.tar,
                   delay=fp.plant.delay, h=fp.sample_time, B=fp.relay_amplitude,
                   u0=fp.operating_point, Tu=tu, Tu_source=tu_source, status="error",
                   error="", warnings="", form="", I_best=best["I"], best_K=best["K"],
                   best_theta=best["theta"], best_a=best["a"], best_b=best["b"],
                   stable="", scans=0)
        rows.append(row)
        try:
            x = run_experiment(cfg, quality=False, trace=False)
        except PlantError as exc:
            row["error"] = f"plant_invalid: {exc}"
            continue
        except Exception as exc:  # one bad row, not a lost benchmark
            row["error"] = f"exception: {type(exc).__name__}: {exc}"
            continue
        r = x.result
        row.update(scans=x.scans, warnings="+".join(w["name"] for w in r.warnings),
                   test_s=duration_of_test(r))
        row["test_Tu"] = row["test_s"] / tu if math.isfinite(tu) else NAN
        row.update(phase_lengths(r, tu))
        row["status"], row["error"] = run_status(r)
        if row["status"] != "done" or r.model is None:
            continue
        m = r.model
        row.update(form=m.form, K=_f(m.K), theta=_f(m.theta), a=_f(m.a), b=_f(m.b),
                   Kp=_f(r.pid["Kp"]), Ti=_f(r.pid["Ti"]), Td=_f(r.pid["Td"]))
        row["I_ar"] = ar_index(reference, m.K, m.theta, m.a, m.b)
        row["I_ratio"] = row["I_ar"] / best["I"] if best["I"] > 0.0 else NAN  # NaN > 0: False
        # in the time t/Tar (the PID's times too): the same loop, with the polynomials of a
        # high-order plant at a long or short time scale well conditioned; the sampled loop,
        # with the hold's delay h/2
        unit, tar = in_time_units(fp.plant, fp.tar), fp.tar
        try:
            rob = loop_robustness(unit.num, unit.den, unit.delay + 0.5 * fp.sample_time / tar,
                                  row["Kp"], row["Ti"] / tar, row["Td"] / tar, DERIV_FILTER)
        except RobustnessError as exc:  # no verdict: the row says why, stable stays empty
            row["warnings"] = "+".join(filter(None, (row["warnings"], f"robustness: {exc}")))
            continue
        row.update(stable=rob["stable"], Ms=rob["Ms"])
    return rows


_NOISE: tuple = NOISE_FRACTIONS
_PROFILE = "short"


def _init(noise: tuple, profile: str) -> None:
    global _NOISE, _PROFILE
    _NOISE = noise
    _PROFILE = profile
    threadpool_limits(1, user_api="blas")


def _task(item):
    i, fp = item
    return i, plant_rows(fp, _NOISE, _PROFILE)


def run_family(plants: list, noise=NOISE_FRACTIONS, workers: int = 1,
               progress: bool = True, profile: str = "short") -> tuple[list[dict], float]:
    """plant_rows of every plant on ``workers`` processes: (the rows in plant order, noise
    level by noise level within a plant; wall time [s]). The first plant runs here, so forked
    workers inherit its compiled kernels; progress goes to stderr every tenth of the plants."""
    t0 = time.perf_counter()
    results: dict[int, list] = {}
    step = max(1, len(plants) // 10)

    def report():
        n = len(results)
        if progress and (n % step == 0 or n == len(plants)):
            print(f"  {n}/{len(plants)} plants, {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr, flush=True)

    items = list(enumerate(plants))
    with threadpool_limits(1, user_api="blas"):
        _init(tuple(noise), profile)
        for item in items[:1] if workers > 1 else items:
            results[item[0]] = _task(item)[1]
            report()
        if workers > 1 and len(items) > 1:
            method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
            ctx = multiprocessing.get_context(method)
            with ctx.Pool(workers, initializer=_init, initargs=(tuple(noise), profile)) as pool:
                for i, rows in pool.imap_unordered(_task, items[1:]):
                    results[i] = rows
                    report()
    return [r for i in sorted(results) for r in results[i]], time.perf_counter() - t0
