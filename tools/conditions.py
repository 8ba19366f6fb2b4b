"""The real-signal conditions table: the whole simulated autotune on paper plant 1 (sample
time 0.1 s, relay amplitude 5, operating point 50, outputs 0-100) under each condition of
issue 16's targets, and two plants of their own (non-minimum-phase, integrating).

    python tools/conditions.py [--only NAME[,NAME...]]

Per run: status, the error name, the index I of the tuning model (docs/method.md; S = 12
for plant 1), and for the coarse scan the errors of T1 and T2, for the non-minimum-phase
plant Ms of the new PID on it (plant_sim.robustness). Prints a Markdown table, one row per
run, and whether each condition's target holds (UNTARGETED rows are shown for what the block
does).
"""

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from plant_sim.robustness import loop_robustness  # noqa: E402
from scan_cycle.config import parse_config  # noqa: E402
from scan_cycle.experiment import run_experiment  # noqa: E402

PLANT1 = "num = [2.0]\nden = [20.0, 12.0, 1.0]\ndelay = 3.0"
NMP = "gain = 1.0\nlags = [10.0, 3.0, 1.0]\nleads = [-5.0]\ndelay = 2.0"
INTEGRATING = "gain = 1.0\nlags = [5.0]\nintegrating = true\ndelay = 2.0"
T1_TRUE, T2_TRUE = 10.0, 2.0  # plant 1's lags [s]

TEMPLATE = """
[scan]
sample_time = {h}
start_time = 30.0
max_duration = 4000.0
[plant]
{plant}
operating_point = {op}
{extra}
[autotune]
relay_amplitude = 5.0
{tuner}
[pid]
kp = 0.2
ti = 12.0
out_min = 0.0
out_max = 100.0
"""


@dataclass(frozen=True)
class Case:
    """One run: ``condition`` names the target it counts for."""

    condition: str
    label: str
    extra: str = ""  # [plant] keys of the condition
    tuner: str = ""  # [autotune] keys: what the block is told of it
    plant: str = PLANT1
    h: float = 0.1
    op: float = 50.0

    def config(self):
        return parse_config(TEMPLATE.format(h=self.h, plant=self.plant, op=self.op,
                                            extra=self.extra, tuner=self.tuner), self.label)


CASES = (
    *(Case("quantization", f"LSB 100/4096, op {op:g}", f"quantization = {100 / 4096!r}", op=op)
      for op in (20.0, 35.0, 50.0, 65.0, 80.0)),
    *(Case("spikes", f"spikes 0.002 x 10, seed {s}",
           f"spike_rate = 0.002\nspike_amplitude = 10.0\nseed = {s}") for s in range(1, 6)),
    Case("drift 0.002", "drift 0.002 pv/s", "drift = 0.002"),
    Case("drift 0.05", "drift 0.05 pv/s", "drift = 0.05"),
    Case("rate limit", "rate limit 5 cv/s, actuator_rate = 5", "rate_limit = 5.0",
         "actuator_rate = 5.0"),
    Case("backlash", "backlash 0.5 cv, actuator_backlash = 0.5", "backlash = 0.5",
         "actuator_backlash = 0.5"),
    Case("actuator unknown to the block", "rate limit 5 cv/s", "rate_limit = 5.0"),
    Case("actuator unknown to the block", "backlash 0.5 cv", "backlash = 0.5"),
    Case("drift with noise", "drift 0.002 pv/s, noise 0.1 pv", "drift = 0.002\nnoise_std = 0.1"),
    Case("drift with quantization", "drift 0.002 pv/s, LSB 100/4096",
         f"drift = 0.002\nquantization = {100 / 4096!r}"),
    Case("actuator too slow", "rate limit 1 cv/s, actuator_rate = 1", "rate_limit = 1.0",
         "actuator_rate = 1.0"),
    Case("sample time 0.5 s", "h = 0.5 s", h=0.5),
    Case("non-minimum phase", "(1-5s) e^-2s/((10s+1)(3s+1)(s+1))", plant=NMP),
    Case("integrating", "e^-2s/(s(5s+1))", plant=INTEGRATING),
)
CONDITIONS = tuple(dict.fromkeys(c.condition for c in CASES))
UNTARGETED = ("actuator unknown to the block", "drift with noise", "drift with quantization")
"""Conditions shown for what the block does, without a target of issue 16: an actuator not
declared, and the slow drift of the target with 1 % noise or a 12-bit pv (whose 10 s freeze
cannot measure it: 0.02 pv is a fifth of the noise, or one LSB)."""


