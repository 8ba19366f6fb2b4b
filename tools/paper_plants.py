"""Run the simulated autotune on the paper's five plants and print the accuracy and length table.

    python tools/paper_plants.py [--profile short|paper|both]

Per profile and plant: the test length in seconds and in ultimate periods (Tu measured by the
block, per phase in the JSON), the phases the profile skipped, K, the dead time and T1/T2 of
the model used for tuning with their errors (a/b for the high-order plants 3 and 4), the index
I (docs/method.md 8) of that model next to the paper's, and the largest pv excursion against
the pretest step |K B|.
"""

import argparse
import dataclasses
from pathlib import Path

from autotuner.enums import PROFILE_NAMES
from scan_cycle.config import load_config
from scan_cycle.experiment import run_experiment

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TRUE = {1: (2.0, 3.0, 10.0, 2.0), 2: (1.0, 2.0, 10.0, 1.0), 5: (2.0, 1.0, 10.0, 5.0)}
PAPER_INDEX = {1: 0.0428, 2: 0.03274, 3: 0.0094, 4: 0.112, 5: 0.091}


def _err(value, true):
    return f"{100 * (value / true - 1):+.3f} %"


def row(n: int, profile: str) -> str:
    """One Markdown table row: plant n's autotune in the given profile."""
    cfg = load_config(CONFIGS / f"plant{n}.toml")
    cfg = dataclasses.replace(cfg, tuner=dataclasses.replace(cfg.tuner, profile=profile))
    x = run_experiment(cfg, trace=False)
    r = x.result
    if r.status != "done":
        return f"| {profile} | {n} | {r.status}: {r.error and r.error['name']} |" + " |" * 8
    m, test = r.model, r.test
    if n in TRUE:
        K, theta, T1, T2 = TRUE[n]
        k = f"{m.K:.6g} ({_err(m.K, K)})"
        th = f"{m.theta:.4g} ({m.theta - theta:+.4f})"
        shape = f"T1 {m.T1:.5g} ({_err(m.T1, T1)}), T2 {m.T2:.5g} ({_err(m.T2, T2)})"
    else:
        k, th = f"{m.K:.6g}", f"{m.theta:.4g}"
        shape = f"a {m.a:.5g}, b {m.b:.5g}"
    kb = abs(r.measurements["K_pretest"] * cfg.tuner.relay_amplitude)
    skipped = ", ".join(test["skipped_phases"]) or "-"
    return (f"| {profile} | {n} | {test['test_duration_s']:.1f} | {test['ultimate_periods']:.1f} | "
            f"{skipped} | {k} | {th} | {shape} | {x.quality['model']:.3g} | {PAPER_INDEX[n]} | "
            f"{test['max_pv_excursion'] / kb:.3f} |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--profile", choices=(*PROFILE_NAMES, "both"), default="both",
                   help="the test profile to run (default both)")
    args = p.parse_args(argv)
    profiles = PROFILE_NAMES if args.profile == "both" else (args.profile,)
    print("| profile | plant | test [s] | test [Tu] | skipped | K | theta [s] | model | "
          "I (ours) | I (paper) | max excursion / KB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for profile in profiles:
        for n in range(1, 6):
            print(row(n, profile), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
