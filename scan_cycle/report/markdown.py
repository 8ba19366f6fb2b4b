"""A Markdown report of one run: status, measurements, models with their index I, PID
settings, the phase timeline and the figures (written next to the report)."""

import os
from pathlib import Path

from scan_cycle.atomic import atomic_open
from scan_cycle.experiment import ExperimentResult
from scan_cycle.report.result import summary, to_json_dict


def _f(v, fmt=".6g") -> str:
    return "n/a" if v is None else format(v, fmt)


def _model_row(name: str, m: dict | None, index) -> str:
    if m is None:
        return f"| {name} | n/a | n/a | n/a | n/a | n/a | n/a | n/a |"
    return (f"| {name} | {_f(m['K'])} | {_f(m['theta'])} | {_f(m['T1'])} | {_f(m['T2'])} | "
            f"{_f(m['a'])} | {_f(m['b'])} | {_f(index, '.3g')} |")


def _used_model(d: dict) -> str:
    if d["theta_source"] is None:
        return "Model used for tuning: none (a test that ends in an error hands back no model)."
    return (f"Model used for tuning: {d['model_used']} (closed form and refined: dead time "
            f"from {d['theta_source']}).")


def _pid_line(p: dict | None) -> str:
    if p is None:
        return "none: the settings before the test were restored"
    detuned = p["detune"] is not None and p["detune"] > 1.0
    alt = p.get("alternative")
    return (f"{p['rule']}, {p['form']}: Kp {_f(p['Kp'])}, Ti {_f(p['Ti'])} s, "
            f"Td {_f(p['Td'])} s; Ms on the model {_f(p['ms_model'], '.3g')}"
            + (f", also on the alternative with dead time {_f(alt['theta'])} s"
               if alt is not None else "")
            + (f", detuned by {p['detune']:.4g} (ms_max {p['ms_max']:g})" if detuned else ""))


def default_figure_dir(path: str | Path) -> Path:
    """The folder of a report's figures: <report>_figures beside it."""
    path = Path(path)
    return path.with_name(path.stem + "_figures")


def write_report(x: ExperimentResult, path: str | Path, figure_dir: str | Path | None = None
                 ) -> Path:
    """Write the report to path; figures go to figure_dir (default: <report>_figures)."""
    from scan_cycle.report.plots import write_plots

    path = Path(path)
    fig_dir = Path(figure_dir) if figure_dir else default_figure_dir(path)
    figures = write_plots(x, fig_dir)
    d = to_json_dict(x)
    q = d["quality_index"]
    m = d["measurements"]
    lines = [
        f"# Autotune report: {d['plant']['transfer_function']}",
        "",
        f"Status: **{d['status']}**"
        + (f" (error {d['error']['code']} {d['error']['name']}: {d['error']['message']})"
           if d["error"] else ""),
        "",
    ]
    lines += [f"- warning {w['code']} {w['name']}: {w['message']}" for w in d["warnings"]]
    lines += [
        "",
        "## Measurements",
        "",
        "| quantity | value |",
        "|---|---|",
    ]
    for key in ("K", "dead_time", "limit_cycle_delay", "Ku1", "period1", "omega1", "Ku2",
                "period2", "omega2", "noise_std"):
        lines.append(f"| {key} | {_f(m.get(key))} |")
    lines += [
        "",
        "## Models (K e^-theta s / (a s^2 + b s + 1); I of docs/method.md vs the simulated plant)",
        "",
        "| model | K | theta [s] | T1 [s] | T2 [s] | a | b | I |",
        "|---|---|---|---|---|---|---|---|",
        _model_row("closed form", d["model_closed_form"], q.get("model_closed_form")),
        _model_row("refined", d["model_refined"], q.get("model_refined")),
        _model_row("record fit", d["model_record_fit"], q.get("model_record_fit")),
        "",
        _used_model(d),
        "",
        "## PID",
        "",
        _pid_line(d["pid"]),
        "",
        "## Timeline",
        "",
        "| phase | start [s] | duration [s] |",
        "|---|---|---|",
    ]
    lines += [f"| {p['phase']} | {p['start_s']:.2f} | {p['duration_s']:.2f} |"
              for p in d["phases"]]
    lines += ["", "## Figures", ""]
    for fig in figures:
        rel = os.path.relpath(fig, path.parent)
        lines.append(f"![{fig.stem}]({rel})")
        lines.append("")
    lines += ["## Summary", "", "```", summary(x, d), "```", ""]
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(lines))
    return path
