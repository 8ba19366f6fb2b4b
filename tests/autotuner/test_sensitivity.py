"""The robustness guard: Ms of the block's PID on the identified model (against python-control
on the same loop) and the detuning search that brings it within ms_max."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from autotuner.sensitivity import (
    BAND_GAIN_MAX,
    BAND_MARGIN,
    DETUNE_STEP,
    band_gain,
    measured_gain_scale,
    measured_ms,
    model_ms,
    relay_point,
    robust_tune,
)
from autotuner.settings import SettingsError, TunerSettings
from autotuner.tuning import RULE_AMIGO, RULE_IMC, RULE_SIMC, RULE_ZN, tune
from plant_sim.model import PlantSpec
from plant_sim.robustness import loop_robustness
from scan_cycle.config import load_config
from scan_cycle.experiment import run_experiment
from scan_cycle.report.markdown import _pid_line as pid_line
from scan_cycle.report.result import summary, to_json_dict

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
N = 10.0
H = 0.01

# (K, theta, a, b, kp, ti, td, h): FOPDT (a = 0) PI and PID, paper plant 1 with SIMC, an
# underdamped model near its stability limit, no dead time with and without the hold, a
# reverse-acting plant, a tiny a
LOOPS = [
    (2.0, 3.0, 20.0, 12.0, 1.0, 12.0, 5.0 / 3.0, H),
    (1.0, 1.0, 0.0, 5.0, 2.0, 5.0, 0.0, H),
    (1.0, 1.0, 0.0, 5.0, 2.0, 5.0, 0.4, 0.0),
    (1.0, 0.5, 4.0, 0.8, 0.5, 2.0, 0.5, H),
    (1.0, 0.0, 10.0, 11.0, 20.0, 5.0, 1.0, 0.0),
    (1.0, 0.0, 10.0, 11.0, 20.0, 5.0, 1.0, 0.02),
    (-1.5, 0.3, 2.0, 3.0, -1.0, 3.0, 0.5, H),
    (1.0, 1e-4, 1e-14, 0.05, 50.0, 0.05, 0.0, 0.001),
]


def reference_ms(K, theta, a, b, kp, ti, td, h):
    den = [a, b, 1.0] if a > 0.0 else [b, 1.0]
    return loop_robustness([K], den, theta + 0.5 * h, kp, ti, td, N)


@pytest.mark.parametrize("loop", LOOPS)
def test_model_ms_matches_python_control(loop):
    ref = reference_ms(*loop)
    assert ref["stable"]
    assert model_ms(*loop[:7], N, loop[7]) == pytest.approx(ref["Ms"], rel=1e-5)


@pytest.mark.parametrize("kp", [2.9, 2.95, 4.0, 1100.0])
def test_unstable_loop_is_inf(kp):
    # paper plant 1 with SIMC's Ti and Td: Kp 1 gives Ms 1.63, Kp 2.9 Ms 122, and between
    # 2.9 and 2.95 the loop loses stability
    K, theta, a, b, ti, td = 2.0, 3.0, 20.0, 12.0, 12.0, 5.0 / 3.0
    ref = reference_ms(K, theta, a, b, kp, ti, td, H)
    ms = model_ms(K, theta, a, b, kp, ti, td, N, H)
    if kp < 2.92:
        assert ref["stable"] and ms == pytest.approx(ref["Ms"], rel=1e-5) and ms > 100.0
    else:
        assert not ref["stable"] and ms == math.inf


def test_positive_feedback_is_inf_and_invalid_input_nan():
    assert model_ms(1.0, 1.0, 0.0, 5.0, -2.0, 5.0, 0.0, N, H) == math.inf
    assert math.isnan(model_ms(1.0, 1.0, 0.0, 5.0, 2.0, 0.0, 0.0, N, H))  # no integral
    assert math.isnan(model_ms(1.0, 1.0, 1.0, -1.0, 2.0, 5.0, 0.0, N, H))  # unstable model
    assert math.isnan(model_ms(1.0, math.nan, 1.0, 2.0, 2.0, 5.0, 0.0, N, H))


def test_rule_settings_kept_when_robust():
    # paper plant 1: SIMC gives Kp 1, Ti 12, Td 5/3 with Ms 1.63 on the model
    kp, ti, td, ms, detune = robust_tune(RULE_SIMC, 2.0, 3.0, 20.0, 12.0, 0.0, 1.0, 1.0, N,
                                         H, 1.8)
    assert (kp, ti, td) == tune(RULE_SIMC, 2.0, 3.0, 20.0, 12.0, 0.0, 1.0, 1.0)
    assert (kp, ti, td) == pytest.approx((1.0, 12.0, 5.0 / 3.0), rel=1e-12)
    assert detune == 1.0
    assert ms == model_ms(2.0, 3.0, 20.0, 12.0, kp, ti, td, N, H) < 1.8


# lag-dominant SOPDT (K 1, theta 0.01, T1 10, T2 1) and a second-order lag with theta ~ 0
# (1e-17 s: a fitted dead time that is rounding)
LAGGY = [(1.0, 0.01, 10.0, 11.0), (1.0, 1e-6, 10.0, 11.0), (1.0, 1e-17, 10.0, 11.0),
         (1.0, 0.0, 10.0, 11.0)]


@pytest.mark.parametrize("rule", [RULE_SIMC, RULE_IMC])
@pytest.mark.parametrize("model", LAGGY)
def test_detuning_meets_ms_max(rule, model):
    K, theta, a, b = model
    ms_max = 1.8
    rule_kp, rule_ti, rule_td = tune(rule, K, theta, a, b, 0.0, 1.0, 1.0)
    if math.isfinite(rule_kp):  # theta = 0: the rule has no design (tau_c = theta = 0)
        assert not model_ms(K, theta, a, b, rule_kp, rule_ti, rule_td, N, H) <= ms_max
    kp, ti, td, ms, detune = robust_tune(rule, K, theta, a, b, 0.0, 1.0, 1.0, N, H, ms_max)
    assert detune > 1.0
    assert ms == model_ms(K, theta, a, b, kp, ti, td, N, H) <= ms_max
    # the step before was not enough: the search stops at the first setting that meets it
    tc0 = max(theta, H)  # the closed loop starts at one scan at the fastest
    prev = tune(rule, K, theta, a, b, tc0 * detune / DETUNE_STEP, 1.0, 1.0)
    assert not model_ms(K, theta, a, b, *prev, N, H) <= ms_max
    assert (kp, ti, td) == tune(rule, K, theta, a, b, tc0 * detune, 1.0, 1.0)
    # the loop on the model (with the hold's h/2) as python-control sees it
    ref = reference_ms(K, theta, a, b, kp, ti, td, H)
    assert ref["stable"] and ref["Ms"] == pytest.approx(ms, rel=1e-5)


def _band_reference(kp, ti, td, ku, w1, h):
    """max |C(jw)| BAND_MARGIN / Ku w1 / w over a dense grid from w1 to pi/h."""
    w = np.geomspace(w1, math.pi / h, 200_000)
    s = 1j * w
    c = 1.0 + 1.0 / (ti * s) + td * s / (td / N * s + 1.0)
    return float(np.max(np.abs(kp * c) * BAND_MARGIN / ku * w1 / w))


def test_band_gain_of_a_pi_peaks_at_its_relay_frequency():
    # |C| of a PI falls with w, and so does the 1/w bound of the process: the peak is at w1
    kp, ti, ku, w1 = 3.0, 2.0, 10.0, 0.5
    at_w1 = kp * math.sqrt(1.0 + 1.0 / (w1 * ti) ** 2) * BAND_MARGIN / ku
    assert band_gain(kp, ti, 0.0, N, ku, w1, H) == pytest.approx(at_w1, rel=1e-12)
    assert BAND_MARGIN == pytest.approx(1.3049, abs=1e-4)


def test_band_gain_of_a_pid_peaks_at_the_relay_frequency():
    # a lead process tuned on a model with a second lag (the undeclared slew of
    # tools/actuator_grid.py, 2(4s+1)/(10s+1)^2 with 0.2 s of dead time): Kp 13.6, Td 1.43 s
    # against relay 1's Ku 18.7 at 1.22 rad/s, at a 0.1 s scan: |C| w1 / w of these settings
    # falls above w1 (on other settings a PID's can rise there), so the peak is at w1, on a
    # dense grid too
    kp, ti, td, ku, w1, h = 13.62, 6.134, 1.433, 18.74, 1.2236, 0.1
    g = band_gain(kp, ti, td, N, ku, w1, h)
    assert g == pytest.approx(_band_reference(kp, ti, td, ku, w1, h), rel=1e-12)
    at_w1 = abs(kp * (1.0 + 1.0 / (ti * 1j * w1) + td * 1j * w1 / (td / N * 1j * w1 + 1.0)))
    assert g == pytest.approx(at_w1 * BAND_MARGIN / ku, rel=1e-12)
    assert g > BAND_GAIN_MAX


def test_band_gain_without_a_relay_point_is_zero():
    assert band_gain(1.0, 2.0, 0.5, N, math.nan, 1.0, H) == 0.0
    assert band_gain(1.0, 2.0, 0.5, N, 5.0, math.nan, H) == 0.0


def test_band_detunes_until_the_loop_crosses_over_nowhere_above_w1():
    # the model the record fit gave that process (K 2, theta 0.2 s, T1 16.5 s, T2 2.28 s):
    # on it the rule's settings meet ms_max after a few steps, and cross over far above w1
    K, theta, a, b, ku, w1, h = 2.0, 0.2, 37.593, 18.753, 18.738, 1.2236, 0.1
    tu = 2.0 * math.pi / w1
    kp0, ti0, td0, ms0, detune0 = robust_tune(RULE_SIMC, K, theta, a, b, 0.0, ku, tu, N, h,
                                              1.8)
    assert ms0 <= 1.8 and band_gain(kp0, ti0, td0, N, ku, w1, h) > 2.0
    kp, ti, td, ms, detune = robust_tune(RULE_SIMC, K, theta, a, b, 0.0, ku, tu, N, h, 1.8,
                                         band=True)
    assert detune > detune0 and ms <= 1.8 and kp < kp0
    assert band_gain(kp, ti, td, N, ku, w1, h) < BAND_GAIN_MAX
    # the step before still crossed over above w1: the search stops at the first that does not
    prev = tune(RULE_SIMC, K, theta, a, b, theta * detune / DETUNE_STEP, ku, tu)
    assert band_gain(*prev, N, ku, w1, h) >= BAND_GAIN_MAX
    assert (kp, ti, td) == tune(RULE_SIMC, K, theta, a, b, theta * detune, ku, tu)


@pytest.mark.parametrize("rule", [RULE_SIMC, RULE_IMC])
def test_a_dead_time_below_one_scan_tunes_as_one_scan(rule):
    # a record fit's theta of 7e-17 s once started the detuning at tau_c = 7e-17 s, and
    # 40 steps later handed back Kp 5e7 (a loop unstable on the process)
    rounded = robust_tune(rule, 1.0, 1e-17, 10.0, 11.0, 0.0, 1.0, 1.0, N, H, 1.8)
    none = robust_tune(rule, 1.0, 0.0, 10.0, 11.0, 0.0, 1.0, 1.0, N, H, 1.8)
    assert rounded[3] <= 1.8 and rounded == pytest.approx(none, rel=1e-9)


@pytest.mark.parametrize("rule", [RULE_ZN, RULE_AMIGO])
def test_gain_rules_detune_kp_and_ti_together(rule):
    K, theta, a, b, ku, tu = 2.0, 3.0, 20.0, 12.0, 1.3, 16.2
    ms_max = 1.2
    kp0, ti0, td0 = tune(rule, K, theta, a, b, 0.0, ku, tu)
    assert model_ms(K, theta, a, b, kp0, ti0, td0, N, H) > ms_max
    kp, ti, td, ms, detune = robust_tune(rule, K, theta, a, b, 0.0, ku, tu, N, H, ms_max)
    assert detune > 1.0 and ms <= ms_max
    assert (kp, ti, td) == pytest.approx((kp0 / detune, ti0 * detune, td0), rel=1e-12)


def test_unreachable_ms_max_returns_the_most_detuned():
    # ms_max just above 1: no setting meets it; the search ends after its bounded steps
    kp, ti, td, ms, detune = robust_tune(RULE_ZN, 2.0, 3.0, 20.0, 12.0, 0.0, 1.3, 16.2, N, H,
                                         1.0 + 1e-9)
    assert math.isfinite(ms) and ms > 1.0 + 1e-9
    assert detune > 1e6 and math.isfinite(kp)


@pytest.mark.parametrize("value", [1.0, 0.5, 11.0, math.inf])
def test_ms_max_out_of_bounds_is_a_settings_error(value):
    with pytest.raises(SettingsError, match="ms_max"):
        TunerSettings(ms_max=value)


def test_block_detunes_and_reports():
    """A lag-dominant plant, e^-0.1s / ((10 s + 1)(s + 1)): the model is almost exact, SIMC's
    settings have Ms above 1.8 on it, the block detunes them and says so."""
    cfg = load_config(CONFIGS / "plant1.toml")
    plant = PlantSpec(num=(1.0,), den=(10.0, 11.0, 1.0), delay=0.1)
    cfg = dataclasses.replace(cfg, plant=plant,
                              tuner=dataclasses.replace(cfg.tuner, relay_amplitude=0.5))
    x = run_experiment(cfg)
    r = x.result
    assert r.status == "done"
    m = r.model
    assert m.theta == pytest.approx(0.1, abs=0.01)
    p = r.pid
    assert p["detune"] > 1.0
    assert "detuned" in [w["name"] for w in r.warnings]
    rule = tune(RULE_SIMC, m.K, m.theta, m.a, m.b, 0.0, 1.0, 1.0)
    assert model_ms(m.K, m.theta, m.a, m.b, *rule, N, H) > cfg.tuner.ms_max
    # Ms on the model, and on the model raised to the gain relay 1 measured where it falls
    # short of it (here by a few per cent)
    meas = r.measurements
    scale = measured_gain_scale(m.K, m.a, m.b, meas["Ku1"], 2.0 * math.pi / meas["period1_relay"])
    assert p["alternative"] is None and 1.0 <= scale < 1.05
    assert p["ms_model"] == pytest.approx(max(
        model_ms(gain, m.theta, m.a, m.b, p["Kp"], p["Ti"], p["Td"], N, H)
        for gain in (m.K, m.K * scale)), rel=1e-9)
    assert p["ms_model"] <= cfg.tuner.ms_max
    true = loop_robustness(plant.num, plant.den, plant.delay + 0.5 * H, p["Kp"], p["Ti"],
                           p["Td"], N)
    assert true["stable"] and true["Ms"] <= 2.0
    d = to_json_dict(x)
    assert d["pid"]["detune"] == p["detune"] and d["pid"]["ms_max"] == cfg.tuner.ms_max
    assert "detuned by" in summary(x, d)
    assert f"detuned by {p['detune']:.4g} (ms_max 1.8)" in pid_line(d["pid"])  # the report's
    # the settings' largest loop gain above w1, recomputed from what relay 1 measured
    band = band_gain(p["Kp"], p["Ti"], p["Td"], N, meas["Ku1"], meas["omega1"], H)
    assert d["pid"]["band_gain"] == pytest.approx(band, rel=1e-12) and band < BAND_GAIN_MAX
    assert f"loop gain above w1 at most {band:.3g}" in summary(x, d)
    # and their |S| at the points the relays measured, from the reported Ku and periods
    # (noise-free: no filter, no delayed input, the relays' own hysteresis; relay 2 only when
    # the second experiment ran)
    points = [relay_point(meas["Ku1"], 2.0 * math.pi / meas["period1_relay"], 0.0,
                          cfg.tuner.relay_hysteresis, meas["amplitude1"], 1.0, False)]
    if meas["period2_relay"] is not None:
        points.append(relay_point(meas["Ku2"], 2.0 * math.pi / meas["period2_relay"], 0.0, 0.0,
                                  meas["amplitude2"], 1.0, True))
    points = np.array(points)
    at_points = measured_ms(p["Kp"], p["Ti"], p["Td"], N, points)
    assert d["pid"]["ms_measured"] == pytest.approx(at_points, rel=1e-9)
    assert 1.0 < at_points <= cfg.tuner.ms_max
    assert f"|S| at the measured points at most {at_points:.3g}" in summary(x, d)


def test_detuning_also_holds_on_the_alternative_with_the_lag_as_dead_time():
    # a noisy record of a lag-dominant process fitted with a tiny dead time and a short lag
    # (K 10, theta 2e-4, T1 2.66, T2 5e-3): the settings also meet ms_max on the model with
    # that lag as dead time (theta 5.2e-3, first order), where the plain guard's are unstable
    K, theta, t1, t2 = 10.0, 2e-4, 2.66, 5e-3
    a, b = t1 * t2, t1 + t2
    h = 1e-3
    alone = robust_tune(RULE_SIMC, K, theta, a, b, 0.0, math.nan, math.nan, N, h, 1.8)
    assert alone[3] <= 1.8
    assert model_ms(K, theta + t2, 0.0, t1, *alone[:3], N, h) > 2.0
    both = robust_tune(RULE_SIMC, K, theta, a, b, 0.0, math.nan, math.nan, N, h, 1.8,
                       theta + t2, 0.0, t1)
    assert both[4] > alone[4]
    assert model_ms(K, theta + t2, 0.0, t1, *both[:3], N, h) <= 1.8 + 1e-12
    assert model_ms(K, theta, a, b, *both[:3], N, h) <= both[3] <= 1.8


def test_the_gain_scale_raises_a_model_to_the_gain_the_relay_measured():
    K, a, b, w = 2.0, 20.0, 12.0, 0.4
    gain = abs(K / (a * (1j * w) ** 2 + b * 1j * w + 1.0))
    # a model with the relay's own gain at w, or more, is left as it is
    assert measured_gain_scale(K, a, b, 1.0 / gain, w) == 1.0
    assert measured_gain_scale(-K, a, b, -1.0 / gain, w) == 1.0
    assert measured_gain_scale(K, a, b, 2.0 / gain, w) == 1.0
    # one with a fifth of what the relay measured is raised to it
    assert measured_gain_scale(K, a, b, 0.2 / gain, w) == pytest.approx(5.0, rel=1e-12)
    assert measured_gain_scale(K, a, b, 0.9 / gain, w) == pytest.approx(1.0 / 0.9, rel=1e-12)
    assert measured_gain_scale(K, a, b, math.nan, w) == 1.0


def test_detuning_also_holds_on_the_model_raised_to_the_gain_relay_1_measured():
    # a strong lead, K (1.19 s + 1) e^-0.122s / (4.82 s + 1)^2 sampled at a fifth of its dead
    # time, whose record was fitted by an SOPDT with a fifth of the process's gain at the
    # relay's w1 (its lead rolls it off as 1/w, the model as 1/w^2): the settings tuned on
    # that model alone leave the process's loop at Ms 11; met also on the model raised to
    # the gain relay 1 measured (w1 10.86 rad/s, Ku1 2470), they keep it below 2
    plant = PlantSpec(num=(-0.1315186457777801, -0.11022053712416305),
                      den=(23.236051174468916, 9.640757475316743, 1.0), delay=0.12188957)
    K, theta, a, b, h = -0.11022053712, 0.12188957, 11.144873, 9.399605, 0.024377914
    ku, w1 = 2470.07, 10.8631
    scale = measured_gain_scale(K, a, b, ku, w1)
    assert scale == pytest.approx(4.8, abs=0.1)
    tu = 2.0 * math.pi / w1
    alone = robust_tune(RULE_SIMC, K, theta, a, b, 0.0, ku, tu, N, h, 1.8)
    assert alone[3] <= 1.8
    assert loop_robustness(plant.num, plant.den, plant.delay, *alone[:3], N)["Ms"] > 5.0
    both = robust_tune(RULE_SIMC, K, theta, a, b, 0.0, ku, tu, N, h, 1.8, math.nan, math.nan,
                       math.nan, scale)
    assert both[4] > alone[4]
    assert model_ms(K * scale, theta, a, b, *both[:3], N, h) <= both[3] <= 1.8
    assert model_ms(K, theta, a, b, *both[:3], N, h) <= both[3]
    true = loop_robustness(plant.num, plant.den, plant.delay + 0.5 * h, *both[:3], N)
    assert true["stable"] and true["Ms"] <= 2.0


def test_detuning_holds_on_the_alternative_raised_to_the_gain_relay_1_measured():
    # the same lead, its step approximation fitted without the dead-time floor (theta 0) and
    # the floored fit as the alternative (theta 0.122 s): the model without dead time allows
    # any gain, the alternative at its own fitted gain lets the process's loop reach Ms 40
    # (2.3 with the model alone raised to the gain relay 1 measured); met also on the
    # alternative raised to it, it stays below 2
    plant = PlantSpec(num=(-0.1315186457777801, -0.11022053712416305),
                      den=(23.236051174468916, 9.640757475316743, 1.0), delay=0.12188957)
    K, h = -0.11022053712, 0.024377914
    ku, w1 = 2470.07, 10.8631
    tu = 2.0 * math.pi / w1
    model, alt = (0.0, 13.4441, 8.79262), (0.12188957, 12.3182, 8.70059)
    scale = measured_gain_scale(K, *model[1:], ku, w1)
    scale_alt = measured_gain_scale(K, *alt[1:], ku, w1)
    assert scale_alt == pytest.approx(5.3, abs=0.1)
    plain = robust_tune(RULE_SIMC, K, *model, 0.0, ku, tu, N, h, 1.8, *alt, scale)
    true = loop_robustness(plant.num, plant.den, plant.delay + 0.5 * h, *plain[:3], N)
    assert plain[3] <= 1.8 and true["Ms"] > 2.0
    both = robust_tune(RULE_SIMC, K, *model, 0.0, ku, tu, N, h, 1.8, *alt, scale, scale_alt)
    assert both[4] > plain[4]
    assert model_ms(K * scale_alt, *alt, *both[:3], N, h) <= both[3] <= 1.8
    true = loop_robustness(plant.num, plant.den, plant.delay + 0.5 * h, *both[:3], N)
    assert true["stable"] and true["Ms"] <= 2.0


def _fopdt(K, theta, tau, w):
    return K * np.exp(-1j * w * theta) / (1j * w * tau + 1.0)


@pytest.mark.parametrize("K", [2.0, -2.0])
@pytest.mark.parametrize("delay, eps", [(0.0, 0.0), (0.4, 0.0), (0.4, 0.05)])
def test_relay_point_is_the_process_response_the_relay_measured(K, delay, eps):
    # 2 e^(-3 s) / (10 s + 1) in a relay loop with a further delay and a hysteresis eps:
    # it oscillates where G e^(-j w delay) = -(pi A / 4 B) e^(j asin(eps / A)), the relay's
    # describing function; relay_point takes both out again and returns G there
    A = 0.2
    phase = math.pi - math.asin(eps / A)  # the lag G e^(-j w delay) has at the oscillation
    w = brentq(lambda x: 3.0 * x + math.atan(10.0 * x) + delay * x - phase, 1e-6, 10.0)
    Ku = 1.0 / abs(_fopdt(K, 3.0, 10.0, w))
    point = relay_point(math.copysign(Ku, K), w, delay, eps, A, math.copysign(1.0, K), False)
    assert point[0] == w
    assert complex(point[1], point[2]) == pytest.approx(_fopdt(K, 3.0, 10.0, w), rel=1e-9)
    # the relay on the integrated error: G / (j w) at -180 deg, |G| = w / Ku
    w2 = brentq(lambda x: 3.0 * x + math.atan(10.0 * x) + delay * x + 0.5 * math.pi - phase,
                1e-6, 10.0)
    Ku2 = w2 / abs(_fopdt(K, 3.0, 10.0, w2))
    point = relay_point(Ku2, w2, delay, eps, A, math.copysign(1.0, K), True)
    assert complex(point[1], point[2]) == pytest.approx(_fopdt(K, 3.0, 10.0, w2), rel=1e-9)
    assert math.isnan(relay_point(math.nan, w, delay, eps, A, 1.0, False)[0])


def test_measured_ms_is_the_sensitivity_at_the_measured_points():
    kp, ti, td = 1.0, 12.0, 5.0 / 3.0
    w = np.array([0.3, 0.12])
    g = 2.0 * np.exp(-3j * w) / ((10j * w + 1) * (2j * w + 1))
    c = kp * (1.0 + 1.0 / (1j * w * ti) + 1j * w * td / (1j * w * td / N + 1.0))
    points = np.array([[w[0], g[0].real, g[0].imag], [w[1], g[1].real, g[1].imag],
                       [math.nan, 0.0, 0.0]])  # a relay that did not run
    assert measured_ms(kp, ti, td, N, points) == pytest.approx(
        max(1.0 / np.abs(1.0 + c * g)), rel=1e-12)
    assert measured_ms(kp, ti, td, N, points[2:]) == 0.0


def test_detuning_also_holds_at_the_points_the_relays_measured():
    # the model (plant 1) has the rule's settings within ms_max; the process the relay
    # measured had twice the model's gain at w1, phase -180 deg: |S| there is above
    # ms_max, and the settings are detuned until it is not
    K, theta, a, b = 2.0, 3.0, 20.0, 12.0
    w1 = 0.3
    g1 = 2.0 * abs(K / (a * (1j * w1) ** 2 + b * 1j * w1 + 1.0))
    points = np.array([[w1, -g1, 0.0]])
    kp0, ti0, td0, ms0, detune0 = robust_tune(RULE_SIMC, K, theta, a, b, 0.0, 1.0 / g1,
                                              2.0 * math.pi / w1, N, H, 1.8)
    assert detune0 == 1.0 and measured_ms(kp0, ti0, td0, N, points) > 1.8
    kp, ti, td, ms, detune = robust_tune(RULE_SIMC, K, theta, a, b, 0.0, 1.0 / g1,
                                         2.0 * math.pi / w1, N, H, 1.8, math.nan, math.nan,
                                         math.nan, 1.0, 1.0, False, points)
    assert detune > 1.0 and kp < kp0
    assert measured_ms(kp, ti, td, N, points) <= 1.8
    # the first detuning step that meets it: the step before does not
    before = tune(RULE_SIMC, K, theta, a, b, theta * detune / DETUNE_STEP, 1.0 / g1,
                  2.0 * math.pi / w1)
    assert measured_ms(*before, N, points) > 1.8
