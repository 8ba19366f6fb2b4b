"""The autotune command: exit codes, one-line errors, JSON and CSV outputs."""

import csv
import json
import subprocess
import sys

import pytest

from scan_cycle.cli import main


@pytest.mark.parametrize(
    "text",
    [
        "[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\nbogus = 1\n",
        "[scan]\nsample_time = -1.0\n[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n",
        "[plant]\nnum = [1.0]\nden = [1.0, -1.0]\ndelay = 1.0\n",
        "[plant]\nnum = [1.0]\nden = [1.0, 1.0]\n",
    ],
)
def test_bad_config_exits_2_with_one_line(tmp_path, capsys, text):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("autotune: error: ")
    assert err.count("\n") == 1
    assert "Traceback" not in err


def test_console_script_bad_config_no_traceback(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[plant]\nnum = [1.0]\nden = [1.0, 1.0]\n")
    p = subprocess.run(
        [sys.executable, "-m", "scan_cycle.cli", "run", str(path)], capture_output=True, text=True
    )
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and "delay is required" in p.stderr


class _ClosedPipe:
    """A stdout whose reader has left (`autotune run | head -1` after the first line)."""

    def __init__(self, fd):
        self._fd = fd

    def write(self, text):
        raise BrokenPipeError(32, "Broken pipe")

    def flush(self):
        raise BrokenPipeError(32, "Broken pipe")

    def fileno(self):
        return self._fd


def test_a_reader_that_leaves_ends_the_command_quietly(tmp_path, capsys, monkeypatch):
    """No "autotune: error: None: Broken pipe": exit 1, nothing on stderr, and stdout's file
    descriptor then points at the null device (the interpreter's last flush goes there)."""
    out = tmp_path / "stdout"
    with open(out, "w") as f:
        monkeypatch.setattr(sys, "stdout", _ClosedPipe(f.fileno()))
        monkeypatch.setattr("scan_cycle.cli._command", lambda args: print("Status: done") or 0)
        rc = main(["run"])
        f.write("after")  # to the null device now, not the file
    assert rc == 1
    assert capsys.readouterr().err == ""
    assert out.read_text() == ""


@pytest.mark.slow
def test_run_default_writes_json_and_trace(tmp_path, capsys):
    j, t = tmp_path / "r.json", tmp_path / "t.csv"
    assert main(["run", "--json", str(j), "--trace", str(t)]) == 0
    out = capsys.readouterr().out
    assert "Status: done" in out and "Timeline:" in out and "true plant" in out
    d = json.loads(j.read_text())
    assert d["status"] == "done" and d["error"] is None
    assert d["model"]["K"] == pytest.approx(2.0, rel=1e-3)
    with open(t, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t", "sp", "pv", "cv", "phase", "phase_name"]
    assert len(rows) - 1 == d["experiment"]["scans"]
    assert {r[5] for r in rows[1:]} >= {"freeze", "gain_pretest", "relay1", "fit"}


@pytest.mark.slow
def test_run_error_exits_1(tmp_path, capsys):
    path = tmp_path / "short.toml"
    path.write_text(
        "[scan]\nmax_duration = 50.0\n[plant]\nnum = [2.0]\nden = [20.0, 12.0, 1.0]\n"
        "delay = 3.0\n[autotune]\nrelay_amplitude = 0.1\npretest_timeout = 20.0\n"
    )
    j = tmp_path / "r.json"
    assert main(["run", str(path), "--json", str(j)]) == 1
    d = json.loads(j.read_text())
    assert d["status"] == "error"
    assert d["error"]["name"] == "no_steady_state"
    assert "ERROR" in capsys.readouterr().out


def test_precompile_of_a_bad_config_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[plant]\nnum = [1.0]\nden = [1.0, 1.0]\n")
    assert main(["precompile", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("autotune: error: ") and err.count("\n") == 1


def test_every_command_runs_on_one_blas_thread(monkeypatch):
    from threadpoolctl import threadpool_info, threadpool_limits

    import scan_cycle.cli as cli

    def blas_threads():
        return {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}

    seen = []
    monkeypatch.setattr(cli, "_command", lambda args: seen.append(blas_threads()) or 0)
    with threadpool_limits(2, user_api="blas"):
        assert main(["tune", "result.json"]) == 0
        assert seen == [{1}] and blas_threads() == {2}  # restored after the command
