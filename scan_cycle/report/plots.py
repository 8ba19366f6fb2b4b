"""Figures of an experiment (``autotune run ... --plot DIR``), drawn with matplotlib (Agg).

- ``trace.png``: pv and cv over the test, the phases shaded, the measured quantities drawn
  (K from the pretest step, the dead time, the cycle periods) and named in a key beside it;
- ``step_responses.png``: unit-step responses of the process and of the closed-form, refined,
  record-fit and critically damped models (those the test produced);
- ``nyquist.png``: the process and the models, with the describing-function estimates
  G(j w1) = -1/Ku1 and G(j w2) = -j w2/Ku2 (open markers; w2 when the second experiment ran)
  and the tuned model's -180 and -90 degree points (filled);
- ``closed_loop.png``: the new PID against the old one on the process, a setpoint step and a
  load step at the plant input (linear loop, deviation variables).

matplotlib is imported lazily (the ``plot`` extra); without it ``PlotError`` says so.
"""

import math
from pathlib import Path

import numpy as np

from autotuner.enums import PHASE_NAMES
from plant_sim.model import PlantSpec, discretize
from plant_sim.quality import lag_sum, sopdt, step_response
from scan_cycle.atomic import atomic_path
from scan_cycle.experiment import ExperimentResult
from scan_cycle.retune import closed_loop, pid_record

FILES = ("trace.png", "step_responses.png", "nyquist.png", "closed_loop.png")
_PHASE_COLORS = ("white", "0.85", "tab:blue", "tab:purple", "tab:orange", "tab:red",
                 "tab:green", "tab:olive", "tab:gray", "tab:cyan", "tab:brown", "tab:pink")
_PHASE_ALPHA = 0.18
_KEY_LEFT = 0.78  # the trace's keys take the figure's right side from here


class PlotError(RuntimeError):
    """Plotting is not possible (matplotlib missing); the message is one line."""


