"""Batch sweeps: spec parsing and its errors, grid expansion, parallel rows equal to direct
runs, summary statistics, error counts, progress output and the command line."""

import csv
import io
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from plant_sim.model import PlantSpec
from plant_sim.quality import quality_index, sopdt
from scan_cycle.cli import main
from scan_cycle.config import load_config
from scan_cycle.experiment import run_experiment
from scan_cycle.sweep import engine as sweep
from scan_cycle.sweep.spec import (
    SweepSpecError,
    load_sweep_spec,
    parse_sweep_spec,
    perturb,
    true_sopdt,
)

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
PLANT1 = str(CONFIGS / "plant1.toml")
PLANT3 = str(CONFIGS / "plant3.toml")


def spec_of(body: str, base=CONFIGS):
    return parse_sweep_spec(body, "spec.toml", base)


# --- spec parsing and grid expansion -------------------------------------------------------


def test_grid_expands_plants_scales_noise_and_seeds():
    s = spec_of('[sweep]\nplants = ["plant1.toml", "plant3.toml"]\nnoise_std = [0.0, 0.01]\n'
                'seeds = 3\nfirst_seed = 7\n[grid]\ngain = [1.0, 2.0]\ndelay = [0.5, 1.0, 1.5]\n')
    assert len(s.variants) == 2 * 2 * 3
    assert s.seeds == (7, 8, 9)
    tasks = s.tasks()
    # zero noise runs once per variant (the seed changes nothing), 0.01 runs every seed
    assert len(tasks) == 12 * (1 + 3)
    assert [t.seed for t in tasks[:4]] == [7, 7, 8, 9]
    assert [t.noise_std for t in tasks[:4]] == [0.0, 0.01, 0.01, 0.01]
    assert [t.variant for t in tasks] == sorted(t.variant for t in tasks)  # plant by plant
    v = s.variants[1 * 3 + 0]  # plant 1, gain x2, delay x0.5
    assert (v.plant, v.gain_scale, v.tc_scale, v.delay_scale) == ("plant1.toml", 2.0, 1.0, 0.5)
    assert v.config.plant.gain == pytest.approx(4.0)
    assert v.config.plant.delay == pytest.approx(1.5)
    assert v.sopdt.K == pytest.approx(4.0) and v.sopdt.theta == pytest.approx(1.5)
    assert v.config.tuner.relay_amplitude == 0.1  # the rest of the config is the file's
    assert s.variants[6].plant == "plant3.toml" and s.variants[6].sopdt is None


def test_defaults_take_noise_and_seed_from_the_config(tmp_path):
    (tmp_path / "p.toml").write_text(
        Path(PLANT1).read_text().replace("delay = 3.0", "delay = 3.0\nnoise_std = 0.003\nseed = 42")
    )
    s = spec_of('[sweep]\nplants = ["p.toml"]\n', tmp_path)
    assert [(t.noise_std, t.seed) for t in s.tasks()] == [(0.003, 42)]
    assert s.index is True


def test_conditions_apply_to_every_plant_over_its_config():
    s = spec_of('[sweep]\nplants = ["plant1.toml", "plant3.toml"]\n[conditions]\n'
                'quantization = 0.01\ndrift = -0.002\n')
    for v in s.variants:
        p = v.config.process
        assert (p.quantization, p.drift, p.spike_rate, p.backlash) == (0.01, -0.002, 0.0, 0.0)
    plain = spec_of('[sweep]\nplants = ["plant1.toml"]\n')
    assert plain.variants[0].config.process.quantization == 0.0


def test_true_sopdt_of_an_integrating_plant_is_none():
    assert true_sopdt(PlantSpec((1.0,), (5.0, 1.0, 0.0), 2.0)) is None


def test_noise_fraction_is_of_k_times_relay_amplitude():
    s = spec_of('[sweep]\nplants = ["plant1.toml"]\nnoise_fraction = [0.01, 0.03]\nseeds = [4]\n'
                '[grid]\ngain = [1.0, 0.5]\n')
    stds = [t.noise_std for t in s.tasks()]
    assert stds == pytest.approx([0.01 * 0.2, 0.03 * 0.2, 0.01 * 0.1, 0.03 * 0.1])


