"""scan_cycle.sweep.family: a family plant's config and its benchmark rows."""

import math

import numpy as np
import pytest

from autotuner.sensitivity import robust_tune
from autotuner.tuning import RULE_SIMC
from plant_sim.family import in_time_units, plant_family
from plant_sim.robustness import loop_robustness
from scan_cycle.experiment import run_experiment
from scan_cycle.sweep.family import (
    COLUMNS,
    DERIV_FILTER,
    PHASE_GROUPS,
    duration_of_test,
    family_config,
    plant_rows,
)


@pytest.fixture(scope="module")
def plants():
    return {p.name: p for p in plant_family()}


def _family_plant(seed, name):
    """The plant ``name`` of the family of ``seed``."""
    return next(p for p in plant_family(seed) if p.name == name)


def test_config_is_the_family_plants_setup(plants):
    fp = plants["sopdt-41"]
    cfg = family_config(fp, 0.01)
    assert cfg.plant == fp.plant and cfg.source == "sopdt-41"
    assert cfg.scan.sample_time == cfg.tuner.sample_time == fp.sample_time
    assert cfg.scan.max_duration == fp.max_duration and cfg.scan.start_time == fp.start_time
    assert cfg.tuner.relay_amplitude == fp.relay_amplitude
    assert (cfg.tuner.freeze_time, cfg.tuner.steady_window, cfg.tuner.pretest_timeout) == (
        fp.freeze_time, fp.steady_window, fp.pretest_timeout)
    assert cfg.process.operating_point == fp.operating_point and cfg.process.seed == fp.seed
    assert cfg.process.noise_std == pytest.approx(0.01 * abs(fp.gain) * fp.relay_amplitude)
    assert (cfg.pid.out_min, cfg.pid.out_max) == (0.0, 100.0)
    assert math.copysign(1.0, cfg.pid.kp) == math.copysign(1.0, fp.gain)
    assert family_config(fp).process.noise_std == 0.0


def test_every_plant_makes_a_valid_config(plants):
    for fp in plants.values():
        family_config(fp, 0.01)  # validated settings: raises on a bad value


@pytest.mark.slow
def test_rows_of_an_sopdt_plant(plants):
    """A mid-range SOPDT plant: done at both noise levels, a close model, a stable loop and
    rows reproducible run to run."""
    fp = plants["sopdt-41"]
    rows = plant_rows(fp, (0.0, 0.01))
    assert [r["noise_fraction"] for r in rows] == [0.0, 0.01]
    assert all(set(r) == set(COLUMNS) for r in rows)
    for r in rows:
        assert r["status"] == "done", r["error"]
        assert r["I_best"] < 1e-8  # the plant is SOPDT
        assert 0.0 < r["I_ar"] < 0.02
        assert r["stable"] is True and 1.0 < r["Ms"] < 2.0
        assert r["Tu_source"] == "plant" and 5.0 < r["test_Tu"] < 200.0
        assert r["test_s"] == pytest.approx(r["test_Tu"] * r["Tu"])
        parts = [r[f"{g}_Tu"] for g in PHASE_GROUPS]  # the test's parts add up to it
        assert min(parts[:3]) > 0.0 and sum(parts) == pytest.approx(r["test_Tu"])
    assert rows[0]["noise_std"] == 0.0 and rows[1]["noise_std"] > 0.0
    (again,) = plant_rows(fp, (0.01,))
    assert all(again[k] == rows[1][k] or (again[k] != again[k] and rows[1][k] != rows[1][k])
               for k in COLUMNS)


