"""The whole simulated experiment on the paper's five plants (h = 0.01 s, no noise), in the
paper profile (every phase of the paper's sequence; the default short profile's targets are in
test_profiles.py).

Targets: K within 0.1 % and theta within 0.005 s (plants 1, 2, 5); T1, T2 of the refined
model within 0.5 % (plants 1, 2) and 1 % (plant 5), of the closed form within 1.5 % and 5 %;
index I of the model used for tuning at most a tenth of the paper's (plants 1, 2, 5) and no
worse than the paper's (plants 3, 4).
"""

import dataclasses
from pathlib import Path

import pytest

from scan_cycle.config import load_config
from scan_cycle.experiment import run_experiment
from scan_cycle.report.result import summary, to_json_dict

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
TRUE = {1: (2.0, 3.0, 10.0, 2.0), 2: (1.0, 2.0, 10.0, 1.0), 5: (2.0, 1.0, 10.0, 5.0)}
PAPER_INDEX = {1: 0.0428, 2: 0.03274, 3: 0.0094, 4: 0.112, 5: 0.091}
T_TOL = {1: (0.005, 0.015), 2: (0.005, 0.015), 5: (0.01, 0.05)}  # (refined, closed form)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs():
    return {}


def experiment(runs, n):
    if n not in runs:
        cfg = load_config(CONFIGS / f"plant{n}.toml")
        cfg = dataclasses.replace(cfg, tuner=dataclasses.replace(cfg.tuner, profile="paper"))
        runs[n] = run_experiment(cfg)
    return runs[n]


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_experiment_completes(runs, n):
    x = experiment(runs, n)
    assert x.result.status == "done", x.result.error
    assert x.result.error is None


@pytest.mark.parametrize("n", [1, 2, 5])
def test_gain_and_dead_time(runs, n):
    r = experiment(runs, n).result
    K, theta, _, _ = TRUE[n]
    assert r.measurements["K"] == pytest.approx(K, rel=1e-3)
    assert abs(r.measurements["dead_time"] - theta) <= 0.005
    assert abs(r.model.theta - theta) <= 0.005


@pytest.mark.parametrize("n", [1, 2, 5])
def test_time_constants(runs, n):
    r = experiment(runs, n).result
    _, _, T1, T2 = TRUE[n]
    tol_refined, tol_closed = T_TOL[n]
    assert r.model_refined is not None
    assert r.model is r.model_record_fit
    for m in (r.model_record_fit, r.model_refined):
        assert m.T1 == pytest.approx(T1, rel=tol_refined)
        assert m.T2 == pytest.approx(T2, rel=tol_refined)
    assert r.model_refined.T1 == pytest.approx(T1, rel=tol_refined)
    assert r.model_refined.T2 == pytest.approx(T2, rel=tol_refined)
    assert r.model_closed_form.T1 == pytest.approx(T1, rel=tol_closed)
    assert r.model_closed_form.T2 == pytest.approx(T2, rel=tol_closed)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_index_a_tenth_of_the_paper(runs, n):
    assert experiment(runs, n).quality["model"] <= PAPER_INDEX[n] / 10


@pytest.mark.parametrize("n", [3, 4])
def test_index_high_order_no_worse_than_the_paper(runs, n):
    x = experiment(runs, n)
    assert x.result.theta_source in ("limit_cycle", "critical_cap")
    assert x.quality["model"] <= PAPER_INDEX[n]


def test_plant4_follows_the_cap(runs):
    r = experiment(runs, 4).result
    assert r.theta_source == "critical_cap"
    assert r.model_closed_form.theta == pytest.approx(r.model_critical["theta_c"], rel=1e-12)
    assert r.measurements["limit_cycle_delay"] > r.model_critical["theta_c"]


def test_pid_is_simc_of_the_model(runs):
    from autotuner.tuning import simc_pid

    r = experiment(runs, 1).result
    m = r.model
    assert (r.pid["Kp"], r.pid["Ti"], r.pid["Td"]) == pytest.approx(
        simc_pid(m.K, m.theta, m.a, m.b, 0.0), rel=1e-12
    )


def test_report_has_phase_durations(runs):
    x = experiment(runs, 1)
    d = to_json_dict(x)
    names = [p["phase"] for p in d["phases"]]
    assert names[:7] == [
        "freeze",
        "gain_pretest",
        "dead_time",
        "relay1",
        "sat_relay1",
        "relay2",
        "sat_relay2",
    ]
    total = sum(p["duration_s"] for p in d["phases"])
    assert total == pytest.approx(d["experiment"]["duration_s"] - 1.0, abs=0.05)
    text = summary(x)
    for name in names:
        assert name in text
    assert "duration" in text


def test_json_layout(runs):
    d = to_json_dict(experiment(runs, 2))
    assert d["status"] == "done" and d["error"] is None
    for key in (
        "K",
        "dead_time",
        "limit_cycle_delay",
        "omega1",
        "omega2",
        "Ku1",
        "Ku2",
        "amplitude1",
        "period1",
        "period2",
    ):
        assert isinstance(d["measurements"][key], float), key
    for section in ("model", "model_closed_form"):
        assert set(d[section]) >= {"K", "theta", "T1", "T2", "a", "b", "form"}
    assert d["model"]["form"] == "overdamped"
    assert set(d["pid"]) >= {"rule", "Kp", "Ti", "Td"} and d["pid"]["rule"] == "simc"
    assert set(d["experiment"]) >= {"sample_time", "scans", "duration_s"}
    assert d["experiment"]["duration_s"] == pytest.approx(d["experiment"]["scans"] * 0.01)
