"""PID tuning rules: hand-checked values and frequency-response identities."""

import math

import numpy as np
import pytest
import scipy.optimize

from autotuner.tuning import (
    RULE_AMIGO,
    RULE_IMC,
    RULE_NAMES,
    RULE_SIMC,
    RULE_ZN,
    amigo_pid,
    fopdt_half_rule,
    imc_pid,
    simc_pid,
    tune,
    ziegler_nichols_pid,
)
from plant_sim.model import discretize
from plant_sim.quality import sopdt as sopdt_spec
from plant_sim.robustness import loop_response, loop_robustness
from scan_cycle.retune import closed_loop, pid_record

W = np.array([0.003, 0.05, 0.3, 1.0, 7.0])


def ideal(kp, ti, td, w):
    s = 1j * w
    return kp * (1 + 1 / (ti * s) + td * s)


def series(kc, tau_i, tau_d, w):
    s = 1j * w
    return kc * (1 + 1 / (tau_i * s)) * (tau_d * s + 1)


def sopdt(k, theta, a, b, w):
    s = 1j * w
    return k * np.exp(-theta * s) / (a * s**2 + b * s + 1)


def test_simc_plant1_by_hand():
    # K=2, theta=3, T1=10, T2=2, tau_c=3: Kc = 10/(2*6), tauI = min(10, 24) = 10, tauD = 2
    # ideal: Kp = (10/12)(1 + 2/10) = 1, Ti = 12, Td = 20/12
    kp, ti, td = simc_pid(2.0, 3.0, 20.0, 12.0, 3.0)
    assert (kp, ti, td) == pytest.approx((1.0, 12.0, 20.0 / 12.0), rel=1e-14)
    assert np.allclose(ideal(kp, ti, td, W), series(10 / 12, 10.0, 2.0, W), rtol=1e-13)


def test_simc_default_tau_c_is_theta():
    assert simc_pid(2.0, 3.0, 20.0, 12.0, 0.0) == simc_pid(2.0, 3.0, 20.0, 12.0, 3.0)
    assert simc_pid(2.0, 3.0, 20.0, 12.0, -1.0) == simc_pid(2.0, 3.0, 20.0, 12.0, 3.0)


def test_simc_clamped_integral_time():
    # K=1, theta=1, T1=20, T2=1, tau_c=1: Kc = 20/2 = 10, tauI = min(20, 8) = 8, tauD = 1
    kp, ti, td = simc_pid(1.0, 1.0, 20.0, 21.0, 1.0)
    assert (kp, ti, td) == pytest.approx((11.25, 9.0, 8.0 / 9.0), rel=1e-14)
    assert np.allclose(ideal(kp, ti, td, W), series(10.0, 8.0, 1.0, W), rtol=1e-13)


@pytest.mark.parametrize(
    "k, theta, a, b, tau_c",
    [
        (2.0, 3.0, 20.0, 12.0, 3.0),
        (1.0, 2.0, 10.0, 11.0, 0.5),
        (0.37, 4.48, 11.4, 6.42, 0.0),  # underdamped (paper plant 3 model)
        (-1.5, 6.1, 95.68, 18.52, 4.0),
    ],
)
def test_simc_unclamped_cancels_plant(k, theta, a, b, tau_c):
    """Unclamped, C G = exp(-theta s)/((tau_c + theta) s), the SIMC target loop."""
    lam = (tau_c if tau_c > 0 else theta) + theta
    kp, ti, td = simc_pid(k, theta, a, b, tau_c)
    loop = ideal(kp, ti, td, W) * sopdt(k, theta, a, b, W)
    assert np.allclose(loop, np.exp(-1j * W * theta) / (1j * W * lam), rtol=1e-12)


def test_simc_underdamped_values():
    # a=11.4, b=6.42 (xi ~ 0.95), theta=4.48, tau_c=theta: L = 8.96, 4L > b, unclamped
    kp, ti, td = simc_pid(0.37, 4.48, 11.4, 6.42, 0.0)
    assert (kp, ti, td) == pytest.approx((6.42 / (0.37 * 8.96), 6.42, 11.4 / 6.42), rel=1e-14)
    # a=100, b=10 (xi = 0.5), L = 1: Ti clamped to 4, Kp = 10, Td = 10 kept
    assert simc_pid(1.0, 0.5, 100.0, 10.0, 0.5) == pytest.approx((10.0, 4.0, 10.0), rel=1e-14)


