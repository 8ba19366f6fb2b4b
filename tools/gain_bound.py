"""The shortest noisy test any step-based gain estimate allows: a Cramer-Rao bound per plant of
the plant family (plant_sim.family).

    python tools/gain_bound.py [--seed S] [--noise 0.01] [--sigmas 2] [--markdown PATH]

For each plant a step of the relay amplitude B from rest, the pv with white noise of
``noise`` |K B| each scan (the family's sample time). The unknowns are the gain K and a
time scale of the response; the pv before the step and the dead time are taken as known,
and there is no freeze, which only shortens the bound. From the Fisher information of the
two, the standard deviation of K is known after every scan. A gain error e alone gives
I_ar = 9 e (the index integrates a model's error over 10 Tar, and a unit step's response
over the last 9 of them), so a run meets ``I_ar <= 2 I_best + 0.01`` with the chance of
``sigmas`` standard deviations only when ``9 sigmas sd(K)/|K| <= 0.01``. The bound is the
shortest such step, in ultimate periods of the true plant: no test that takes its gain from
a step of amplitude B can be shorter (the relay phases come on top). It prints the bound's
median and 90th percentile by family and over the family (docs/benchmarks.md).
"""

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from plant_sim.family import FAMILIES, plant_family  # noqa: E402
from plant_sim.quality import sampled_step_response  # noqa: E402
from scan_cycle.sweep.family import plant_ultimate_period  # noqa: E402
from tools.plant_family import INDEX_SLACK, LENGTH_P90_TU  # noqa: E402

GAIN_ERROR_INDEX = 9.0  # I_ar of a gain error e is 9 e
MAX_TARS = 50.0  # the longest step record searched [Tar]


def gain_sd(s: np.ndarray, ds: np.ndarray, noise: float) -> np.ndarray:
    """sd(K)/|K| after each scan of the step: the Cramer-Rao bound of (K, time scale) from
    the first n scans of the unit-step shape s (ds: its derivative in the time scale),
    white noise ``noise`` (a fraction of |K B|)."""
    kk, kc, cc = np.cumsum(s * s), np.cumsum(s * ds), np.cumsum(ds * ds)  # the information
    det = kk * cc - kc * kc
    sd = np.full(len(s), np.inf)
    ok = det > 1e-9 * kk * cc  # the two told apart (early on, s and ds are proportional)
    sd[ok] = np.sqrt(cc[ok] / det[ok]) * noise
    return sd


def plant_bound(fp, noise: float, sigmas: float) -> tuple[float, float]:
    """(bound [Tu], Tar/Tu) of one family plant."""
    h, p = fp.sample_time, fp.plant
    tu = plant_ultimate_period(fp)[0]
    n = int(MAX_TARS * fp.tar / h)
    t = np.arange(1, n + 1) * h
    unit = sampled_step_response(p, n * h, n + 1)[1:] / (p.num[-1] / p.den[-1])
    # d/dc of s(delay + (t - delay)/c) at c = 1: the response stretched about its dead time
    ds = -np.gradient(unit, h) * np.clip(t - p.delay, 0.0, None)
    slack = INDEX_SLACK["noisy"]
    meets = np.nonzero(GAIN_ERROR_INDEX * sigmas * gain_sd(unit, ds, noise) <= slack)[0]
    return (t[meets[0]] if len(meets) else np.inf) / tu, fp.tar / tu


def _percentiles(x) -> str:
    x = np.asarray(x)
    return f"{np.median(x):.3g} / {np.percentile(x, 90):.3g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1, help="the family's seed")
    ap.add_argument("--noise", type=float, default=0.01, help="noise std / |K B|")
    ap.add_argument("--sigmas", type=float, default=2.0,
                    help="standard deviations of K the index target must hold at")
    ap.add_argument("--markdown", type=Path, help="write the table here too")
    args = ap.parse_args(argv)
    if args.noise <= 0.0 or args.sigmas <= 0.0:
        print("error: --noise and --sigmas must be > 0", file=sys.stderr)
        return 2
    plants = plant_family(seed=args.seed)
    rows = [(fp.family, *plant_bound(fp, args.noise, args.sigmas)) for fp in plants]
    lines = ["| family | plants | bound [Tu] med / p90 | Tar/Tu med / p90 | "
             f"bound > {LENGTH_P90_TU:g} Tu |",
             "|---|---|---|---|---|"]
    for fam in (*FAMILIES, None):
        sel = [r for r in rows if fam is None or r[0] == fam]
        bound = [r[1] for r in sel]
        over = 100.0 * np.mean(np.asarray(bound) > LENGTH_P90_TU)
        name = "**all**" if fam is None else fam
        lines.append(f"| {name} | {len(sel)} | {_percentiles(bound)} | "
                     f"{_percentiles([r[2] for r in sel])} | {over:.1f} % |")
    text = "\n".join(lines)
    print(f"seed {args.seed}, noise {args.noise:g} |K B|, {args.sigmas:g} sigma of K:")
    print(text)
    if args.markdown:
        args.markdown.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
