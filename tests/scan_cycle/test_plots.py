"""Figures of an experiment: PNG files that open, and the artists each figure holds."""

import builtins
import sys

import numpy as np
import pytest

from scan_cycle.cli import main

pytest.importorskip("matplotlib")


@pytest.fixture(scope="module")
def experiment():
    from scan_cycle.config import load_config
    from scan_cycle.experiment import run_experiment

    return run_experiment(load_config(None))


def _inside_figure_and_apart(fig):
    """Every text of the figure drawn whole inside it; the legends beside the axes, not on
    them; returns the legends' texts."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    drawn = fig.get_tightbbox(renderer)  # inches, everything drawn: texts, ticks, legends
    assert drawn.x0 >= 0.0 and drawn.y0 >= 0.0
    assert drawn.x1 <= fig.get_figwidth() and drawn.y1 <= fig.get_figheight()
    legends = fig.legends + [a.get_legend() for a in fig.axes if a.get_legend()]
    for legend in legends:
        e = legend.get_window_extent(renderer)
        for a in fig.axes:
            assert not e.overlaps(a.get_window_extent(renderer))
    for a, b in zip(legends, legends[1:], strict=False):
        assert not a.get_window_extent(renderer).overlaps(b.get_window_extent(renderer))
    return [t.get_text() for legend in legends for t in legend.get_texts()]


@pytest.mark.slow
def test_trace_figure(experiment):
    from scan_cycle.report.plots import trace_figure

    fig = trace_figure(experiment)
    ax, bx = fig.axes
    assert ax.get_ylabel() == "pv" and bx.get_ylabel() == "cv" and bx.get_xlabel() == "t [s]"
    # one shaded span per phase on each axis, no text on the curves: names in the keys
    n_phases = len(experiment.result.phases)
    assert len(ax.patches) == n_phases and len(bx.patches) == n_phases
    assert len(ax.texts) == 0 and len(bx.texts) == 0
    signals, phases = ([t.get_text() for t in legend.get_texts()] for legend in fig.legends)
    assert phases == [ph["phase"] for ph in experiment.result.phases]
    assert signals[:2] == ["pv", "sp"] and signals[-1] == "cv"
    m = experiment.result.measurements
    assert signals[2] == f"K step: dy = {0.1 * m['K']:.4g}, K = {m['K']:.4g}"
    assert signals[3].startswith(f"dead time {m['dead_time']:.4g} s")
    # one period bar: the record needed no second experiment
    assert m["period2"] is None
    assert signals[4] == f"period 1: T = {m['period1']:.4g} s"
    assert not any(sig.startswith("period 2") for sig in signals)
    assert len(_inside_figure_and_apart(fig)) == len(signals) + len(phases)
    assert len(ax.get_lines()[0].get_xdata()) == experiment.scans
    # each period bar spans one period and lies above the pv of its phase
    pv, t = experiment.trace.pv, experiment.trace.t
    for line in ax.get_lines():
        if line.get_label().startswith("period"):
            (t0, t1), (y, _) = line.get_xdata(), line.get_ydata()
            assert t1 - t0 == pytest.approx(m[f"period{line.get_label()[7]}"])
            assert y > pv[(t >= t0) & (t <= t1)].max()


@pytest.mark.slow
def test_step_and_nyquist_figures(experiment):
    from scan_cycle.report.plots import nyquist_figure, step_figure

    ax = step_figure(experiment).axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    # no refinement without the second experiment: the closed form, the record fit and the
    # critically damped model
    assert len(ax.get_lines()) == 4
    assert labels[0].startswith("process") and labels[1].startswith("closed form")
    assert labels[2].startswith("record fit") and labels[3].startswith("critically damped")
    assert ax.get_lines()[0].get_ydata()[-1] == pytest.approx(2.0, rel=1e-3)
    fig = nyquist_figure(experiment)
    ax = fig.axes[0]
    labels = _inside_figure_and_apart(fig)
    assert len(labels) == 7  # (no w2: one describing-function estimate)
    assert labels[4].startswith("-1/Ku1 at w1")
    assert labels[4].endswith("describing-function estimate")
    assert labels[5].startswith("tuned model at its -180 deg point")
    assert labels[6].startswith("tuned model at its -90 deg point")
    m = experiment.result.measurements
    def point(start):
        return [ln for ln in ax.get_lines() if ln.get_label().startswith(start)][0]

    assert point("-1/Ku1 at w1").get_xdata()[0] == pytest.approx(-1 / m["Ku1"])
    # the tuned model's points lie on its axes crossings: phase -180 and -90 degrees
    p180, p90 = point("tuned model at its -180"), point("tuned model at its -90")
    assert p180.get_ydata()[0] == pytest.approx(0.0, abs=1e-4)
    assert p90.get_xdata()[0] == pytest.approx(0.0, abs=1e-4)
    assert p180.get_xdata()[0] == pytest.approx(-1 / m["Ku1"], rel=0.05)
    assert ax.get_xlabel() == "Re G(jw)" and ax.get_ylabel() == "Im G(jw)"


def test_phase_point_of_a_first_order_lag_and_a_negative_gain():
    from plant_sim.model import PlantSpec
    from scan_cycle.report.plots import phase_point

    w = np.logspace(-3, 2, 4000)
    for gain in (2.0, -2.0):
        wk, g = phase_point(PlantSpec((gain,), (5.0, 1.0), 0.0), w, np.pi / 4)
        assert wk == pytest.approx(0.2, rel=1e-5)  # atan(5 w) = 45 deg
        assert g == pytest.approx(gain / (1 + 1j), rel=1e-5)
    assert phase_point(PlantSpec((1.0,), (5.0, 1.0), 0.0), w, np.pi) is None  # never -180


@pytest.mark.slow
def test_closed_loop_responses(experiment):
    from scan_cycle.report.plots import closed_loop_figure, closed_loop_responses

    r = closed_loop_responses(experiment)
    h = experiment.config.scan.sample_time
    iae = {k: np.sum(np.abs(v)) * h for k, v in r["load"].items()}
    p = experiment.result.pid
    # SIMC on plant 1 does not overshoot the load step: IAE = integral of the error = Ti/Kp
    assert iae["new"] == pytest.approx(p["Ti"] / p["Kp"], rel=1e-3)
    assert max(r["setpoint"]["new"]) < 1.2  # SIMC with P on the error: moderate overshoot
    for k in ("old", "new"):
        assert r["setpoint"][k][-1] == pytest.approx(1.0, abs=1e-3)
        assert r["load"][k][-1] == pytest.approx(0.0, abs=1e-3)
    fig = closed_loop_figure(experiment)
    ax, bx = fig.axes
    assert len(ax.get_lines()) == 3 and len(bx.get_lines()) == 2  # + setpoint line
    labels = [t.get_text() for t in bx.get_legend().get_texts()]
    assert labels[0].startswith("old PID") and labels[1].startswith("new PID (simc)")


@pytest.mark.slow
def test_run_plot_writes_pngs(tmp_path, capsys):
    import matplotlib.image

    out = tmp_path / "figs"
    assert main(["run", "--plot", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    for name in ("trace.png", "step_responses.png", "nyquist.png", "closed_loop.png"):
        img = matplotlib.image.imread(out / name)
        assert img.ndim == 3 and img.shape[0] >= 400 and img.shape[1] >= 600, name
        assert img[..., :3].std() > 0.05


def test_missing_matplotlib_is_a_one_line_error(monkeypatch, capsys, tmp_path):
    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError("no matplotlib")
        return real_import(name, *args, **kwargs)

    for mod in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setattr(builtins, "__import__", fake_import)
    assert main(["run", "--plot", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("autotune: error: ") and err.count("\n") == 1
    assert "relay-autotuner[plot]" in err
