"""The plant-family benchmark: the whole simulated autotune on a seeded family of
self-regulating plants (plant_sim.family), noise-free and at 1 % noise, summarised by family
and judged against the targets below.

    python tools/plant_family.py [--workers N] [--subset N] [--families fopdt,lag] [--seed S]
                                 [--noise 0,0.01] [--csv PATH] [--markdown PATH]

Per plant and noise level (scan_cycle.sweep.family.plant_rows): done or the error name, the
warnings, I_ar of the model used for tuning and I_best of the best SOPDT fit of the true step
response (plant_sim.reference), stability and Ms of the returned PID on the true plant in
the sampled loop (the hold's delay h/2 included), and the test length in ultimate periods Tu
of the true plant (plant_sim.reference.ultimate_period: of the plant, else of the loop with
the hold's delay, else, for a lead without dead time that cycles on the scans, of the loop
with the delay the block then gives its relay; the CSV's Tu_source says which). Noise is
white, a fraction of |K B|. Under each table, where the test's time goes: the median time of
each part of the test (freeze, pretest with the dead time, each relay experiment, the rest)
over the done runs and over their longest tenth, which sets the 90th percentile.
``--subset N`` runs N plants of each family spread over it; ``--csv`` writes one row per plant
and noise level, ``--markdown`` the tables for the docs.
"""

import argparse
import csv
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from autotuner.enums import PROFILE_NAMES  # noqa: E402
from plant_sim.family import FAMILIES, FamilyError, plant_family  # noqa: E402
from scan_cycle.sweep.family import (  # noqa: E402
    COLUMNS,
    NOISE_FRACTIONS,
    PHASE_GROUPS,
    run_family,
)

DONE_TARGET = {0.0: 99.0, "noisy": 97.0}  # % of plants done, noise-free / with noise
MS_MAX = 2.0  # every done run stable with Ms at most this
INDEX_SLACK = {0.0: 0.005, "noisy": 0.01}  # I_ar <= 2 I_best + this
INDEX_FACTOR = 2.0
LENGTH_MEDIAN_TU = 20.0  # median test length [Tu] at most
LENGTH_P90_TU = 30.0  # 90th percentile of the test length [Tu] at most


def _target(table: dict, noise: float):
    return table[0.0] if noise == 0.0 else table["noisy"]


def excess_ratio(row: dict) -> float:
    """I_ar / (I_best + slack / 2): at most 2 exactly when the index target holds; unlike
    I_ar / I_best it stays finite where the SOPDT form fits the plant exactly (I_best ~
    1e-11)."""
    slack = _target(INDEX_SLACK, row["noise_fraction"])
    return row["I_ar"] / (row["I_best"] + 0.5 * slack)


def index_ok(row: dict) -> bool:
    """I_ar <= 2 I_best + slack (the slack of the row's noise level)."""
    slack = _target(INDEX_SLACK, row["noise_fraction"])
    return math.isfinite(row["I_ar"]) and row["I_ar"] <= INDEX_FACTOR * row["I_best"] + slack


def select_plants(seed: int = 1, families=FAMILIES, subset: int | None = None) -> list:
    """The family's plants (those of the named families), or ``subset`` of each family
    spread evenly over it."""
    plants = plant_family(seed, tuple(families))
    if subset is None:
        return plants
    out = []
    for f in FAMILIES:
        members = [p for p in plants if p.family == f]
        if members:
            keep = np.unique(np.linspace(0, len(members) - 1, min(subset, len(members)))
                             .round().astype(int))
            out.extend(members[i] for i in keep)
    return out


# --- summary -----------------------------------------------------------------------------


def _pct(values, q) -> float:
    a = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    return float(np.percentile(a, q)) if a.size else math.nan


def group_summary(rows: list[dict]) -> dict:
    """Counts, statistics over the done runs and pass/fail of each target for rows of one
    noise level."""
    noise = rows[0]["noise_fraction"]
    done = [r for r in rows if r["status"] == "done"]
    n = len(rows)
    errors = Counter(r["error"].split(":", 1)[0] for r in rows if r["status"] != "done")
    stable = [r for r in done if r["stable"] is True]
    ms = [r["Ms"] if r["stable"] is True else math.inf for r in done]
    ratio = [excess_ratio(r) for r in done]
    length = [r["test_Tu"] for r in done]
    s = {
        "plants": n,
        "done": len(done),
        "done_pct": 100.0 * len(done) / n if n else math.nan,
        "errors": dict(sorted(errors.items(), key=lambda kv: (-kv[1], kv[0]))),
        "I_median": _pct((r["I_ar"] for r in done), 50),
        "I_p90": _pct((r["I_ar"] for r in done), 90),
        "ratio_median": _pct(ratio, 50),
        "ratio_p90": _pct(ratio, 90),
        "index_ok": sum(index_ok(r) for r in done),
        "stable": len(stable),
        "Ms_median": float(np.median(ms)) if ms else math.nan,
        "Ms_max": max(ms) if ms else math.nan,
        "length_median": _pct(length, 50),
        "length_p90": _pct(length, 90),
    }
    some = bool(done)
    s["pass"] = {
        "done": s["done_pct"] >= _target(DONE_TARGET, noise),
        "robust": some and s["stable"] == len(done) and s["Ms_max"] <= MS_MAX,
        "index": some and s["index_ok"] == len(done),
        "length": some and s["length_median"] <= LENGTH_MEDIAN_TU
        and s["length_p90"] <= LENGTH_P90_TU,
    }
    s["pass"]["all"] = all(s["pass"].values())
    return s


