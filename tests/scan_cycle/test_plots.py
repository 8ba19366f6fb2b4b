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


@pytest.mark.slow
def test_trace_figure(experiment):
    from scan_cycle.report.plots import trace_figure

    fig = trace_figure(experiment)
    ax, bx = fig.axes
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["pv", "sp"]
    assert ax.get_ylabel() == "pv" and bx.get_ylabel() == "cv" and bx.get_xlabel() == "t [s]"
    # one shaded span per phase on each axis
    n_phases = len(experiment.result.phases)
    assert len(ax.patches) == n_phases and len(bx.patches) == n_phases
    texts = " ".join(t.get_text() for t in ax.texts)
    assert "K step" in texts and "dead time" in texts and texts.count("T = ") == 2
    assert len(ax.get_lines()[0].get_xdata()) == experiment.scans


@pytest.mark.slow
def test_step_and_nyquist_figures(experiment):
    from scan_cycle.report.plots import nyquist_figure, step_figure

    ax = step_figure(experiment).axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(ax.get_lines()) == 4
    assert labels[0].startswith("process") and labels[1].startswith("closed form")
    assert labels[2].startswith("refined") and labels[3].startswith("critically damped")
    assert ax.get_lines()[0].get_ydata()[-1] == pytest.approx(2.0, rel=1e-3)
    ax = nyquist_figure(experiment).axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(labels) == 6 and labels[4].startswith("measured w1")
    assert labels[5].startswith("measured w2")
    m = experiment.result.measurements
    w1_point = [ln for ln in ax.get_lines() if ln.get_label().startswith("measured w1")][0]
    assert w1_point.get_xdata()[0] == pytest.approx(-1 / m["Ku1"])
    assert ax.get_xlabel() == "Re G(jw)" and ax.get_ylabel() == "Im G(jw)"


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