def test_perturb_scales_gain_time_constants_and_delay():
    p = PlantSpec((2.0,), (20.0, 12.0, 1.0), 3.0)  # 2 e^-3s / ((10s+1)(2s+1))
    q = perturb(p, 1.5, 2.0, 0.5)
    ref = PlantSpec.from_factored(3.0, (20.0, 4.0), (), 1.5)
    assert q.num == pytest.approx(ref.num) and q.den == pytest.approx(ref.den)
    assert q.delay == 1.5
    t = true_sopdt(q)
    assert (t.K, t.theta, t.T1, t.T2) == pytest.approx((3.0, 1.5, 20.0, 4.0))
    lead = PlantSpec.from_factored(1.0, (10.0, 5.0), (2.0,), 1.0)
    assert perturb(lead, 1.0, 3.0, 1.0).num == pytest.approx((6.0, 1.0))  # the lead scales too


def test_true_sopdt_only_for_real_second_order_without_zeros():
    t = true_sopdt(PlantSpec((4.0,), (50.0, 20.0, 2.0), 1.0))  # 2 e^-s / (5s+1)^2
    assert (t.K, t.theta, t.T1, t.T2) == pytest.approx((2.0, 1.0, 5.0, 5.0))
    assert true_sopdt(PlantSpec((1.0,), (10.0, 1.0), 1.0)) is None  # first order
    assert true_sopdt(PlantSpec((1.0,), (4.0, 1.0, 1.0), 1.0)) is None  # underdamped
    assert true_sopdt(PlantSpec.from_factored(1.0, (10.0, 5.0), (2.0,), 1.0)) is None  # a lead
    assert true_sopdt(load_config(PLANT3).plant) is None


@pytest.mark.parametrize(
    "body, message",
    [
        ('[sweep]\nplants = ["plant1.toml"]\nbogus = 1\n', "unknown key [sweep] bogus"),
        ('[sweep]\nplants = ["plant1.toml"]\n[grid]\nlags = [1.0]\n', "unknown key [grid] lags"),
        ('[sweep]\nplants = ["plant1.toml"]\n[extra]\n', "unknown section [extra]"),
        ("[grid]\ngain = [1.0]\n", "[sweep] section is required"),
        ("[sweep]\nseeds = 3\n", "plants is required"),
        ("[sweep]\nplants = []\n", "plants must be a non-empty list"),
        ('[sweep]\nplants = "plant1.toml"\n', "plants must be a non-empty list"),
        ('[sweep]\nplants = ["missing.toml"]\n', "cannot read config"),
        ('[sweep]\nplants = ["plant1.toml"]\nnoise_std = [-0.1]\n', "noise_std must be"),
        ('[sweep]\nplants = ["plant1.toml"]\nnoise_std = ["a"]\n', "noise_std must be"),
        ('[sweep]\nplants = ["plant1.toml"]\nnoise_std = [0.1, 0.1]\n', "twice"),
        ('[sweep]\nplants = ["plant1.toml"]\nnoise_std = 0.1\nnoise_fraction = 0.1\n', "not both"),
        ('[sweep]\nplants = ["plant1.toml"]\nseeds = 0\n', "seeds must be a count >= 1"),
        ('[sweep]\nplants = ["plant1.toml"]\nseeds = 2.5\n', "seeds must be a count >= 1"),
        ('[sweep]\nplants = ["plant1.toml"]\nseeds = [1, true]\n', "whole numbers"),
        ('[sweep]\nplants = ["plant1.toml"]\nseeds = [1, 1]\n', "seed twice"),
        ('[sweep]\nplants = ["plant1.toml"]\nseeds = [1]\nfirst_seed = 2\n', "seed count"),
        ('[sweep]\nplants = ["plant1.toml"]\nfirst_seed = 2\n', "needs seeds"),
        ('[sweep]\nplants = ["plant1.toml"]\nindex = 1\n', "index must be true or false"),
        ('[sweep]\nplants = ["plant1.toml"]\n[grid]\ngain = [0.0]\n', "[grid] gain must be"),
        ('[sweep]\nplants = ["plant1.toml"]\n[grid]\ndelay = [-1.0]\n', "[grid] delay must be"),
        ("[sweep\n", "not valid TOML"),
        ('[sweep]\nplants = ["plant1.toml"]\n[conditions]\nnoise_std = 0.1\n',
         "unknown key [conditions] noise_std"),
        ('[sweep]\nplants = ["plant1.toml"]\n[conditions]\nspike_rate = 2.0\n',
         "[conditions] spike_rate is a probability"),
        ('[sweep]\nplants = ["plant1.toml"]\n[conditions]\nbacklash = -0.5\n',
         "[conditions] backlash must be at least 0"),
    ],
)
def test_bad_specs_are_one_line_errors(body, message):
    with pytest.raises(SweepSpecError) as e:
        spec_of(body)
    text = str(e.value)
    assert message in text and "\n" not in text and text.startswith("spec.toml: ")