def summarize(rows: list[dict]) -> dict:
    """{noise fraction: {family or "all": group_summary}}, families in FAMILIES order."""
    out = {}
    for noise in sorted({r["noise_fraction"] for r in rows}):
        level = [r for r in rows if r["noise_fraction"] == noise]
        groups = {f: [r for r in level if r["family"] == f] for f in FAMILIES}
        out[noise] = {f: group_summary(g) for f, g in groups.items() if g}
        out[noise]["all"] = group_summary(level)
    return out


TIME_HEAD = ("runs", "count", "test [Tu] med", *(f"{g} [Tu] med" for g in PHASE_GROUPS))


def time_split(rows: list[dict]) -> dict:
    """{noise fraction: cells (TIME_HEAD) of the done runs and of their longest tenth (test
    length at or above the 90th percentile)}: the median time each part of the test took,
    in ultimate periods of the true plant."""
    out = {}
    for noise in sorted({r["noise_fraction"] for r in rows}):
        done = [r for r in rows if r["noise_fraction"] == noise and r["status"] == "done"]
        if not done:
            continue
        p90 = _pct((r["test_Tu"] for r in done), 90)
        longest = [r for r in done if r["test_Tu"] >= p90]
        out[noise] = [
            (label, str(len(sel)), _g(_pct((r["test_Tu"] for r in sel), 50)),
             *(_g(_pct((r[f"{g}_Tu"] for r in sel), 50)) for g in PHASE_GROUPS))
            for label, sel in (("done", done), ("longest tenth", longest))]
    return out


def _g(v, fmt=".3g") -> str:
    """v formatted; "inf" for an unbounded value (Ms of an unstable loop), "-" for none."""
    if math.isinf(v):
        return "inf"
    return "-" if math.isnan(v) else f"{v:{fmt}}"


def _pair(a, b, fmt=".3g") -> str:
    return f"{_g(a, fmt)} / {_g(b, fmt)}"


HEAD = ("family", "plants", "done %", "I_ar med / p90", "I_ar/(I_best+s/2) med / p90", "I ok %",
        "stable %", "Ms med / max", "length [Tu] med / p90", "targets", "errors")


def table_rows(level: dict) -> list[tuple]:
    """One tuple of cells (HEAD) per family and the overall row."""
    out = []
    for name, s in level.items():
        d = s["done"]
        marks = " ".join(f"{k} {'ok' if v else 'FAIL'}" for k, v in s["pass"].items()
                         if k != "all")
        out.append((
            name, str(s["plants"]), f"{s['done_pct']:.1f}",
            _pair(s["I_median"], s["I_p90"], ".2g"), _pair(s["ratio_median"], s["ratio_p90"]),
            _g(100.0 * s["index_ok"] / d, ".1f") if d else "-",
            _g(100.0 * s["stable"] / d, ".1f") if d else "-",
            _pair(s["Ms_median"], s["Ms_max"]), _pair(s["length_median"], s["length_p90"]),
            ("PASS" if s["pass"]["all"] else "FAIL") + f" ({marks})",
            ", ".join(f"{k} {v}" for k, v in s["errors"].items()) or "-",
        ))
    return out


def _targets_line(noise: float) -> str:
    s = _target(INDEX_SLACK, noise)
    return (f"targets: done >= {_target(DONE_TARGET, noise):g} %, every done run stable with "
            f"Ms <= {MS_MAX:g}, I_ar <= {INDEX_FACTOR:g} I_best + s (s = {s:g}; I ok % the "
            f"share of done runs meeting it, I_ar/(I_best+s/2) <= 2 the same), test length "
            f"median <= {LENGTH_MEDIAN_TU:g} Tu and 90th percentile <= {LENGTH_P90_TU:g} Tu")