@pytest.mark.slow
def test_a_lag_without_dead_time_is_judged_in_the_sampled_loop(plants):
    """lag-08, 1/(T s + 1)^2 without dead time: Ms is that of the loop with the hold's delay
    h/2 (the block tunes the sampled loop; without that delay the same settings read a lower
    Ms), and Tu that of the loop with the hold (the plant alone never reaches -180 deg). The
    settings are detuned to cross over below relay 1's frequency, the hold's -180 deg point
    (sensitivity.band_gain): Ms 1.21, 1.17 without the hold (the rule's own, 1.80 and 1.29)."""
    fp = plants["lag-08"]
    (row,) = plant_rows(fp, (0.0,))
    assert row["status"] == "done" and row["Tu_source"] == "zoh"
    assert "detuned" in row["warnings"]
    unit, tar = in_time_units(fp.plant, fp.tar), fp.tar
    bare = loop_robustness(unit.num, unit.den, 0.0, row["Kp"], row["Ti"] / tar,
                           row["Td"] / tar, DERIV_FILTER)
    held = loop_robustness(unit.num, unit.den, 0.5 * fp.sample_time / tar, row["Kp"],
                           row["Ti"] / tar, row["Td"] / tar, DERIV_FILTER)
    assert row["Ms"] == pytest.approx(held["Ms"], rel=1e-9)
    assert bare["Ms"] < row["Ms"] <= 2.0


@pytest.mark.slow
def test_a_lead_without_dead_time_has_the_ultimate_period_of_the_delayed_relay_loop(plants):
    """lhp_zero-04, K (0.398 T s + 1)/(T s + 1)^2: the loop with the hold crosses -180 deg
    within 4 scans, so Tu is that of the loop with the relay's delay, which the block
    used (its relay period is within 20 % of it)."""
    fp = plants["lhp_zero-04"]
    (row,) = plant_rows(fp, (0.0,))
    assert row["status"] == "done" and "relay_delayed" in row["warnings"]
    assert row["Tu_source"] == "relay_delay" and row["Tu"] > 4.0 * fp.sample_time
    r = run_experiment(family_config(fp), quality=False, trace=False).result
    assert r.measurements["period1_relay"] == pytest.approx(row["Tu"], rel=0.2)


def test_duration_of_test():
    class R:
        phases = [{"phase": "freeze", "start_s": 1.0, "duration_s": 2.0},
                  {"phase": "tune", "start_s": 10.0, "duration_s": 0.5}]

    assert duration_of_test(R()) == 9.5
    R.phases = []
    assert math.isnan(duration_of_test(R()))


def test_a_zero_fitted_as_an_underdamped_lag_is_held_at_what_relay_1_measured():
    """rhp_zero-28 of seed 6, K (1 - 0.41 T s) / (T s + 1)^2 without dead time, at 1 % noise:
    the record fit takes the zero for an underdamped lag, on which the rule's settings,
    detuned on the model alone until they meet ms_max, have Ms above 2 on the process.
    Held at the points the relays measured (sensitivity.measured_ms) and on the model raised
    to the gain relay 1 measured (sensitivity.measured_gain_scale) too, they are detuned
    further, to Ms <= 2."""
    fp = _family_plant(6, "rhp_zero-28")
    cfg = family_config(fp, 0.01)
    r = run_experiment(cfg, quality=False, trace=False).result
    m, p = r.model, r.pid
    assert r.status == "done" and m.form == "underdamped"
    assert "detuned" in [w["name"] for w in r.warnings]
    h, tar = fp.sample_time, fp.tar
    unit = in_time_units(fp.plant, tar)

    def true_ms(kp, ti, td):
        rob = loop_robustness(unit.num, unit.den, unit.delay + 0.5 * h / tar, kp, ti / tar,
                              td / tar, DERIV_FILTER)
        return rob["Ms"] if rob["stable"] else math.inf

    kp, ti, td, ms, detune = robust_tune(RULE_SIMC, m.K, m.theta, m.a, m.b, 0.0, math.nan,
                                         math.nan, DERIV_FILTER, h, cfg.tuner.ms_max)
    assert ms <= cfg.tuner.ms_max and true_ms(kp, ti, td) > 2.0  # the model alone: too bold
    assert p["detune"] > detune and true_ms(p["Kp"], p["Ti"], p["Td"]) <= 2.0


