"""The tuner's default settings on processes from 0.1 s to 1000 s: the whole simulated
autotune with only the relay amplitude set in [autotune] (freeze_time, steady_window and
pretest_timeout at their defaults in seconds, which suit paper plant 1; the plant family
scales them with each plant's residence time instead), noise-free and at 1 % noise.

    python tools/default_settings.py [--workers N]

Five shapes at each time constant T of 0.1, 1, 10, 100 and 1000 s: 2 e^-0.1Ts/(Ts+1),
2 e^-Ts/(Ts+1), 2 e^-0.2Ts/((Ts+1)(Ts/3+1)), 2/(Ts+1)^4 and 2 e^-0.05Ts/(Ts+1)^2, scanned at
Tar / 120 and at most a fifth of the dead time, as an engineer sets the scan. Per run: done
or the error (with the recommended pretest_timeout when that timeout ended the pretest),
whether I_ar meets the plant family's target (2 I_best + 0.005, + 0.01 with noise) and Ms of
the new PID on the process in the sampled loop. Prints a Markdown table, one row per run.
"""

import argparse
import itertools
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from plant_sim.reference import ar_index, ar_reference, best_sopdt  # noqa: E402
from plant_sim.robustness import loop_robustness  # noqa: E402
from scan_cycle.config import parse_config  # noqa: E402
from scan_cycle.experiment import run_experiment  # noqa: E402

TIME_CONSTANTS = (0.1, 1.0, 10.0, 100.0, 1000.0)  # T [s]
SHAPES = {  # name: (lags in units of T, dead time in units of T)
    "e^-0.1Ts/(Ts+1)": ((1.0,), 0.1),
    "e^-Ts/(Ts+1)": ((1.0,), 1.0),
    "e^-0.2Ts/((Ts+1)(Ts/3+1))": ((1.0, 1.0 / 3.0), 0.2),
    "1/(Ts+1)^4": ((1.0, 1.0, 1.0, 1.0), 0.0),
    "e^-0.05Ts/(Ts+1)^2": ((1.0, 1.0), 0.05),
}
NOISE = (0.0, 0.01)  # white noise, a fraction of |K B| = 10
INDEX_SLACK = {0.0: 0.005, 0.01: 0.01}
MS_MAX = 2.0

TEMPLATE = """
[scan]
sample_time = {h!r}
max_duration = {duration!r}
[plant]
gain = 2.0
lags = {lags}
delay = {delay!r}
operating_point = 50.0
noise_std = {noise_std!r}
[autotune]
relay_amplitude = 5.0
"""


def cases() -> list[tuple]:
    """(shape, T [s], noise fraction) of every run."""
    return list(itertools.product(SHAPES, TIME_CONSTANTS, NOISE))


def sample_time(lags: list[float], delay: float) -> float:
    """Tar / 120, at most a fifth of the dead time [s]."""
    h = (sum(lags) + delay) / 120.0
    return min(h, delay / 5.0) if delay > 0.0 else h


def config(lags: list[float], delay: float, h: float, noise_std: float = 0.0):
    """The config of 2 e^-delay s / prod(lag s + 1) [s] at the scan h [s] with white noise of
    noise_std [pv], the tuner at its defaults but the relay amplitude."""
    return parse_config(TEMPLATE.format(h=h, duration=600.0 * (sum(lags) + delay), lags=lags,
                                        delay=delay, noise_std=noise_std))


def run_case(case: tuple) -> dict:
    """The row of one run: the case, status, error, the recommended pretest_timeout, I_ar,
    whether it meets the index target, and Ms (None when not done)."""
    shape, T, noise = case
    units, dead = SHAPES[shape]
    lags, delay = [T * u for u in units], T * dead
    h = sample_time(lags, delay)
    cfg = config(lags, delay, h, 10.0 * noise)
    r = run_experiment(cfg, quality=False, trace=False).result
    row = {"shape": shape, "T": T, "noise": noise, "h": h, "status": r.status,
           "error": r.error["name"] if r.error else "",
           "recommended_pretest_timeout": r.measurements.get("recommended_pretest_timeout"),
           "I": None, "index_ok": None, "Ms": None}
    if r.status == "done":
        reference = ar_reference(cfg.plant)
        m = r.model
        row["I"] = ar_index(reference, m.K, m.theta, m.a, m.b)
        limit = 2.0 * best_sopdt(cfg.plant, reference)["I"] + INDEX_SLACK[noise]
        row["index_ok"] = row["I"] <= limit
        p = cfg.plant
        rob = loop_robustness(p.num, p.den, p.delay + 0.5 * h, r.pid["Kp"], r.pid["Ti"],
                              r.pid["Td"])
        row["Ms"] = rob["Ms"] if rob["stable"] else math.inf
    return row


def _fmt(v, spec) -> str:
    return "" if v is None else format(v, spec)


def markdown(rows: list[dict]) -> str:
    lines = ["| process | T [s] | noise | h [s] | status | error | recommended pretest_timeout"
             " [s] | I_ar | index target | Ms |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ok = {None: "", True: "met", False: "NOT met"}[r["index_ok"]]
        lines.append(f"| {r['shape']} | {r['T']:g} | {r['noise']:g} | {r['h']:.4g} | "
                     f"{r['status']} | {r['error']} | "
                     f"{_fmt(r['recommended_pretest_timeout'], '.0f')} | {_fmt(r['I'], '.2e')} "
                     f"| {ok} | {_fmt(r['Ms'], '.2f')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    args = p.parse_args(argv)
    if args.workers < 1:
        p.error("--workers must be at least 1")
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(run_case, cases()))
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