def _title(noise: float) -> str:
    return "noise-free" if noise == 0.0 else f"white noise {100 * noise:g} % of |K B|"


def _text_table(table: list[tuple], left: tuple) -> list[str]:
    """The rows of cells as aligned text lines, the columns ``left`` left-aligned."""
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
    return ["  " + "  ".join(c.ljust(w) if i in left else c.rjust(w)
                             for i, (c, w) in enumerate(zip(r, widths, strict=True))).rstrip()
            for r in table]


def format_text(summary: dict, split: dict | None = None) -> str:
    lines = []
    for noise, level in summary.items():
        lines += [f"Plant family, {_title(noise)} ({_targets_line(noise)})"]
        lines += _text_table([HEAD, *table_rows(level)], (0, 9, 10))
        if split and noise in split:
            lines += ["  where the test's time goes:"]
            lines += _text_table([TIME_HEAD, *split[noise]], (0,))
        lines.append("")
    return "\n".join(lines).rstrip()


def _cap(text: str) -> str:
    return text[:1].upper() + text[1:]


def _markdown_table(head: tuple, rows: list[tuple]) -> list[str]:
    """A markdown table's lines."""
    return ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|",
            *("| " + " | ".join(r) + " |" for r in rows)]


def format_markdown(summary: dict, header: str = "", split: dict | None = None) -> str:
    lines = [header] if header else []
    for noise, level in summary.items():
        lines += [f"### {_cap(_title(noise))}", "", _cap(_targets_line(noise)) + ".", ""]
        lines += _markdown_table(HEAD, table_rows(level))
        if split and noise in split:
            lines += ["", "Where the test's time goes (medians, ultimate periods of the true "
                      "plant):", ""]
            lines += _markdown_table(TIME_HEAD, split[noise])
        lines.append("")
    return "\n".join(lines)


def write_csv(rows: list[dict], path) -> None:
    """One row per plant and noise level, COLUMNS as the header; missing numbers (NaN) empty,
    an unbounded Ms "inf"."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow(["" if isinstance(r[c], float) and math.isnan(r[c]) else
                        (repr(r[c]) if isinstance(r[c], float) else r[c]) for c in COLUMNS])


# --- command -----------------------------------------------------------------------------


def _fractions(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from None
    if not values or not all(math.isfinite(v) and v >= 0.0 for v in values):
        raise argparse.ArgumentTypeError(f"noise fractions must be >= 0: {text!r}")
    return values


def _families(text: str) -> tuple[str, ...]:
    names = tuple(v.strip() for v in text.split(",") if v.strip())
    bad = [v for v in names if v not in FAMILIES]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"unknown family {bad[0] if bad else text!r} (families: {', '.join(FAMILIES)})")
    return names


def _positive(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="plant_family.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workers", type=_positive, default=1, help="processes (default 1)")
    p.add_argument("--subset", type=_positive, help="plants of each family, spread over it")
    p.add_argument("--families", type=_families, default=FAMILIES,
                   help=f"comma-separated, of {', '.join(FAMILIES)}")
    p.add_argument("--seed", type=int, default=1, help="the family's seed (default 1)")
    p.add_argument("--noise", type=_fractions, default=NOISE_FRACTIONS,
                   help="noise levels as fractions of |K B| (default 0,0.01)")
    p.add_argument("--profile", choices=PROFILE_NAMES, default="short",
                   help="the test profile ([autotune] profile, default short)")
    p.add_argument("--csv", help="write one row per plant and noise level")
    p.add_argument("--markdown", help="write the tables as Markdown")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    for path in (args.csv, args.markdown):
        if path is not None and not Path(path).resolve().parent.is_dir():
            print(f"plant_family.py: {path}: the folder does not exist", file=sys.stderr)
            return 2
    try:
        plants = select_plants(args.seed, args.families, args.subset)
    except FamilyError as exc:
        print(f"plant_family.py: {exc}", file=sys.stderr)
        return 2
    from scan_cycle.precompile import compile_for_cold_start

    compile_for_cold_start()
    rows, wall = run_family(plants, args.noise, args.workers, not args.no_progress,
                            args.profile)
    summary = summarize(rows)
    split = time_split(rows)
    head = (f"{len(plants)} plants x {len(args.noise)} noise levels, seed {args.seed}, "
            f"{args.profile} profile, on "
            f"{args.workers} worker(s) in {wall:.1f} s")
    print(head)
    print(format_text(summary, split))
    if args.csv:
        write_csv(rows, args.csv)
        print(f"wrote {args.csv}")
    if args.markdown:
        Path(args.markdown).write_text(format_markdown(summary, head + "\n", split),
                                       encoding="utf-8")
        print(f"wrote {args.markdown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