def test_simc_negative_gain():
    kp, ti, td = simc_pid(-2.0, 3.0, 20.0, 12.0, 3.0)
    assert (kp, ti, td) == pytest.approx((-1.0, 12.0, 20.0 / 12.0), rel=1e-14)
    kp, ti, td = simc_pid(-1.0, 0.5, 100.0, 10.0, 0.5)
    assert kp < 0 and ti > 0 and td > 0


@pytest.mark.parametrize(
    "args",
    [
        (0.0, 3.0, 20.0, 12.0, 3.0),
        (2.0, -1.0, 20.0, 12.0, 3.0),
        (2.0, 3.0, 0.0, 12.0, 3.0),
        (2.0, 3.0, 20.0, -12.0, 3.0),
        (math.nan, 3.0, 20.0, 12.0, 3.0),
        (2.0, math.inf, 20.0, 12.0, 3.0),
        (2.0, 3.0, 20.0, math.nan, 3.0),
        (2.0, 3.0, 20.0, 12.0, math.nan),
        (2.0, 0.0, 20.0, 12.0, 0.0),  # theta = 0 with default tau_c: no time scale
    ],
)
def test_simc_invalid(args):
    assert all(math.isnan(v) for v in simc_pid(*args))


def test_ziegler_nichols():
    # the "no overshoot" constants: 0.2 Ku, Tu/2, Tu/3
    assert ziegler_nichols_pid(2.534264, 16.20145) == pytest.approx(
        (0.5068528, 8.100725, 5.40048333333333), rel=1e-14
    )
    for args in [(0.0, 16.0), (2.5, 0.0), (2.5, -1.0), (math.nan, 16.0), (2.5, math.inf)]:
        assert all(math.isnan(v) for v in ziegler_nichols_pid(*args))


def test_tune_dispatch():
    assert RULE_NAMES[RULE_SIMC] == "simc" and RULE_NAMES[RULE_ZN] == "zn"
    model = (2.0, 3.0, 20.0, 12.0, 3.0)
    cycle = (2.534264, 16.20145)
    assert tune(RULE_SIMC, *model, *cycle) == pytest.approx((1.0, 12.0, 20.0 / 12.0), rel=1e-14)
    assert tune(RULE_ZN, *model, *cycle) == pytest.approx((0.5068528, 8.100725, 5.4004833333))
    for rule in (-1, 4, 99):
        assert all(math.isnan(v) for v in tune(rule, *model, *cycle))


def test_a_lag_held_at_rounding_gives_no_derivative_time():
    # a first-order model fitted as a second-order one: a = 4e-22 s^2, T2 = a / b = 1.3e-20 s.
    # SIMC's Td = T2 is rounding, not a derivative action: the settings are a PI, Td exactly 0
    # (a filter Td/N of 1e-21 s is no filter a loop can have)
    K, theta, a, b = -51.3, 0.00223, 4.09e-22, 0.0314
    kp, ti, td = tune(RULE_SIMC, K, theta, a, b, 0.0, 0.0, 0.0)
    assert (kp, ti) == pytest.approx(simc_pid(K, theta, a, b, 0.0)[:2], rel=1e-14)
    assert simc_pid(K, theta, a, b, 0.0)[2] > 0.0
    assert td == 0.0
    # a real lag keeps its derivative time
    real = simc_pid(K, theta, 1e-6, b, 0.0)[2]
    assert real > 3e-5 and tune(RULE_SIMC, K, theta, 1e-6, b, 0.0, 0.0, 0.0)[2] == real


def test_rule_numbers_appended():
    assert RULE_NAMES == ("simc", "zn", "imc", "amigo")
    assert (RULE_SIMC, RULE_ZN, RULE_IMC, RULE_AMIGO) == (0, 1, 2, 3)


def test_imc_plant1_by_hand():
    # K=2, theta=3, a=20, b=12, lam=3: d = 9, Ti = 12 - (18 - 9)/18 = 11.5,
    # Kp = 11.5/18, Td = 11.5 - 12 + (20 - 27/54)/11.5 = 13.75/11.5
    assert imc_pid(2.0, 3.0, 20.0, 12.0, 3.0) == pytest.approx(
        (11.5 / 18.0, 11.5, 13.75 / 11.5), rel=1e-14
    )
    assert imc_pid(2.0, 3.0, 20.0, 12.0, 0.0) == imc_pid(2.0, 3.0, 20.0, 12.0, 3.0)
    kp, ti, td = imc_pid(-2.0, 3.0, 20.0, 12.0, 3.0)
    assert kp == pytest.approx(-11.5 / 18.0, rel=1e-14) and ti > 0 and td > 0