def pyplot():
    """matplotlib.pyplot on the Agg backend, or PlotError naming the extra."""
    try:
        import matplotlib
    except ImportError:
        raise PlotError(
            "--plot needs matplotlib: pip install 'relay-autotuner[plot]'"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _models(x: ExperimentResult) -> list[tuple[str, PlantSpec, str]]:
    r = x.result
    out = []
    for label, m, style in (("closed form", r.model_closed_form, "b:"),
                            ("refined", r.model_refined, "r--"),
                            ("record fit", r.model_record_fit, "m-")):
        if m is not None and m.a is not None and m.b is not None:
            out.append((label, sopdt(m.K, m.theta, a=m.a, b=m.b), style))
    c = r.model_critical
    if c is not None and c["theta_c"] is not None and c["Tm"] is not None:
        out.append(("critically damped", sopdt(c["K"], c["theta_c"], T1=c["Tm"], T2=c["Tm"]),
                    "g-."))
    return out


def frequency_response(spec: PlantSpec, w) -> np.ndarray:
    s = 1j * np.asarray(w, dtype=np.float64)
    return np.polyval(spec.num, s) / np.polyval(spec.den, s) * np.exp(-spec.delay * s)


def _cycle_bar(ax, tr, start: float, duration: float, period: float, label: str) -> None:
    """The last whole period of a cycle phase as a bar just above its pv excursion."""
    inside = (tr.t >= start) & (tr.t <= start + duration)
    if not inside.any():
        return
    lo, hi = float(tr.pv.min()), float(tr.pv.max())
    y = float(tr.pv[inside].max()) + 0.04 * (hi - lo)
    end = start + duration
    ax.plot([end - period, end], [y, y], color="tab:red", lw=1.6, marker="|", ms=8,
            label=label)


def phase_point(spec: PlantSpec, w: np.ndarray, lag: float) -> tuple[float, complex] | None:
    """(w, G(j w)) where the phase of spec has fallen by lag [rad] from its value at zero
    frequency (0, or pi for a negative gain), interpolated on the increasing grid w [rad/s];
    None if it never does there."""
    phase = np.unwrap(np.angle(frequency_response(spec, w)))
    phase0 = math.pi if spec.gain < 0.0 else 0.0
    phase += 2.0 * math.pi * round((phase0 - phase[0]) / (2.0 * math.pi))
    fall = phase0 - phase
    k = int(np.argmax(fall >= lag))
    if fall[k] < lag or k == 0:
        return None
    wk = w[k - 1] + (lag - fall[k - 1]) / (fall[k] - fall[k - 1]) * (w[k] - w[k - 1])
    return float(wk), complex(frequency_response(spec, [wk])[0])


def trace_figure(x: ExperimentResult):
    """pv and cv over the test, the phases shaded; the measured quantities are drawn on the
    curves (K step arrow, dead-time lines, one period of each experiment: its saturation
    relay's, or its relay's when the profile skipped it) and named, with the phases'
    colours, in a key to the right, so no text sits on the curves."""
    plt = pyplot()
    from matplotlib.patches import Patch

    tr, r = x.trace, x.result
    m = r.measurements
    fig, (ax, bx) = plt.subplots(2, 1, sharex=True, figsize=(12, 6.4))
    ax.plot(tr.t, tr.pv, "k", lw=0.8, label="pv")
    ax.plot(tr.t, tr.sp, "0.5", lw=0.8, ls="--", label="sp")
    bx.plot(tr.t, tr.cv, "tab:blue", lw=0.8, label="cv")
    starts, phase_keys = {}, {}
    for ph in r.phases:
        i = PHASE_NAMES.index(ph["phase"])
        for axis in (ax, bx):
            axis.axvspan(ph["start_s"], ph["start_s"] + ph["duration_s"],
                         color=_PHASE_COLORS[i], alpha=_PHASE_ALPHA, lw=0)
        starts[ph["phase"]] = (ph["start_s"], ph["duration_s"])
        phase_keys.setdefault(ph["phase"], Patch(facecolor=_PHASE_COLORS[i],
                                                 alpha=_PHASE_ALPHA, edgecolor="0.6",
                                                 label=ph["phase"]))
    y0 = float(tr.pv[0])
    if m["K"] is not None and "gain_pretest" in starts:
        s0, dur = starts["gain_pretest"]
        dy = m["K"] * x.config.tuner.relay_amplitude
        ax.plot([s0 + dur, s0 + dur], [y0, y0 + dy], color="tab:blue", lw=1.4, marker="_",
                ms=10, label=f"K step: dy = {dy:.4g}, K = {m['K']:.4g}")
    if m["dead_time"] is not None and "dead_time" in starts:
        s0, _ = starts["dead_time"]
        ax.axvline(s0, color="tab:purple", lw=0.8,
                   label=f"dead time {m['dead_time']:.4g} s (between the lines)")
        ax.axvline(s0 + m["dead_time"], color="tab:purple", lw=0.8)
    for n, key in ((1, "period1"), (2, "period2")):
        # the saturation relay's period, or the relay's when the profile skipped it
        ph = f"sat_relay{n}" if f"sat_relay{n}" in starts else f"relay{n}"
        if m[key] is not None and ph in starts:
            _cycle_bar(ax, tr, *starts[ph], m[key], f"period {n}: T = {m[key]:.4g} s")
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + 0.03 * (hi - lo))  # room for the period bars
    ax.set_ylabel("pv")
    bx.set_ylabel("cv")
    bx.set_xlabel("t [s]")
    ax.set_title(f"Autotune trace: {x.config.plant.describe()}")
    lines, labels = ax.get_legend_handles_labels()
    cv_lines, cv_labels = bx.get_legend_handles_labels()
    fig.legend(lines + cv_lines, labels + cv_labels, loc="upper left",
               bbox_to_anchor=(_KEY_LEFT, 0.97), fontsize=7, title="signals, measured",
               title_fontsize=7)
    fig.legend(handles=list(phase_keys.values()), loc="lower left",
               bbox_to_anchor=(_KEY_LEFT, 0.06), fontsize=7, title="phases (shading)",
               title_fontsize=7)
    fig.tight_layout(rect=(0.0, 0.0, _KEY_LEFT, 1.0))
    return fig


