"""Accuracy under measurement noise: plants 1 and 2, noise 1 % and 3 % of K*B, many seeds.

    python tools/noise_table.py [--seeds 50] [--jobs 2]

For each plant and noise level: how many runs completed (and the error ids of those that
did not), then the median and 95th percentile of |K error| (%), |theta error| (s),
|T1 error|, |T2 error| (%) and the index I of the model used for tuning.
"""

import argparse
from collections import Counter
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from scan_cycle.config import parse_config
from scan_cycle.experiment import run_experiment

PLANTS = {
    1: ("num = [2.0]\nden = [20.0, 12.0, 1.0]\ndelay = 3.0", (2.0, 3.0, 10.0, 2.0)),
    2: ("gain = 1.0\nlags = [10.0, 1.0]\ndelay = 2.0", (1.0, 2.0, 10.0, 1.0)),
}
B = 0.1


def one_run(args):
    plant, level, seed = args
    text, (K, _, _, _) = PLANTS[plant]
    std = level * K * B
    cfg = parse_config(
        f"[plant]\n{text}\nnoise_std = {std}\nseed = {seed}\n[autotune]\nrelay_amplitude = {B}\n"
    )
    x = run_experiment(cfg)
    r = x.result
    if r.status != "done" or r.model.T1 is None:
        name = r.error["name"] if r.error else f"model {r.model.form if r.model else 'none'}"
        return plant, level, name, None
    m = r.model
    return plant, level, None, (m.K, m.theta, m.T1, m.T2, x.quality["model"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    work = [(p, lv, s) for p in PLANTS for lv in (0.01, 0.03) for s in range(1, args.seeds + 1)]
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(one_run, work, chunksize=4))
    print("| plant | noise | done | errors | K % med/p95 | theta s med/p95 | T1 % med/p95 "
          "| T2 % med/p95 | I med/p95 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for p, (_, (K, theta, T1, T2)) in PLANTS.items():
        for lv in (0.01, 0.03):
            rows = [v for (pp, ll, e, v) in results if pp == p and ll == lv and v]
            errs = Counter(e for (pp, ll, e, v) in results if pp == p and ll == lv and e)
            a = np.array(rows) if rows else np.zeros((0, 5))
            cols = [
                100 * np.abs(a[:, 0] / K - 1), np.abs(a[:, 1] - theta),
                100 * np.abs(a[:, 2] / T1 - 1), 100 * np.abs(a[:, 3] / T2 - 1), a[:, 4],
            ]
            cells = [
                f"{np.median(c):.3g} / {np.percentile(c, 95):.3g}" if len(c) else "n/a"
                for c in cols
            ]
            err_text = ", ".join(f"{k} x{v}" for k, v in errs.items()) or "none"
            print(f"| {p} | {100 * lv:.0f} % | {len(rows)}/{args.seeds} | {err_text} | "
                  + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