@pytest.mark.parametrize(
    "k, theta, a, b, lam",
    [(2.0, 3.0, 20.0, 12.0, 3.0), (1.0, 2.0, 10.0, 11.0, 1.0), (0.37, 4.48, 11.4, 6.42, 2.0)],
)
def test_imc_is_maclaurin_pid_of_ideal_controller(k, theta, a, b, lam):
    """s C_PID(s) agrees with s c(s) = s (a s^2 + b s + 1)/(K ((lam s+1)^2 - e^{-theta s}))
    to second order in s: the error falls as w^3."""
    kp, ti, td = imc_pid(k, theta, a, b, lam)
    errs = []
    for w in (1e-3, 2e-3):
        s = 1j * w
        ideal_c = (a * s**2 + b * s + 1) / (k * ((lam * s + 1) ** 2 - np.exp(-theta * s)))
        errs.append(abs(s * ideal(kp, ti, td, w) - s * ideal_c))
    assert errs[1] / errs[0] == pytest.approx(8.0, rel=0.05)


def test_imc_invalid():
    for args in [(0.0, 3.0, 20.0, 12.0, 3.0), (2.0, 3.0, -1.0, 12.0, 3.0),
                 (2.0, 0.0, 20.0, 12.0, 0.0), (2.0, 3.0, 20.0, 12.0, math.nan),
                 (2.0, 3.0, 1.0, 2.0, 100.0)]:  # Ti = 2 - (2e4 - 9)/406 < 0
        assert all(math.isnan(v) for v in imc_pid(*args))
    # large lam: Td would be negative, set to 0 (PI)
    kp, ti, td = imc_pid(1.0, 1.0, 1.0, 20.0, 5.0)
    assert td == 0.0 and ti > 0 and kp > 0


def test_half_rule():
    assert fopdt_half_rule(3.0, 20.0, 12.0) == pytest.approx((11.0, 4.0), rel=1e-14)
    # underdamped: treated as T1 = T2 = b/2
    assert fopdt_half_rule(4.48, 11.4, 6.42) == pytest.approx((4.815, 6.085), rel=1e-14)


def test_amigo_plant1_by_hand():
    # T = 11, L = 4: Kp = (0.2 + 0.45*11/4)/2 = 0.71875, Ti = 4*(1.6 + 8.8)/(4 + 1.1),
    # Td = 0.5*4*11/(1.2 + 11)
    assert amigo_pid(2.0, 3.0, 20.0, 12.0) == pytest.approx(
        (0.71875, 41.6 / 5.1, 22.0 / 12.2), rel=1e-14
    )
    assert amigo_pid(-2.0, 3.0, 20.0, 12.0)[0] == pytest.approx(-0.71875, rel=1e-14)
    for args in [(0.0, 3.0, 20.0, 12.0), (2.0, 3.0, 20.0, math.nan), (2.0, -1.0, 20.0, 12.0)]:
        assert all(math.isnan(v) for v in amigo_pid(*args))


def test_tune_dispatch_new_rules():
    model = (2.0, 3.0, 20.0, 12.0, 3.0)
    cycle = (2.534264, 16.20145)
    assert tune(RULE_IMC, *model, *cycle) == imc_pid(*model)
    assert tune(RULE_AMIGO, *model, *cycle) == amigo_pid(*model[:4])


# Reverse-acting plants K e^{-theta s}/(a s^2 + b s + 1) (K < 0): the point of the safety
# issue (-1.5 e^{-0.9 s}/((4 s + 1)(0.7 s + 1))), plant 1 mirrored, an underdamped model and a
# delay-dominant plant.
REVERSE = [(-1.5, 0.9, 2.8, 4.7), (-2.0, 3.0, 20.0, 12.0), (-0.37, 4.48, 11.4, 6.42),
           (-1.0, 5.0, 0.5, 1.5)]


def ultimate_point(K, theta, a, b):
    """(|Ku|, Tu [s]) of the plant: the gain and period at which its phase is -180 deg, what the
    relay measures (Ku = 4B/(pi A) > 0 whatever the sign of K)."""
    def phase(w):
        return -theta * w - math.atan2(b * w, 1.0 - a * w * w) + math.pi

    w = scipy.optimize.brentq(phase, 1e-9, 1e3)
    return abs(1.0 - a * w * w + 1j * b * w) / abs(K), 2.0 * math.pi / w


