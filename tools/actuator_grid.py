"""Actuator limits the block is told about, and the same limits it is not told about: the
whole simulated autotune at a 0.1 s scan (relay amplitude 5, operating point 50) on five
processes, each with four dead times, under a slew limit or a backlash of the simulator's
actuator ([plant] rate_limit, backlash), declared to the block ([autotune] actuator_rate,
actuator_backlash) or not.

    python tools/actuator_grid.py [--workers N] [--rows]

Per run: status, the error name, and Ms of the new PID on the process without the actuator
(the loop of small changes, which the actuator passes unchanged; with the hold's delay h/2;
plant_sim.robustness). Prints a Markdown table per actuator limit and whether it was
declared: runs, done, the errors, the done runs with Ms above 2 and unstable, the largest
Ms; ``--rows`` also prints every run.
"""

import argparse
import itertools
import math
import sys
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from plant_sim.robustness import loop_robustness  # noqa: E402
from scan_cycle.config import parse_config  # noqa: E402
from scan_cycle.experiment import run_experiment  # noqa: E402

H = 0.1  # scan [s]
PROCESSES = {  # name: [plant] keys without the delay
    "2/(10s+1)": "gain = 2.0\nlags = [10.0]",
    "2/((10s+1)(2s+1))": "gain = 2.0\nlags = [10.0, 2.0]",
    "2/(10s+1)^2": "gain = 2.0\nlags = [10.0, 10.0]",
    "2(4s+1)/(10s+1)^2": "gain = 2.0\nlags = [10.0, 10.0]\nleads = [4.0]",
    "2(8s+1)/(10s+1)^2": "gain = 2.0\nlags = [10.0, 10.0]\nleads = [8.0]",
}
DELAYS = (0.0, 0.2, 0.5, 2.0)  # [s]
LIMITS = (("rate_limit", 1.0), ("rate_limit", 2.0), ("rate_limit", 5.0), ("rate_limit", 20.0),
          ("backlash", 0.5), ("backlash", 2.0))  # ([plant] key, value [cv/s or cv])
DECLARED_KEY = {"rate_limit": "actuator_rate", "backlash": "actuator_backlash"}
MS_MAX = 2.0

TEMPLATE = """
[scan]
sample_time = {h!r}
[plant]
{process}
delay = {delay!r}
operating_point = 50.0
{key} = {value!r}
[autotune]
relay_amplitude = 5.0
{declared}
"""


def cases() -> list[tuple]:
    """(process, delay [s], limit key, value, declared) of every run."""
    return [(p, d, k, v, told) for told in (False, True) for (k, v) in LIMITS
            for p, d in itertools.product(PROCESSES, DELAYS)]


def run_case(case: tuple) -> dict:
    """The row of one run: the case, status, error and Ms (None when not done)."""
    process, delay, key, value, declared = case
    told = f"{DECLARED_KEY[key]} = {value!r}" if declared else ""
    cfg = parse_config(TEMPLATE.format(h=H, process=PROCESSES[process], delay=delay, key=key,
                                       value=value, declared=told))
    r = run_experiment(cfg, quality=False, trace=False).result
    row = {"process": process, "delay": delay, "limit": f"{key} {value:g}",
           "declared": declared, "status": r.status, "error": r.error["name"] if r.error else "",
           "Ms": None}
    if r.status == "done":
        p = cfg.plant
        rob = loop_robustness(p.num, p.den, p.delay + 0.5 * H, r.pid["Kp"], r.pid["Ti"],
                              r.pid["Td"])
        row["Ms"] = rob["Ms"] if rob["stable"] else math.inf
    return row


def summary(rows: list[dict]) -> list[dict]:
    """One line per (limit, declared): runs, done, errors (name: count), the done runs with
    Ms above MS_MAX and unstable (Ms inf), the largest Ms of the stable done runs."""
    groups = {}
    for r in rows:
        groups.setdefault((r["limit"], r["declared"]), []).append(r)
    out = []
    for (limit, declared), rs in groups.items():
        done = [r for r in rs if r["status"] == "done"]
        stable = [r["Ms"] for r in done if math.isfinite(r["Ms"])]
        errors = Counter(r["error"] for r in rs if r["status"] != "done")
        out.append({"limit": limit, "declared": declared, "runs": len(rs), "done": len(done),
                    "errors": ", ".join(f"{e}: {n}" for e, n in sorted(errors.items())),
                    "above": sum(r["Ms"] > MS_MAX for r in done),
                    "unstable": sum(not math.isfinite(r["Ms"]) for r in done),
                    "ms_max": max(stable) if stable else None})
    return out


def _fmt(v) -> str:
    return "" if v is None else f"{v:.2f}"


def markdown(rows: list[dict], every_row: bool = False) -> str:
    lines = ["| actuator | declared | runs | done | errors | Ms > 2 | unstable | Ms max |",
             "|---|---|---|---|---|---|---|---|"]
    for s in summary(rows):
        lines.append(f"| {s['limit']} | {'yes' if s['declared'] else 'no'} | {s['runs']} | "
                     f"{s['done']} | {s['errors']} | {s['above']} | {s['unstable']} | "
                     f"{_fmt(s['ms_max'])} |")
    if every_row:
        lines += ["", "| process | delay [s] | actuator | declared | status | error | Ms |",
                  "|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['process']} | {r['delay']:g} | {r['limit']} | "
                         f"{'yes' if r['declared'] else 'no'} | {r['status']} | {r['error']} | "
                         f"{_fmt(r['Ms'])} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    p.add_argument("--rows", action="store_true", help="print every run too")
    args = p.parse_args(argv)
    if args.workers < 1:
        p.error("--workers must be at least 1")
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(run_case, cases()))
    print(markdown(rows, args.rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
