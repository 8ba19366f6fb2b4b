"""A process with a strong lead, K (1.19 s + 1) e^-0.122s / (4.82 s + 1)^2, sampled at a
fifth of its dead time (the plant family's settings): its record fit has a fifth of the
process's gain at relay 1's w1, and the settings tuned on it alone gave Ms 11 on the process.
The guard that also holds them on the model raised to the gain relay 1 measured hands back
a loop with Ms below 2."""

import pytest

from autotuner.sensitivity import model_ms
from plant_sim.family import FamilyPlant
from plant_sim.model import PlantSpec
from plant_sim.reference import ar_index, ar_reference, best_sopdt
from plant_sim.robustness import loop_robustness
from scan_cycle.experiment import run_experiment
from scan_cycle.report.result import summary, to_json_dict
from scan_cycle.sweep.family import family_config

pytestmark = pytest.mark.slow

TAR = 8.569415285115607
LEAD_PROCESS = FamilyPlant(
    name="lead", family="lhp_zero", shape="n 2, alpha 0.248, tau 0.0125",
    plant=PlantSpec(num=(-0.1315186457777801, -0.11022053712416305),
                    den=(23.236051174468916, 9.640757475316743, 1.0),
                    delay=0.12188957231173149),
    tar=TAR, sample_time=0.024377914462346297, relay_amplitude=4.83007410422666,
    operating_point=34.90614437830635, out_min=0.0, out_max=100.0,
    max_duration=2000.0 * TAR, start_time=0.24377914462346298, freeze_time=10.0 * TAR / 15.0,
    steady_window=TAR / 15.0, pretest_timeout=3600.0 * TAR / 15.0, seed=1)


def test_a_strong_lead_is_tuned_for_the_gain_relay_1_measured():
    x = run_experiment(family_config(LEAD_PROCESS), trace=False)
    r = x.result
    assert r.status == "done", r.error
    d = r.to_dict()
    m, meas = d["model"], d["measurements"]
    w1 = meas["omega1"]
    model_gain = abs(m["K"] / (m["a"] * (1j * w1) ** 2 + m["b"] * 1j * w1 + 1.0))
    assert model_gain < 0.5 / abs(meas["Ku1"])  # the model falls short at w1
    p = r.pid
    assert p["detune"] > 1.0 and p["ms_model"] <= 1.8
    plant = LEAD_PROCESS.plant
    true = loop_robustness(plant.num, plant.den, plant.delay + 0.5 * LEAD_PROCESS.sample_time,
                           p["Kp"], p["Ti"], p["Td"], 10.0)
    assert true["stable"] and true["Ms"] <= 2.0


def test_a_lead_fitted_below_its_dead_time_is_also_held_on_the_floored_model():
    """The same process: the gain model's step is approximated best with no dead time; the
    settings also meet ms_max on the approximation held at the measured dead time, which
    the result reports (pid.alternative) and the summary names."""
    x = run_experiment(family_config(LEAD_PROCESS))
    d = to_json_dict(x)
    m, p = d["model"], d["pid"]
    alt = p["alternative"]
    assert d["record_fit_source"] == "gain_model_step"
    assert m["theta"] < 0.5 * d["measurements"]["dead_time"]
    assert alt["theta"] == pytest.approx(d["measurements"]["dead_time"])
    h = LEAD_PROCESS.sample_time
    on_alt = model_ms(m["K"], alt["theta"], alt["a"], alt["b"], p["Kp"], p["Ti"], p["Td"],
                      10.0, h)
    assert on_alt <= p["ms_model"] <= x.config.tuner.ms_max
    assert "also held on the alternative model" in summary(x, d)


TAR_BEYOND = 0.07478751057098819
LEAD_BEYOND_THE_LAGS = FamilyPlant(
    name="lead beyond the lags", family="lhp_zero", shape="n 2, alpha 1.47, tau 0.014",
    plant=PlantSpec(num=(0.8319436190610314, 4.184895936541582),
                    den=(0.01819121278833312, 0.26974960825427063, 1.0),
                    delay=0.003834630282324659),
    tar=TAR_BEYOND, sample_time=0.0004725722856209807, relay_amplitude=4.088195826134755,
    operating_point=69.86295988527289, out_min=0.0, out_max=100.0,
    max_duration=2000.0 * TAR_BEYOND, start_time=0.004725722856209807,
    freeze_time=10.0 * TAR_BEYOND / 15.0, steady_window=TAR_BEYOND / 15.0,
    pretest_timeout=3600.0 * TAR_BEYOND / 15.0, seed=22438330)


def test_a_zero_beyond_the_lags_is_found_by_the_gain_models_lead_start():
    """K (0.199 s + 1) e^-0.0038s / (0.135 s + 1)^2 (nearly), noise-free: the zero lies
    beyond the lags, which the gain model reaches only from its lead start (docs/method.md
    5.4). Its step, approximated without an offset, gives a model within the plant family's
    index target, 2 I_best + 0.005; from the lag-lead start alone, or with an offset, the
    index was 0.19 to 0.21 against a limit of 0.167."""
    x = run_experiment(family_config(LEAD_BEYOND_THE_LAGS), trace=False)
    r = x.result
    assert r.status == "done", r.error
    d = r.to_dict()
    assert d["record_fit_source"] == "gain_model_step"
    plant, m = LEAD_BEYOND_THE_LAGS.plant, d["model"]
    reference = ar_reference(plant)
    index = ar_index(reference, m["K"], m["theta"], m["a"], m["b"])
    assert index <= 2.0 * best_sopdt(plant, reference)["I"] + 0.005


def test_with_noise_the_lead_start_holds_the_gain_taken_without_it():
    """The same process at 1 % noise: the lead start's fit holds the gain the block takes
    without it (free, its lead traded the gain for the shape), and its step gives a model
    within the plant family's noisy index target, 2 I_best + 0.01; without the lead start
    the index was 0.178 against a limit of 0.172. The gain model's gain stays the one taken
    without it: within 3 standard errors of the pretest's (the model's is that times its
    step approximation's gain in the index's norm)."""
    x = run_experiment(family_config(LEAD_BEYOND_THE_LAGS, 0.01), trace=False)
    r = x.result
    assert r.status == "done", r.error
    d = r.to_dict()
    m, meas = d["model"], d["measurements"]
    assert d["record_fit_source"] == "gain_model_step"
    assert abs(meas["K_gain_model"] - meas["K_pretest"]) <= 3.0 * meas["K_pretest_se"]
    plant = LEAD_BEYOND_THE_LAGS.plant
    reference = ar_reference(plant)
    index = ar_index(reference, m["K"], m["theta"], m["a"], m["b"])
    assert index <= 2.0 * best_sopdt(plant, reference)["I"] + 0.01
