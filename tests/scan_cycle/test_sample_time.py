"""The sample time against what the test measured, on plants of different dead-time/lag
ratio: a relay experiment that fails because of it ends in sample_time_too_coarse (not in the
fault it looks like), a usable model warns; both recommend a sample time and the summary
says it. The summary's header and its warnings name the same source of the dead time."""

from pathlib import Path

import pytest

from scan_cycle.config import parse_config
from scan_cycle.experiment import run_experiment
from scan_cycle.report.result import summary

pytestmark = pytest.mark.slow

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
PLANTS = {  # (config, true T1 and T2 or None)
    "plant1": ("gain = 2.0\nlags = [10.0, 2.0]\ndelay = 3.0", (10.0, 2.0)),  # theta/T1 0.3
    "lag_dominant": ("gain = 2.0\nlags = [10.0, 5.0]\ndelay = 1.0", (10.0, 5.0)),  # 0.1
    "delay_dominant": ("gain = 1.0\nlags = [2.0, 1.0]\ndelay = 10.0", (2.0, 1.0)),  # 5
    "high_order": ("gain = 1.0\nlags = [2.0, 2.0, 2.0, 2.0]\ndelay = 1.0", None),
}


def experiment(plant, h, autotune=""):
    cfg = parse_config(f"[scan]\nsample_time = {h}\n[plant]\n{PLANTS[plant][0]}\n"
                       f"[autotune]\nrelay_amplitude = 0.1\n{autotune}")
    return run_experiment(cfg, quality=False)


def warning_names(r):
    return [w["name"] for w in r.warnings]


def test_plant1_at_5_s_is_a_coarse_sample_time_not_a_load_disturbance():
    # the dead time (3 s) is below one scan (pv moves by the first scan after the relay
    # edge) and a relay cycle is 4 scans: one scan more on one side is B/4 of a cycle's mean
    # relay output, which the bias test took for a load step (load_disturbance)
    # (the paper profile: its cycle phases wait for cycles that agree to period_tol)
    text = (CONFIGS / "plant1.toml").read_text().replace("sample_time = 0.01",
                                                          "sample_time = 5.0")
    x = run_experiment(parse_config(text + 'profile = "paper"\n'))
    r = x.result
    assert r.error["name"] == "sample_time_too_coarse"
    assert r.phases[-1]["phase"] == "sat_relay1"
    assert r.measurements["dead_time"] == 0.0
    assert r.measurements["period1_relay"] == pytest.approx(20.0, rel=1e-3)
    assert r.measurements["recommended_sample_time"] == pytest.approx(0.5)  # h/10, P1/20 1 s
    assert r.model is None and r.pid is None
    assert ("Status: ERROR 18 sample_time_too_coarse: the sample time is too coarse to measure "
            "the dead time, the lags or the relay period; see recommended_sample_time = 0.5 s "
            "(this test: 5 s)") in summary(x)


@pytest.mark.parametrize("plant, h, before", [
    ("plant1", 5.0, "load_disturbance"), ("lag_dominant", 2.0, "not_converging"),
    ("delay_dominant", 5.0, "not_converging"), ("high_order", 5.0, "load_disturbance"),
])
def test_a_relay_experiment_the_sample_time_spoils_ends_in_sample_time_too_coarse(
        plant, h, before):
    # the paper profile's cycle phases wait for cycles that agree to period_tol, which a
    # sampling pattern of a few scans per cycle never gives
    r = experiment(plant, h, 'profile = "paper"\n').result
    assert r.status == "error" and r.error["name"] == "sample_time_too_coarse", before
    assert 0.0 < r.measurements["recommended_sample_time"] < h
    assert r.model is None and r.pid is None


def test_a_sampling_pattern_that_repeats_exactly_is_measured_in_the_paper_profile_too():
    # the lag-dominant plant at 5 s: its cycles repeat the same scan pattern, so they agree
    # to period_tol; their duty cycles alternate about zero, which is no load step. The model
    # is the plant's, the sampling is warned, and the guard detunes for the scan's hold
    r = experiment("lag_dominant", 5.0, 'profile = "paper"\n').result
    assert r.status == "done", r.error
    assert {"sample_time_too_coarse", "detuned"} <= set(warning_names(r))
    assert (r.model.T1, r.model.T2) == pytest.approx(PLANTS["lag_dominant"][1], rel=0.01)