def run_case(case: Case) -> dict:
    """The row of one run: status, error, I, T1/T2 errors [%], Ms."""
    cfg = case.config()
    x = run_experiment(cfg, trace=False)
    r = x.result
    row = {"condition": case.condition, "run": case.label, "status": r.status,
           "error": r.error["name"] if r.error else "", "I": x.quality.get("model"),
           "T1_err": None, "T2_err": None, "Ms": None}
    if r.model is not None and case.plant == PLANT1:
        row["T1_err"] = 100.0 * (r.model.T1 / T1_TRUE - 1.0)
        row["T2_err"] = 100.0 * (r.model.T2 / T2_TRUE - 1.0)
    if r.pid is not None:
        p = cfg.plant  # the sampled loop: the hold's delay h/2 too
        rob = loop_robustness(p.num, p.den, p.delay + 0.5 * cfg.scan.sample_time,
                              r.pid["Kp"], r.pid["Ti"], r.pid["Td"])
        row["Ms"] = rob["Ms"]
    return row


def _done_within(rows, index_max) -> list[bool]:
    return [r["status"] == "done" and r["I"] is not None and r["I"] <= index_max for r in rows]


def target_met(condition: str, rows: list[dict]) -> bool | None:
    """Whether the rows of ``condition`` meet its target (issue 16); None for a condition
    without one (shown for what the block does)."""
    if condition in UNTARGETED:
        return None
    if condition == "actuator too slow":
        return all(r["error"] == "actuator_limited" for r in rows)
    if condition == "quantization":
        return all(_done_within(rows, 0.01))
    if condition == "spikes":
        return sum(_done_within(rows, 0.02)) >= 4 and all(
            r["status"] != "done" or r["I"] <= 0.02 for r in rows)
    if condition == "drift 0.05":
        ok = _done_within(rows, 0.02)
        return all(o or r["error"] == "drift" for o, r in zip(ok, rows, strict=True))
    if condition in ("drift 0.002", "rate limit", "backlash"):
        return all(_done_within(rows, 0.02))
    if condition == "sample time 0.5 s":
        return all(r["status"] == "done" and abs(r["T1_err"]) <= 5.0
                   and abs(r["T2_err"]) <= 5.0 for r in rows)
    if condition == "non-minimum phase":
        return all(r["status"] == "done" and r["Ms"] is not None and r["Ms"] <= 2.0
                   for r in rows)
    if condition == "integrating":
        return all(r["error"] == "plant_integrating" for r in rows)
    raise ValueError(condition)


def _fmt(v, spec) -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


_VERDICT = {True: "met", False: "NOT met", None: "-"}


def markdown(rows: list[dict]) -> str:
    lines = ["| condition | run | status | error | I | T1 err % | T2 err % | Ms | target |",
             "|---|---|---|---|---|---|---|---|---|"]
    verdict = {c: target_met(c, [r for r in rows if r["condition"] == c])
               for c in dict.fromkeys(r["condition"] for r in rows)}
    for r in rows:
        lines.append(
            f"| {r['condition']} | {r['run']} | {r['status']} | {r['error']} | "
            f"{_fmt(r['I'], '.2e')} | {_fmt(r['T1_err'], '+.1f')} | "
            f"{_fmt(r['T2_err'], '+.1f')} | {_fmt(r['Ms'], '.2f')} | "
            f"{_VERDICT[verdict[r['condition']]]} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", help="comma-separated conditions (default: all): "
                   + ", ".join(CONDITIONS))
    args = p.parse_args(argv)
    wanted = CONDITIONS if args.only is None else tuple(args.only.split(","))
    unknown = [c for c in wanted if c not in CONDITIONS]
    if unknown:
        p.error(f"unknown condition {unknown[0]!r} (known: {', '.join(CONDITIONS)})")
    rows = [run_case(c) for c in CASES if c.condition in wanted]
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
