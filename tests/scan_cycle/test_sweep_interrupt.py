"""A sweep's rows reach its CSV as they finish, and Ctrl-C keeps them: the partial summary, the
rows in --csv and --json, exit status 130 and no traceback (also for real, with SIGINT sent to
the command in a subprocess while its worker pool runs)."""

import csv
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from scan_cycle.cli import main
from scan_cycle.sweep import engine as sweep

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _row(i: int) -> dict:
    row = dict.fromkeys(sweep.COLUMNS, math.nan)
    row.update(index=i, plant="p.toml", gain_scale=1.0, tc_scale=1.0, delay_scale=1.0,
               noise_std=0.0, seed=i, status="done", error="", warnings="", form="", scans=7)
    return row


def _read(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_rows_are_written_in_task_order_as_soon_as_the_rows_before_are_in():
    f = io.StringIO()
    out = sweep.CsvRows(f)
    out.add(_row(0))
    out.add(_row(2))  # waits for row 1
    assert [r["index"] for r in csv.DictReader(io.StringIO(f.getvalue()))] == ["0"]
    out.add(_row(1))
    assert [r["index"] for r in csv.DictReader(io.StringIO(f.getvalue()))] == ["0", "1", "2"]
    out.add(_row(5))  # after a gap: written by finish
    out.finish([_row(i) for i in (0, 1, 2, 5)])
    assert [r["index"] for r in csv.DictReader(io.StringIO(f.getvalue()))] == ["0", "1", "2",
                                                                               "5"]


def test_ctrl_c_in_a_sweep_keeps_the_finished_rows(tmp_path, capsys, monkeypatch):
    def run_task(index, task):
        if index == 5:
            raise KeyboardInterrupt
        return _row(index)

    monkeypatch.setattr("scan_cycle.precompile.compile_for_cold_start", lambda: None)
    monkeypatch.setattr(sweep, "run_task", run_task)
    c, j = tmp_path / "rows.csv", tmp_path / "sweep.json"
    rc = main(["sweep", str(CONFIGS / "sweep_small.toml"), "--workers", "1", "--csv", str(c),
               "--json", str(j)])
    out = capsys.readouterr()
    assert rc == 130 and "Traceback" not in out.err
    assert "interrupted after 5 of 8 experiments" in out.out and "Done: 5" in out.out
    assert [r["index"] for r in _read(c)] == ["0", "1", "2", "3", "4"]
    d = json.loads(j.read_text())
    assert d["interrupted"] is True and d["planned"] == 8 and len(d["rows"]) == 5
    assert d["summary"]["experiments"] == 5
    assert sorted(os.listdir(tmp_path)) == ["rows.csv", "sweep.json"]


def test_rows_reach_the_file_while_the_sweep_runs(tmp_path, monkeypatch):
    seen = []

    def on_row(row):
        seen.append(row["index"])

    calls = []

    def run_task(index, task):
        calls.append(index)
        return _row(index)

    monkeypatch.setattr(sweep, "run_task", run_task)
    spec = sweep.load_sweep_spec(CONFIGS / "sweep_small.toml")
    res = sweep.run_sweep(spec, workers=1, progress=False, on_row=on_row)
    assert seen == calls == list(range(8)) and not res.interrupted and res.planned == 8


@pytest.mark.slow
def test_sigint_to_the_sweep_command_keeps_the_rows_and_exits_130(tmp_path):
    """The real thing: `autotune sweep` with two workers in a subprocess, SIGINT once rows have
    landed in the CSV (its temporary file beside rows.csv)."""
    spec = tmp_path / "long.toml"
    spec.write_text(f'[sweep]\nplants = ["{CONFIGS / "plant1.toml"}"]\n'
                    "noise_fraction = [0.01]\nseeds = 5000\nindex = false\n")
    c, j = tmp_path / "rows.csv", tmp_path / "sweep.json"
    # SIGINT to its default in the child: a shell without job control starts background
    # commands with SIGINT ignored, and Python then keeps ignoring it
    p = subprocess.Popen([sys.executable, "-m", "scan_cycle.cli", "sweep", str(spec),
                          "--workers", "2", "--csv", str(c), "--json", str(j)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 300  # a cold numba cache compiles first
    landed = 0
    while landed < 40 and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.05)
        landed = sum(sum(1 for _ in open(t)) - 1 for t in tmp_path.glob(".rows.*.tmp.csv"))
    assert p.poll() is None, "the sweep ended before the interrupt"
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    rows = _read(c)
    assert landed >= 40 and len(rows) >= landed
    assert len(rows) < 5000 and f"interrupted after {len(rows)} of 5000" in out
    assert all(None not in r.values() and len(r) == len(sweep.COLUMNS) for r in rows)  # whole
    indices = [int(r["index"]) for r in rows]
    assert indices == sorted(set(indices))
    assert {r["status"] for r in rows} <= {"done", "error"}
    d = json.loads(j.read_text())
    assert d["interrupted"] is True and [r["index"] for r in d["rows"]] == indices
    assert d["summary"]["experiments"] == len(rows)
    assert sorted(os.listdir(tmp_path)) == ["long.toml", "rows.csv", "sweep.json"]
