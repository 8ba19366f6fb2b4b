"""The two test profiles on the paper's plants (h = 0.01 s, no noise), whole experiments.

short (the default): each relay phase ends once its cycles are known well enough, no
saturation relays, the pretest may end on its extrapolated final value. Targets on plants 1,
2 and 5: at most 20 ultimate periods, I of the model used at most a tenth of the paper's, K
within 0.1 %, theta within 0.005 s, T1 and T2 within 1 %; plants 3 and 4: I no worse than the
paper's. paper: every phase of the paper's sequence runs. Both report the test length in
ultimate periods, per phase too, and the largest pv excursion, which stays within what the
pretest step caused.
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
EVERY_PHASE = ["freeze", "gain_pretest", "dead_time", "relay1", "sat_relay1", "relay2",
               "sat_relay2", "compute", "refine", "fit", "tune"]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs():
    return {}


def experiment(runs, n, profile="short"):
    if (n, profile) not in runs:
        cfg = load_config(CONFIGS / f"plant{n}.toml")
        cfg = dataclasses.replace(cfg, tuner=dataclasses.replace(cfg.tuner, profile=profile))
        runs[n, profile] = run_experiment(cfg)
    return runs[n, profile]


@pytest.mark.parametrize("n", [1, 2, 5])
def test_short_profile_meets_the_targets(runs, n):
    x = experiment(runs, n)
    r = x.result
    assert r.status == "done", r.error
    K, theta, T1, T2 = TRUE[n]
    m = r.model
    assert r.test["profile"] == "short"
    assert r.test["ultimate_periods"] <= 20.0
    assert x.quality["model"] <= PAPER_INDEX[n] / 10.0
    assert m.K == pytest.approx(K, rel=1e-3)
    assert abs(m.theta - theta) <= 0.005
    assert m.T1 == pytest.approx(T1, rel=0.01)
    assert m.T2 == pytest.approx(T2, rel=0.01)


@pytest.mark.parametrize("n", [3, 4])
def test_short_profile_high_order_index(runs, n):
    x = experiment(runs, n)
    assert x.result.status == "done", x.result.error
    assert x.quality["model"] <= PAPER_INDEX[n]


def test_short_profile_skips_what_the_record_holds_and_says_so(runs):
    # plant 1 is of the SOPDT form: the step and the relay cycles explain the record, so
    # neither the saturation relays nor the second experiment run (and nothing is refined)
    x = experiment(runs, 1)
    r = x.result
    ran = [p["phase"] for p in r.phases]
    assert ran == ["freeze", "gain_pretest", "dead_time", "relay1", "compute", "fit", "tune"]
    assert r.test["skipped_phases"] == ["sat_relay1", "relay2", "sat_relay2"]
    # w1 then comes from the relay cycles, and there is no w2
    assert r.measurements["period1"] == r.measurements["period1_relay"]
    assert r.measurements["omega2"] is None
    text = summary(x)
    assert "saturation relay not run" in text
    assert "sat_relay1, relay2, sat_relay2 not run: the record fit" in text


@pytest.mark.parametrize("n", [3, 4])
def test_short_profile_runs_the_second_experiment_on_a_high_order_plant(runs, n):
    # plants 3 and 4 have more than the SOPDT form in them: the fit of the step and the first
    # experiment leaves a residual, so relay2 runs (without its saturation relay) and the
    # model is refined; the timeline stays contiguous
    r = experiment(runs, n).result
    ran = [p["phase"] for p in r.phases]
    assert ran == [p for p in EVERY_PHASE if not p.startswith("sat_")]
    assert r.test["skipped_phases"] == ["sat_relay1", "sat_relay2"]
    assert r.measurements["omega2"] is not None
    for before, after in zip(r.phases, r.phases[1:], strict=False):
        assert after["start_s"] == pytest.approx(before["start_s"] + before["duration_s"])


def test_paper_profile_runs_every_phase_and_takes_longer(runs):
    short, paper = experiment(runs, 2), experiment(runs, 2, "paper")
    assert paper.result.status == "done", paper.result.error
    assert [p["phase"] for p in paper.result.phases] == EVERY_PHASE
    assert paper.result.test["skipped_phases"] == []
    assert paper.result.test["profile"] == "paper"
    assert paper.result.test["ultimate_periods"] > 2.0 * short.result.test["ultimate_periods"]
    # the paper profile's saturation relays measure w1 apart from the relay period
    m = paper.result.measurements
    assert m["period1"] != m["period1_relay"]
    assert paper.quality["model"] <= PAPER_INDEX[2] / 10.0


@pytest.mark.parametrize("profile", ["short", "paper"])
def test_json_reports_the_length_in_ultimate_periods(runs, profile):
    x = experiment(runs, 2, profile)
    d = to_json_dict(x)
    e = d["experiment"]
    tu = e["ultimate_period_s"]
    assert tu == pytest.approx(d["measurements"]["period1"])
    total = sum(p["duration_s"] for p in d["phases"])
    assert e["ultimate_periods"] == pytest.approx(total / tu)
    for p in d["phases"]:
        assert p["ultimate_periods"] == pytest.approx(p["duration_s"] / tu)
    assert e["profile"] == profile


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_pv_excursion_stays_within_the_pretest_step(runs, n):
    x = experiment(runs, n)
    r = x.result
    kb = abs(r.measurements["K_pretest"] * x.config.tuner.relay_amplitude)
    excursion = r.test["max_pv_excursion"]
    assert 0.0 < r.test["pretest_pv_excursion"] <= excursion
    assert excursion <= kb * (1.0 + 1e-6)


def test_a_lead_model_below_the_measured_dead_time_is_tuned_on_the_floored_one_too():
    # lhp_zero-19 of the plant family, (2.65 s + 1) e^-2.03 s / ((14.5 s + 1)(8.3 s + 1))
    # over its gain: its best step approximation has a dead time of 0.28 s, and a PID tuned
    # from that model alone is unstable on the process. The step approximation fitted below
    # the measured dead time is the model (within the index target, against 0.034 held at
    # the floor), and the settings also meet ms_max on the floored fit.
    from plant_sim.family import plant_family
    from scan_cycle.sweep.family import plant_rows

    fp = next(p for p in plant_family(1) if p.name == "lhp_zero-19")
    (row,) = plant_rows(fp, (0.0,))
    assert row["status"] == "done", row["error"]
    assert row["theta"] < 0.5 * fp.plant.delay
    assert row["I_ar"] <= 2.0 * row["I_best"] + 0.005
    assert row["stable"] is True and row["Ms"] <= 2.0


def test_the_integrators_transient_bias_is_counted_anew_not_a_load_step():
    # underdamped-43 of the plant family (zeta 0.42, delay-dominant): relay2's first counted
    # cycles are biased by the integrator's own transient, which decays; no load acts
    from plant_sim.family import plant_family
    from scan_cycle.sweep.family import family_config

    fp = next(p for p in plant_family() if p.name == "underdamped-43")
    r = run_experiment(family_config(fp), quality=False).result
    assert r.status == "done", r.error
    assert "relay2" not in r.test["skipped_phases"]
