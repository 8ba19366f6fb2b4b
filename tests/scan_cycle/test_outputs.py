"""The files a command writes: their paths checked before the run, each written whole or not at
all (a temporary file renamed over the target), and Ctrl-C without a traceback."""

import argparse
import json
import os
from pathlib import Path

import numpy as np
import pytest

from scan_cycle import cli
from scan_cycle.cli import main
from scan_cycle.trace import Trace

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SLOW_SCAN = CONFIGS / "plant1_slow_scan.toml"
MISSING = "/nonexistent/folder/out"


def _not_reached(*args, **kwargs):
    raise AssertionError("the run started before the output paths were checked")


@pytest.fixture
def no_run(monkeypatch):
    """Every way a command starts its work fails the test."""
    monkeypatch.setattr("scan_cycle.precompile.compile_for_cold_start", _not_reached)
    monkeypatch.setattr("scan_cycle.experiment.run_experiment", _not_reached)
    monkeypatch.setattr("scan_cycle.can.cli.run_can", _not_reached)
    monkeypatch.setattr("scan_cycle.retune.retune", _not_reached)
    monkeypatch.setattr("scan_cycle.sweep.engine.run_sweep", _not_reached)


def _result_json(tmp_path) -> str:
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"status": "done", "model": {"K": 2, "theta": 3, "a": 20,
                                                            "b": 12},
                                "measurements": {}, "pid": {"rule": "simc"}}))
    return str(path)


@pytest.mark.parametrize("args, message", [
    (["run", "--json", MISSING + ".json"], "--json /nonexistent/folder/out.json: the folder"),
    (["run", "--trace", MISSING + ".csv"], "--trace /nonexistent/folder/out.csv: the folder"),
    (["run", "--report", MISSING + ".md"], "--report /nonexistent/folder/out.md: the folder"),
    (["run", "--plot", "FILE"], "exists and is not a folder"),
    (["run", "--json", "DIR"], "is a folder, not a file"),
    (["tune", "RESULT", "--json", MISSING + ".json"], "--json /nonexistent/folder/out.json"),
    (["sweep", str(CONFIGS / "sweep_small.toml"), "--json", MISSING + ".json"],
     "--json /nonexistent/folder/out.json: the folder does not exist"),
    (["can", "--interface", "virtual", "--channel", "x", "--emulate", "--json",
      MISSING + ".json"], "--json /nonexistent/folder/out.json: the folder does not exist"),
])
def test_output_paths_are_checked_before_the_run(tmp_path, capsys, no_run, args, message):
    (tmp_path / "file").write_text("")
    subs = {"FILE": str(tmp_path / "file"), "DIR": str(tmp_path), "RESULT": _result_json(tmp_path)}
    assert main([subs.get(a, a) for a in args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("autotune: error: ") and message in err and err.count("\n") == 1


def test_figures_whose_buffers_exceed_1_gib_are_refused_before_the_run(tmp_path, capsys,
                                                                        no_run):
    """1e7 scans at most: 0.34 GiB of trace, and 1.34 GiB more for the trace figure."""
    path = tmp_path / "fine.toml"
    path.write_text("[scan]\nsample_time = 0.002\n[plant]\nnum = [2.0]\n"
                    "den = [20.0, 12.0, 1.0]\ndelay = 3.0\n")
    for args in (["--plot", str(tmp_path / "f")], ["--report", str(tmp_path / "r.md")]):
        assert main(["run", str(path), *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith("autotune: error: the run's buffers would take") and \
            "(the trace figure 1.34 GiB)" in err and err.endswith("lower [scan] max_duration\n")


def test_a_json_that_fails_half_way_leaves_the_old_file(tmp_path):
    path = tmp_path / "r.json"
    path.write_text('{"old": true}')
    args = argparse.Namespace(json=str(path), trace=None, plot=None, report=None)
    with pytest.raises(TypeError):  # json.dump has written '{"a": 1, "b": ' by then
        cli._write_outputs(args, None, {"a": 1, "b": object()})
    assert path.read_text() == '{"old": true}'
    assert os.listdir(tmp_path) == ["r.json"]


def test_a_trace_that_fails_half_way_leaves_the_old_file(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("old")
    n = 10_000  # several buffers of rows before the bad phase
    phase = np.zeros(n, dtype=np.int8)
    phase[-1] = 100  # no such phase: the row cannot be written
    tr = Trace.from_arrays(0.01, 1.0, np.ones(n), np.ones(n), phase)
    with pytest.raises(IndexError):
        tr.to_csv(path)
    assert path.read_text() == "old"
    assert os.listdir(tmp_path) == ["t.csv"]


def test_ctrl_c_ends_a_command_without_a_traceback(capsys, monkeypatch):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_command", interrupted)
    assert main(["run"]) == 130
    assert capsys.readouterr().err == "autotune: interrupted\n"


@pytest.mark.slow
def test_figures_and_report_are_renamed_into_place(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from scan_cycle.config import load_config
    from scan_cycle.experiment import run_experiment
    from scan_cycle.report.markdown import write_report

    renames = []
    real_replace = os.replace

    def replace(src, dst):
        renames.append((Path(src), Path(dst)))
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    x = run_experiment(load_config(SLOW_SCAN))
    report = write_report(x, tmp_path / "report.md")
    targets = {dst.relative_to(tmp_path).as_posix() for _, dst in renames}
    assert targets == {"report.md", "report_figures/trace.png", "report_figures/nyquist.png",
                       "report_figures/step_responses.png", "report_figures/closed_loop.png"}
    for src, dst in renames:
        assert src.parent == dst.parent and src.name.startswith(".") and src.suffix == dst.suffix
    assert report.read_text().startswith("# Autotune report")
    assert sorted(p.name for p in (tmp_path / "report_figures").iterdir()) == sorted(
        ["trace.png", "nyquist.png", "step_responses.png", "closed_loop.png"])