def test_bad_plant_config_names_the_file(tmp_path):
    (tmp_path / "bad.toml").write_text("[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1\nx = 1\n")
    with pytest.raises(SweepSpecError, match=r"bad\.toml: unknown key \[plant\] x"):
        spec_of('[sweep]\nplants = ["bad.toml"]\n', tmp_path)


def test_example_specs_load():
    big = load_sweep_spec(CONFIGS / "sweep_plant1_noise.toml")
    assert len(big.tasks()) == 10_000
    assert {round(t.noise_std, 12) for t in big.tasks()} == {0.002, 0.006}
    assert len(load_sweep_spec(CONFIGS / "sweep_small.toml").tasks()) == 8


# --- the index I ----------------------------------------------------------------------------


def test_model_index_equals_quality_index_and_is_cached():
    s = spec_of('[sweep]\nplants = ["plant1.toml"]\n')
    sweep._init(s.variants, True)
    plant = s.variants[0].config.plant
    got = sweep.model_index(0, 1.99, 3.05, 21.0, 12.2)
    assert got == quality_index(plant, sopdt(1.99, 3.05, a=21.0, b=12.2))
    assert got > 0.0 and len(sweep._RESPONSES) == 1
    y = sweep._RESPONSES[0][2]
    assert sweep.model_index(0, 2.0, 3.0, 20.0, 12.0) < 1e-9  # the true plant itself
    assert sweep._RESPONSES[0][2] is y  # not recomputed
    assert math.isnan(sweep.model_index(0, 2.0, 3.0, None, 12.0))


# --- summary and progress -------------------------------------------------------------------


def _row(i, status="done", error="", K_err=math.nan, index=math.nan, warnings="", plant="p1"):
    r = dict.fromkeys(sweep.COLUMNS, math.nan)
    r.update(index=i, plant=plant, gain_scale=1.0, tc_scale=1.0, delay_scale=1.0,
             noise_std=0.01, seed=i, status=status, error=error, warnings=warnings,
             K_err=K_err, I=index)
    return r


def test_summary_statistics_on_known_values():
    # |K_err| = 0, 1, ..., 100 (signs alternate): median 50, p95 95; I = 0.01 * (0..100)
    rows = [_row(i, K_err=i * (-1) ** i, index=0.01 * i) for i in range(101)]
    rows += [_row(101, "error", "no_oscillation"), _row(102, "error", "not_converging"),
             _row(103, "error", "no_oscillation", warnings="noise_high"),
             _row(104, "error", "exception: ValueError: boom", plant="p2")]
    rows[0]["warnings"] = "noise_high+high_order"
    s = sweep.summarize(rows)
    assert s["experiments"] == 105 and s["done"] == 101
    assert s["stats"]["K_err"] == {"n": 101, "median": 50.0, "p95": 95.0}
    assert s["stats"]["I"]["median"] == pytest.approx(0.5)
    assert s["stats"]["I"]["p95"] == pytest.approx(0.95)
    assert s["stats"]["T1_err"] == {"n": 0, "median": None, "p95": None}
    assert s["errors"] == {"no_oscillation": 2, "exception": 1, "not_converging": 1}
    assert list(s["errors"]) == ["no_oscillation", "exception", "not_converging"]
    assert s["warnings"] == {"noise_high": 2, "high_order": 1}
    assert [g["group"] for g in s["groups"]] == ["p1 noise 0.01", "p2 noise 0.01"]
    assert s["groups"][1]["experiments"] == 1 and s["groups"][1]["errors"] == {"exception": 1}


def test_summary_ignores_errors_of_failed_runs_and_nan():
    rows = [_row(0, K_err=0.02), _row(1, K_err=math.nan), _row(2, "error", "x", K_err=5.0)]
    assert sweep.summarize(rows)["stats"]["K_err"] == {"n": 1, "median": 0.02, "p95": 0.02}