@pytest.mark.parametrize("name", ["lag-08", "fopdt-58"])
def test_relay_1_measures_the_process_gain_at_its_oscillation(plants, name):
    """Ku1 = 4B/(pi A), A the first harmonic of the error (not its peak), is the process's
    |G| at relay 1's oscillation whatever the shape of its pv: nearly a triangle on a double
    lag (lag-08, its first harmonic 8/pi^2 of its peak) or nearly a square wave on a dead
    time of 0.99 Tar (fopdt-58, 4/pi of it)."""
    fp = plants[name]
    m = run_experiment(family_config(fp, 0.0), quality=False, trace=False).result.measurements
    jw = 2j * math.pi / m["period1_relay"]
    gain = abs(np.polyval(fp.plant.num, jw) / np.polyval(fp.plant.den, jw))
    assert 1.0 / abs(m["Ku1"]) == pytest.approx(gain, rel=0.02)


def test_a_lead_without_dead_time_is_fitted_from_the_pretest_steps_time_scale():
    """lhp_zero-28 of seed 8, K (0.38 T s + 1) / (T s + 1)^2 without dead time, noise-free:
    relay 1 needed a delay and cycled 20 times faster than the process's lags, and the
    record fit, started from a lag of 1/w1 only, ended with a model too slow for the process
    (b 0.24 s against its Tar of 0.21 s; I_ar 0.21, limit 0.079). Started also from a
    critically damped lag as slow as the pretest's step (its average residence time), it
    meets the index target."""
    fp = _family_plant(8, "lhp_zero-28")
    (row,) = plant_rows(fp, (0.0,))
    assert row["status"] == "done" and "relay_delayed" in row["warnings"]
    assert row["I_ar"] <= 2.0 * row["I_best"] + 0.005


@pytest.mark.parametrize("seed, name, noise", [(4, "lhp_zero-07", 0.0), (7, "lhp_zero-10", 0.0),
                                               (4, "lhp_zero-07", 0.01)])
def test_a_strong_lead_is_approximated_in_the_index_norm(seed, name, noise):
    """Strong leads (zeros beyond the lags, alpha 1.45-1.49, little or no dead time), whose
    best SOPDT takes a gain 2 % above the static one: the SOPDT fitted to the gain model's
    step by least squares with the static gain held stayed at or above the index target
    (I_ar 0.189 against 0.174; 0.171 against 0.170; 0.184 against 0.179). Fitted in the
    index's own norm, its gain free, it meets it, its gain off the static one."""
    fp = _family_plant(seed, name)
    (row,) = plant_rows(fp, (noise,))
    assert row["status"] == "done"
    assert row["I_ar"] <= 2.0 * row["I_best"] + (0.005 if noise == 0.0 else 0.01)
    assert row["K"] != pytest.approx(fp.gain, rel=0.005)
    assert row["stable"] and row["Ms"] <= 2.0


@pytest.mark.parametrize("seed, name", [(8, "lhp_zero-04"), (8, "lhp_zero-07"),
                                        (10, "lhp_zero-07")])
def test_a_strong_lead_cycling_on_the_scans_is_fitted_with_the_exact_response(seed, name):
    """Strong leads without dead time (alpha 1.3-1.5), whose relay cycles last a few scans:
    with the gain model's lead-lag applied to its SOPDT response at the block centres, taken
    as linear between them, the error of that step outweighed the model's mismatch, and the
    fit found a wrong slow pole-zero pair (I_ar 0.384 against 0.160, 0.276 against 0.159,
    0.090 against 0.089). With the model's exact response, noise-free, they meet the index
    target."""
    fp = _family_plant(seed, name)
    (row,) = plant_rows(fp, (0.0,))
    assert row["status"] == "done"
    assert row["I_ar"] <= 2.0 * row["I_best"] + 0.005
    assert row["stable"] and row["Ms"] <= 2.0
