"""A process with a lead and no dead time, 2 (T_lead s + 1) / (10 s + 1)^2, sampled at 0.1 s
(Tar / 110 to 150, as an engineer sets it): its phase stays above -90 deg, so the relay
loop cycles on the sampling, two scans a period, with no -180 deg point to measure. The block
gives the relay's input a delay of a few scans (docs/method.md 3) and ends the test done:
the model within the plant family's index target, the settings stable with Ms at most 2 on
the sampled loop (the hold's delay h/2 included)."""

import math

import pytest

from autotuner.phases import RELAY_DELAY_SCANS
from autotuner.sensitivity import measured_gain_scale, robust_tune
from autotuner.tuning import RULE_SIMC
from plant_sim.reference import ar_index, ar_reference, best_sopdt
from plant_sim.robustness import loop_robustness
from scan_cycle.config import parse_config
from scan_cycle.experiment import run_experiment
from scan_cycle.report.result import summary

pytestmark = pytest.mark.slow

H = 0.1


def lead_process(lead, noise_std=0.0, profile="short", quantization=0.0):
    return parse_config(f"[scan]\nsample_time = {H}\n[plant]\ngain = 2.0\n"
                        f"lags = [10.0, 10.0]\nleads = [{lead}]\ndelay = 0.0\n"
                        f"noise_std = {noise_std}\nquantization = {quantization!r}\n"
                        f"[autotune]\nrelay_amplitude = 5.0\n"
                        f'profile = "{profile}"\n')


def warning_names(r):
    return [w["name"] for w in r.warnings]


@pytest.mark.parametrize("lead", [9.0, 5.0])
def test_a_lead_without_dead_time_is_tuned_through_a_delayed_relay(lead):
    cfg = lead_process(lead)
    x = run_experiment(cfg)
    r = x.result
    assert r.status == "done", r.error
    assert "relay_delayed" in warning_names(r)
    assert r.measurements["relay_delay"] == RELAY_DELAY_SCANS
    # relay1 now cycles at about four times the loop's delay, not on the sampling
    assert r.measurements["period1_relay"] >= 3.0 * RELAY_DELAY_SCANS * H
    plant, m, p = cfg.plant, r.model, r.pid
    reference = ar_reference(plant)
    assert ar_index(reference, m.K, m.theta, m.a, m.b) <= (
        2.0 * best_sopdt(plant, reference)["I"] + 0.005)
    loop = loop_robustness(plant.num, plant.den, 0.5 * H, p["Kp"], p["Ti"], p["Td"])
    assert loop["stable"] and loop["Ms"] <= 2.0
    assert "relay_delayed" in summary(x)


@pytest.mark.parametrize("lead", [9.0, 4.0])
def test_a_quantized_lead_without_dead_time_is_tuned_through_a_delayed_relay(lead):
    # a 12-bit pv (LSB 100/4096): its settled tail shows no decay rate, so the pretest's
    # length says the process is resolved; the slow tail's window means differ by rounding,
    # which is no growth (it was plant_not_stable for the lead of 9 s, sample_time_too_coarse
    # for 4 s); the gain is known to its LSB band, the model's shape as noise-free
    lsb = 100.0 / 4096.0
    cfg = lead_process(lead, quantization=lsb)
    r = run_experiment(cfg, trace=False).result
    assert r.status == "done", r.error
    assert "relay_delayed" in warning_names(r)
    plant, m, p = cfg.plant, r.model, r.pid
    assert abs(m.K - 2.0) <= lsb / 5.0  # the pretest's two levels, each to half an LSB
    reference = ar_reference(plant)
    assert ar_index(reference, 2.0, m.theta, m.a, m.b) <= (
        2.0 * best_sopdt(plant, reference)["I"] + 0.005)
    loop = loop_robustness(plant.num, plant.den, 0.5 * H, p["Kp"], p["Ti"], p["Td"])
    assert loop["stable"] and loop["Ms"] <= 2.0


def test_without_the_delay_in_the_tuning_the_loop_would_be_far_less_robust():
    """The settings are tuned for a dead time of at least the relay's delay: the SOPDT model
    of the process (relative degree 2 against the process's 1) has too little gain above
    w1. Tuned on the model's own dead time (0), the same settings rule gives Ms 3.2 on the
    sampled loop (with the model raised to the gain relay 1 measured)."""
    cfg = lead_process(5.0)
    r = run_experiment(cfg, trace=False).result
    m, meas, p = r.model, r.measurements, r.pid
    assert m.theta < RELAY_DELAY_SCANS * H
    w1 = meas["omega1"]
    scale = measured_gain_scale(m.K, m.a, m.b, meas["Ku1"], w1)
    kp, ti, td, _, _ = robust_tune(RULE_SIMC, m.K, m.theta, m.a, m.b, 0.0, meas["Ku1"],
                                   2.0 * math.pi / w1, 10.0, H, 1.8, gain_scale=scale)
    plant = cfg.plant
    bare = loop_robustness(plant.num, plant.den, 0.5 * H, kp, ti, td)
    held = loop_robustness(plant.num, plant.den, 0.5 * H, p["Kp"], p["Ti"], p["Td"])
    assert held["Ms"] <= 1.5 < 2.0 < bare["Ms"]


def test_with_noise_the_moving_average_is_delay_enough():
    """At 1 % noise the moving average on the error delays the relay's input already: the
    loop cycles at more than 4 scans a period, and no further delay is added."""
    cfg = lead_process(9.0, noise_std=0.1)
    r = run_experiment(cfg, trace=False).result
    assert r.status == "done", r.error
    assert r.measurements["filter_scans"] > 1 and r.measurements["relay_delay"] == 0
    assert "relay_delayed" not in warning_names(r)


def test_the_paper_profile_delays_the_relay_too():
    """The paper profile's relay1 waits for cycles that agree to period_tol, which cycles on
    the sampling never do: they end the phase as sample_time_too_coarse, and relay1 starts
    again delayed all the same; the saturation relays then run on the delayed input."""
    cfg = lead_process(5.0, profile="paper")
    r = run_experiment(cfg, trace=False).result
    assert r.status == "done", r.error
    assert r.measurements["relay_delay"] == RELAY_DELAY_SCANS
    assert {"sat_relay1", "sat_relay2"} <= {p["phase"] for p in r.phases}
    plant, p = cfg.plant, r.pid
    loop = loop_robustness(plant.num, plant.den, 0.5 * H, p["Kp"], p["Ti"], p["Td"])
    assert loop["stable"] and loop["Ms"] <= 2.0