def step_figure(x: ExperimentResult):
    plt = pyplot()
    plant = x.config.plant
    t = np.linspace(0.0, 10.0 * lag_sum(plant) + plant.delay, 2001)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.plot(t, step_response(plant, t), "k", lw=2.2, label=f"process {plant.describe()}")
    for label, spec, style in _models(x):
        ax.plot(t, step_response(spec, t), style, lw=1.2, label=f"{label}: {spec.describe()}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("y (unit step)")
    ax.set_title("Step responses of the process and the models")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return fig


def nyquist_figure(x: ExperimentResult):
    plt = pyplot()
    m = x.result.measurements
    plant = x.config.plant
    w_hi = 2.5 * (m["omega1"] or 1.0 / (plant.delay + lag_sum(plant)))
    w = np.logspace(-3, 0, 3000) * w_hi
    fig, ax = plt.subplots(figsize=(10, 5.5))
    g = frequency_response(plant, w)
    ax.plot(g.real, g.imag, "k", lw=2.2, label="process")
    for label, spec, style in _models(x):
        gm = frequency_response(spec, w)
        ax.plot(gm.real, gm.imag, style, lw=1.2, label=label)
    if m["Ku1"] and m["omega1"]:
        ax.plot([-1.0 / m["Ku1"]], [0.0], "o", mfc="none", mec="tab:red", mew=1.5, ms=8,
                label=f"-1/Ku1 at w1 = {m['omega1']:.4g} rad/s: describing-function estimate")
    if m["Ku2"] and m["omega2"]:
        ax.plot([0.0], [-m["omega2"] / m["Ku2"]], "s", mfc="none", mec="tab:green", mew=1.5,
                ms=8, label=f"-j w2/Ku2 at w2 = {m['omega2']:.4g} rad/s: "
                            "describing-function estimate")
    tuned = x.result.model
    if tuned is not None and tuned.a is not None and tuned.b is not None:
        spec = sopdt(tuned.K, tuned.theta, a=tuned.a, b=tuned.b)
        for lag, marker, color, name in ((math.pi, "o", "tab:red", "-180 deg"),
                                         (0.5 * math.pi, "s", "tab:green", "-90 deg")):
            hit = phase_point(spec, w, lag)
            if hit is not None:
                ax.plot([hit[1].real], [hit[1].imag], marker, color=color, ms=4,
                        label=f"tuned model at its {name} point, w = {hit[0]:.4g} rad/s")
    ax.axhline(0.0, color="0.6", lw=0.5)
    ax.axvline(0.0, color="0.6", lw=0.5)
    ax.set_xlabel("Re G(jw)")
    ax.set_ylabel("Im G(jw)")
    ax.set_title("Nyquist plot: process, models and the measured points\n"
                 "(open markers: describing-function estimates; filled: tuned model)",
                 fontsize=10)
    ax.axis("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    return fig


def closed_loop_responses(x: ExperimentResult, t_end: float | None = None) -> dict:
    """Setpoint and load step responses of the old and the new PID on the process, linear
    loop in deviation variables: {"t", "setpoint": {"old": y, "new": y}, "load": {...}}."""
    cfg, p = x.config, x.result.pid
    h = cfg.scan.sample_time
    plant = cfg.plant
    if t_end is None:
        t_end = 8.0 * (lag_sum(plant) + plant.delay)
    n = int(math.ceil(t_end / h))
    dplant = discretize(plant, h)
    old = cfg.pid
    settings = {"old": pid_record(old.kp, old.ti, old.td, old.deriv_filter)}
    if p is not None and p["Kp"] is not None:  # no new PID after a fault
        settings["new"] = pid_record(p["Kp"], p["Ti"], p["Td"], old.deriv_filter)
    out = {"t": np.arange(n) * h, "setpoint": {}, "load": {}}
    for name, pp in settings.items():
        out["setpoint"][name] = closed_loop(dplant, pp, np.ones(n), 0.0)[0]
        out["load"][name] = closed_loop(dplant, pp, np.zeros(n), 1.0)[0]
    return out


def closed_loop_figure(x: ExperimentResult):
    plt = pyplot()
    r = closed_loop_responses(x)
    old, p = x.config.pid, x.result.pid
    labels = {"old": f"old PID: Kp {old.kp:.4g}, Ti {old.ti:.4g} s, Td {old.td:.4g} s"}
    if p is not None and p["Kp"] is not None:
        labels["new"] = (f"new PID ({p['rule']}): Kp {p['Kp']:.4g}, Ti {p['Ti']:.4g} s,"
                         f" Td {p['Td']:.4g} s")
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, style in (("old", "0.4"), ("new", "tab:red")):
        if name in r["setpoint"]:
            ax.plot(r["t"], r["setpoint"][name], color=style, label=labels[name])
            bx.plot(r["t"], r["load"][name], color=style, label=labels[name])
    ax.axhline(1.0, color="k", lw=0.5, ls="--")
    ax.set_title("Setpoint step (unit) on the process")
    bx.set_title("Unit load step at the process input")
    for axis in (ax, bx):
        axis.set_xlabel("t [s]")
        axis.set_ylabel("pv (deviation)")
        axis.grid(True, alpha=0.3)
        axis.legend(fontsize=7)
    fig.tight_layout()
    return fig


def figures(x: ExperimentResult) -> dict:
    """{file name: Figure} for the experiment (no trace figure parts missing on an error)."""
    figs = {"trace.png": trace_figure(x), "step_responses.png": step_figure(x),
            "nyquist.png": nyquist_figure(x), "closed_loop.png": closed_loop_figure(x)}
    return figs


def write_plots(x: ExperimentResult, out_dir: str | Path, dpi: int = 110) -> list[Path]:
    """Write the figures as PNG files into out_dir (created); returns their paths."""
    plt = pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in figures(x).items():
        try:
            with atomic_path(out / name) as tmp:
                fig.savefig(tmp, dpi=dpi)
        finally:
            plt.close(fig)
        paths.append(out / name)
    return paths