@pytest.mark.parametrize("plant, h", [
    ("plant1", 5.0), ("lag_dominant", 2.0), ("lag_dominant", 5.0), ("delay_dominant", 5.0),
])
def test_the_short_profile_at_a_coarse_sample_time_fits_the_model_and_warns(plant, h):
    # the short profile takes two cycles that agree to 20 % and fits the whole record at
    # the same sample time (exact hold): the model is the plant's, the sampling is warned
    x = experiment(plant, h)
    r = x.result
    assert r.status == "done", r.error
    assert "sample_time_too_coarse" in warning_names(r)
    assert 0.0 < r.measurements["recommended_sample_time"] < h
    assert (r.model.T1, r.model.T2) == pytest.approx(PLANTS[plant][1], rel=0.01)


@pytest.mark.parametrize("plant, h, recommended", [
    ("plant1", 1.0, 0.3), ("lag_dominant", 0.5, 0.1), ("delay_dominant", 2.0, 1.0),
    ("high_order", 2.0, 0.2),
])
def test_a_usable_model_at_a_coarse_sample_time_warns_and_recommends_one(plant, h,
                                                                         recommended):
    # the record fit (same sample time, exact hold) still finds the model; the warning says
    # that the measurements counted in scans or cycles are coarse
    x = experiment(plant, h)
    r = x.result
    assert r.status == "done"
    assert "sample_time_too_coarse" in warning_names(r)
    assert r.measurements["recommended_sample_time"] == pytest.approx(recommended, rel=0.01)
    true = PLANTS[plant][1]
    if true is not None:
        assert (r.model.T1, r.model.T2) == pytest.approx(true, rel=0.01)
    assert (f"see recommended_sample_time = {recommended:.3g} s (this test: {h:g} s)"
            in summary(x))


def test_without_the_record_fit_an_unrefined_closed_form_at_a_coarse_sample_time_is_no_model():
    # plant 1 at 1 s: the refinement does not converge, and the closed form, which misses the
    # hold's half-scan delay, was 31 % (T1) and 80 % (T2) off
    r = experiment("plant1", 1.0, 'record_fit = false\nprofile = "paper"\n').result
    assert r.status == "error" and r.error["name"] == "sample_time_too_coarse"
    assert r.measurements["recommended_sample_time"] == pytest.approx(0.3)
    assert r.model is None


@pytest.mark.parametrize("plant", list(PLANTS))
def test_a_fine_sample_time_gives_no_sample_time_diagnosis(plant):
    r = experiment(plant, 0.01).result
    assert r.status == "done"
    assert "sample_time_too_coarse" not in warning_names(r)
    assert r.measurements["recommended_sample_time"] is None


@pytest.mark.parametrize("plant, h", [("plant1", 0.2), ("delay_dominant", 0.01),
                                      ("high_order", 0.01)])
def test_summary_header_and_warnings_name_the_same_dead_time_source(plant, h):
    # plant 1 at 0.2 s and the delay-dominant plant: the relay-cycle amplitude misses the
    # first model, but the capped limit-cycle delay is not longer than the pretest's, which
    # stays; the high_order warning used to claim the limit-cycle rule all the same
    x = experiment(plant, h)
    r = x.result
    text = summary(x)
    assert f"Models (closed form and refined: dead time from {r.theta_source};" in text
    from_rule = r.theta_source in ("limit_cycle", "critical_cap")
    assert ("Warning 16 high_order" in text) == from_rule
    assert from_rule == (plant == "high_order")


def test_a_plant_without_dead_time_at_a_fine_sample_time_is_not_told_it_is_coarse():
    # 1/(s+1)^3 at Tar/200: the timer reads no dead time (pv moves within the first scan),
    # but the record fit's dead time is fitted, not counted in scans; 250 scans per period
    cfg = parse_config("[scan]\nsample_time = 0.015\n[plant]\ngain = 1.0\n"
                       "lags = [1.0, 1.0, 1.0]\ndelay = 0.0\n[autotune]\nrelay_amplitude = 0.1")
    r = run_experiment(cfg, quality=False).result
    assert r.status == "done" and r.model_used == "record_fit"
    assert r.measurements["dead_time"] == 0.0
    assert "sample_time_too_coarse" not in warning_names(r)
    assert r.measurements["recommended_sample_time"] is None