def rule_pid(rule, K, theta, a, b):
    return tune(rule, K, theta, a, b, 0.0, *ultimate_point(K, theta, a, b))


@pytest.mark.parametrize("rule", range(len(RULE_NAMES)), ids=RULE_NAMES)
@pytest.mark.parametrize("plant", REVERSE)
def test_every_rule_keeps_the_loops_sign(rule, plant):
    """A reverse-acting plant gets the mirror image of the direct-acting plant's PID: Kp has
    the sign of K (the relay's Ku is a magnitude), Ti and Td are the same."""
    K, theta, a, b = plant
    kp, ti, td = rule_pid(rule, K, theta, a, b)
    assert kp < 0.0 and ti > 0.0 and td >= 0.0
    assert (-kp, ti, td) == rule_pid(rule, -K, theta, a, b)


def test_zn_needs_the_sign_of_the_plant():
    cycle = (2.534264, 16.20145)
    for K in (0.0, math.nan, math.inf):
        assert all(math.isnan(v) for v in tune(RULE_ZN, K, 3.0, 20.0, 12.0, 0.0, *cycle))
    # Ku as the relay gives it (> 0) or already signed: the sign is the plant's
    assert tune(RULE_ZN, -2.0, 3.0, 20.0, 12.0, 0.0, *cycle) == tune(
        RULE_ZN, -2.0, 3.0, 20.0, 12.0, 0.0, -cycle[0], cycle[1])


@pytest.mark.parametrize("rule", range(len(RULE_NAMES)), ids=RULE_NAMES)
@pytest.mark.parametrize("plant", REVERSE)
def test_every_rule_closes_a_stable_loop_on_reverse_acting_plants(rule, plant):
    """The block's discrete PID (h = 0.01 s) on the true plant, unit load step at the plant
    input: the error dies out; and the continuous loop's poles are all stable."""
    K, theta, a, b = plant
    kp, ti, td = rule_pid(rule, K, theta, a, b)
    assert loop_robustness([K], [a, b, 1.0], theta, kp, ti, td)["stable"]
    h, t_end = 0.01, 20.0 * (theta + b + ti)
    y, _ = closed_loop(discretize(sopdt_spec(K, theta, a=a, b=b), h), pid_record(kp, ti, td),
                       np.zeros(int(t_end / h)), 1.0)
    peak = np.max(np.abs(y))
    assert np.all(np.isfinite(y)) and np.max(np.abs(y[-len(y) // 10:])) < 1e-3 * peak


def test_zn_places_the_ultimate_point_away_from_minus_one():
    """At the ultimate frequency the loop is L = -C(jw180)/Ku whatever the plant: the rule's
    constants alone fix |S| there (1.26 with the filter Td/10; 2.19 for the classic rule)."""
    for K, theta, a, b in REVERSE:
        ku, tu = ultimate_point(K, theta, a, b)
        kp, ti, td = rule_pid(RULE_ZN, K, theta, a, b)
        w = 2 * math.pi / tu
        L = loop_response([K], [a, b, 1.0], theta, kp, ti, td, [w])[0]
        x = 2 * math.pi / 3
        c = 1 + (x * x / 10 + 1j * x) / (1 + x * x / 100) - 1j / math.pi
        assert L == pytest.approx(-0.2 * c, rel=1e-9)
        assert 1 / abs(1 + L) == pytest.approx(1.263, abs=1e-3)


@pytest.mark.parametrize("sign", [-1.0, 1.0])
@pytest.mark.parametrize("rule", range(len(RULE_NAMES)), ids=RULE_NAMES)
def test_every_rule_is_robust_on_the_plant_of_the_safety_issue(rule, sign):
    """-1.5 e^{-0.9 s}/((4 s + 1)(0.7 s + 1)) and its direct-acting mirror, default settings,
    the true ultimate point: a stable loop with Ms <= 2.2 on the true plant."""
    K, theta, a, b = sign * 1.5, 0.9, 2.8, 4.7
    r = loop_robustness([K], [a, b, 1.0], theta, *rule_pid(rule, K, theta, a, b))
    assert r["stable"] and r["Ms"] <= 2.2