def test_printed_summary_has_counts_and_percent():
    rows = [_row(i, K_err=0.01 * i, index=0.1) for i in range(5)] + [_row(5, "error", "aborted")]
    res = sweep.SweepResult("x.toml", rows, sweep.summarize(rows), 2, 1.0)
    text = sweep.format_summary(res)
    assert "6 experiments on 2 worker(s)" in text
    assert "Done: 5, errors: 1 (aborted 1)" in text
    all_line = [ln for ln in text.splitlines() if ln.strip().startswith("all")][0]
    assert "2.00/3.80" in all_line and "0.1/0.1" in all_line  # |K err| in %, I as is


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_not_a_tty_writes_once_per_ten_percent():
    out = io.StringIO()
    p = sweep.progress_bar(1000, out)
    for _ in range(1000):
        p.update(1)
    p.close()
    states = [s for s in out.getvalue().split("\r") if s]
    assert len(states) <= 12 and out.getvalue().endswith("\n")  # 0, 10, ..., 100 %; close
    assert [f"{100 * k}/1000" in states[k] for k in range(11)] == [True] * 11
    assert "100/1000" in states[1] and "1000/1000" in states[-1] and "100%" in states[-1]


def test_progress_on_a_tty_redraws_in_place():
    out = _Tty()
    p = sweep.progress_bar(50, out)
    for _ in range(50):
        p.update(1)
    p.close()
    text = out.getvalue()
    assert text.startswith("\r") and 2 <= text.count("\r") <= 3  # redraws are throttled
    assert text.count("\n") == 1 and text.endswith("\n")
    assert "50/50" in text.rsplit("\r", 1)[1]
    silent = io.StringIO()
    q = sweep.progress_bar(5, silent, enabled=False)
    q.update(5)
    q.close()
    assert silent.getvalue() == ""


def test_progress_starts_no_thread():
    """No tqdm monitor thread: it would take the bar's lock beside the sweep (see _Bar)."""
    import threading

    before = set(threading.enumerate())
    p = sweep.progress_bar(50, io.StringIO())
    p.update(1)
    assert set(threading.enumerate()) == before
    p.close()


def test_progress_cut_short_ends_its_line():
    out = _Tty()
    p = sweep.progress_bar(50, out)
    p.update(20)
    p.close()  # as after Ctrl-C
    assert out.getvalue().endswith("\n") and "20/50" in out.getvalue().rsplit("\r", 1)[1]


# --- whole sweeps ---------------------------------------------------------------------------

COMPARED = ("status", "error", "form", "K", "theta", "T1", "T2", "a", "b", "Kp", "Ti", "Td",
            "scans")


def _direct_row(spec, task):
    v = spec.variants[task.variant]
    cfg = replace(v.config, process=replace(v.config.process, noise_std=task.noise_std,
                                            seed=task.seed))
    x = run_experiment(cfg)
    r, m = x.result, x.result.model
    assert r.status == "done"
    return dict(status="done", error="", scans=x.scans, I=x.quality["model"], form=m.form,
                K=m.K, theta=m.theta, T1=m.T1, T2=m.T2, a=m.a, b=m.b, Kp=r.pid["Kp"],
                Ti=r.pid["Ti"], Td=r.pid["Td"])


@pytest.mark.slow
def test_parallel_sweep_rows_equal_direct_runs():
    spec = load_sweep_spec(CONFIGS / "sweep_small.toml")
    res = sweep.run_sweep(spec, workers=2, progress=False)
    assert res.workers == 2 and [r["index"] for r in res.rows] == list(range(8))
    for task, row in zip(spec.tasks(), res.rows, strict=True):
        want = _direct_row(spec, task)
        got = {k: (None if isinstance(row[k], float) and math.isnan(row[k]) else row[k])
               for k in COMPARED}
        assert got == {k: want[k] for k in COMPARED}
        assert row["I"] == want["I"]
        assert row["noise_std"] == task.noise_std and row["seed"] == task.seed
        v = spec.variants[task.variant]
        if v.sopdt is not None:
            assert row["K_err"] == row["K"] / v.sopdt.K - 1.0
            assert row["T2_err"] == row["T2"] / v.sopdt.T2 - 1.0
            assert abs(row["T1_err"]) < 0.05
        else:
            assert math.isnan(row["K_err"]) and math.isnan(row["T1_err"])
    assert res.summary["done"] == 8 and res.summary["errors"] == {}
    assert res.summary["stats"]["K_err"]["n"] == 4 and res.summary["stats"]["I"]["n"] == 8


def _faulty_spec(tmp_path):
    bad = Path(PLANT1).read_text().replace("relay_amplitude = 0.1", "relay_amplitude = 60.0")
    (tmp_path / "limits.toml").write_text(bad)
    short = Path(PLANT1).read_text().replace("[scan]", "[scan]\nmax_duration = 50.0")
    (tmp_path / "short.toml").write_text(short)
    spec = tmp_path / "faults.toml"
    spec.write_text('[sweep]\nplants = ["limits.toml", "short.toml"]\nnoise_std = [0.0]\n'
                    "[grid]\ngain = [1.0, 2.0]\n")
    return spec


