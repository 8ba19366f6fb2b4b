"""`autotune sweep --scheduler`: the same rows on a Dask distributed cluster as on the local
pool, and one-line errors for a missing Dask or a scheduler that does not answer."""

import builtins
import csv
from pathlib import Path

import pytest

from scan_cycle.cli import main

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SPEC = str(CONFIGS / "sweep_small.toml")
TIMED = "kernel_s"  # the loop's wall time: the one column that differs from run to run


def _rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k != TIMED} for r in csv.DictReader(f)]


@pytest.mark.slow
def test_rows_on_a_local_cluster_are_those_of_two_local_workers(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    local, remote = tmp_path / "local.csv", tmp_path / "cluster.csv"
    assert main(["sweep", SPEC, "--workers", "2", "--csv", str(local), "--no-progress"]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        rc = main(["sweep", SPEC, "--scheduler", cluster.scheduler_address, "--csv",
                   str(remote), "--no-progress"])
    out = capsys.readouterr().out
    assert rc == 0 and "8 experiments on 2 worker(s)" in out and "Done: 8" in out
    want = _rows(local)
    assert len(want) == 8 and {r["status"] for r in want} == {"done"}
    assert _rows(remote) == want


def test_scheduler_without_dask_is_one_line_naming_the_extra(monkeypatch, capsys):
    real_import = builtins.__import__

    def no_dask(name, *args, **kwargs):
        if name == "dask" or name.startswith(("dask.", "distributed")):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    assert main(["sweep", SPEC, "--scheduler", "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert err == "autotune: error: --scheduler needs Dask: pip install " \
                  "'relay-autotuner[cluster]'\n"


def test_scheduler_that_does_not_answer_is_one_line(monkeypatch, capsys):
    pytest.importorskip("distributed")
    monkeypatch.setattr("scan_cycle.sweep.cluster.CONNECT_TIMEOUT_S", 1.0)
    monkeypatch.setattr("scan_cycle.precompile.compile_for_cold_start", lambda: None)
    assert main(["sweep", SPEC, "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("autotune: error: --scheduler tcp://127.0.0.1:9: no Dask scheduler")
    assert err.count("\n") == 1


def test_workers_and_scheduler_together_are_refused(capsys):
    assert main(["sweep", SPEC, "--workers", "2", "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert "give --workers or --scheduler, not both" in capsys.readouterr().err