@pytest.mark.slow
@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_faulty_experiments_are_rows_with_their_error(tmp_path, method):
    spec = load_sweep_spec(_faulty_spec(tmp_path))
    res = sweep.run_sweep(spec, workers=2, progress=False, start_method=method)
    assert [r["error"] for r in res.rows] == ["output_limits"] * 2 + ["simulation_too_short"] * 2
    assert all(r["status"] == "error" and math.isnan(r["K"]) for r in res.rows)
    assert res.summary["errors"] == {"output_limits": 2, "simulation_too_short": 2}


def test_a_sweep_whose_experiment_crashed_keeps_its_rows_and_exits_1(tmp_path, capsys,
                                                                  monkeypatch):
    def crash(cfg, **kwargs):
        if cfg.plant.gain > 10.0:  # the second grid point only
            raise ZeroDivisionError("boom")
        return real(cfg, **kwargs)

    real = sweep.run_experiment
    monkeypatch.setattr(sweep, "run_experiment", crash)
    spec = tmp_path / "spec.toml"
    spec.write_text(f'[sweep]\nplants = ["{PLANT1}"]\nnoise_std = [0.0]\n'
                    "[grid]\ngain = [1.0, 10.0]\n")
    c = tmp_path / "rows.csv"
    assert main(["sweep", str(spec), "--workers", "1", "--csv", str(c), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "1 experiment(s) crashed" in err
    with open(c, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["status"] for r in rows] == ["done", "error"]
    assert rows[1]["error"] == "exception: ZeroDivisionError: boom"


@pytest.mark.slow
def test_cli_sweep_writes_csv_and_json(tmp_path, capsys):
    c, j = tmp_path / "rows.csv", tmp_path / "sweep.json"
    spec = _faulty_spec(tmp_path)
    assert main(["sweep", str(spec), "--workers", "2", "--csv", str(c), "--json", str(j)]) == 0
    out = capsys.readouterr()
    assert "4 experiments on 2 worker(s)" in out.out
    assert "errors: 4 (output_limits 2, simulation_too_short 2)" in out.out
    assert "sweep: 100%" in out.err and "4/4" in out.err
    with open(c, newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(sweep.COLUMNS) and len(rows) == 4
    assert rows[2]["plant"] == "short.toml" and rows[2]["gain_scale"] == "1.0"
    assert rows[0]["K"] == "" and rows[0]["K_true"] == "2.0"
    d = json.loads(j.read_text())
    assert d["summary"]["errors"] == {"output_limits": 2, "simulation_too_short": 2}
    assert d["rows"][3]["gain_scale"] == 2.0 and d["rows"][3]["K_true"] == pytest.approx(4.0)
    assert d["rows"][0]["I"] is None


@pytest.mark.parametrize(
    "args, message",
    [
        (["sweep", "nope.toml"], "cannot read sweep spec"),
        (["sweep", "BAD"], "unknown key [sweep] bogus"),
        (["sweep", "GOOD", "--workers", "0"], "--workers must be at least 1"),
        (["sweep", "GOOD", "--csv", "/nonexistent/dir/x.csv"], "the folder does not exist"),
    ],
)
def test_cli_bad_spec_or_option_exits_2(tmp_path, capsys, args, message):
    (tmp_path / "bad.toml").write_text(f'[sweep]\nplants = ["{PLANT1}"]\nbogus = 1\n')
    (tmp_path / "good.toml").write_text(f'[sweep]\nplants = ["{PLANT1}"]\n')
    args = [{"BAD": str(tmp_path / "bad.toml"), "GOOD": str(tmp_path / "good.toml")}.get(a, a)
            for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("autotune: error: ") and message in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_stats_helper_percentile_matches_numpy():
    v = [0.3, 0.1, 0.7, math.nan, 0.2]
    s = sweep._stats(v)
    assert s == {"n": 4, "median": float(np.median([0.3, 0.1, 0.7, 0.2])),
                 "p95": float(np.percentile([0.3, 0.1, 0.7, 0.2], 95))}


def test_worker_init_limits_blas_to_the_given_threads():
    from threadpoolctl import threadpool_info, threadpool_limits

    with threadpool_limits(2, user_api="blas"):  # restores the counts afterwards
        assert all(p["num_threads"] == 2 for p in threadpool_info() if p["user_api"] == "blas")
        sweep._init((), False, 1)
        counts = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    assert counts and all(n == 1 for n in counts)
