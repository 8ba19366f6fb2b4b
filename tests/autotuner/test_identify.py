"""Closed-form identification against exact frequencies of known plants (docs/method.md 9.1)."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from autotuner.identify import (
    critically_damped,
    solve_ab,
    solve_ab_ultimate,
    time_constants,
    ultimate_gain,
)
from autotuner.result import damped_form

# name: (K, theta, lag time constants, lead time constants), each factor (T s + 1)
PLANTS = {
    1: (2.0, 3.0, (10.0, 2.0), ()),
    2: (1.0, 2.0, (10.0, 1.0), ()),
    3: (10.0 / 27.0, 4.0, (2.0, 4.0, 1 / 3, 1 / 3, 1 / 3), ()),
    4: (1.5, 3.0, (10.0, 8.0, 2.5, 3.0, 0.1), (1.5,)),
    5: (2.0, 1.0, (10.0, 5.0), ()),
}

# docs/method.md 9.1: K, w_u, K_u, T_u, w2 (phase -90 deg), Ku2 (of G/s)
TABLE = {
    1: (2, 0.387816, 2.534264, 16.20145, 0.131322, 0.112058),
    2: (1, 0.598512, 7.071899, 10.49801, 0.174246, 0.355340),
    3: (0.370370, 0.328353, 5.428357, 19.13546, 0.148880, 0.489961),
    4: (1.5, 0.171295, 2.657706, 36.68041, 0.067830, 0.064019),
    5: (2, 0.538872, 7.875664, 11.65988, 0.123961, 0.116139),
}


def phase(plant, w):
    """Unwrapped phase [rad] of the plant at w [rad/s]."""
    _, theta, lags, leads = plant
    return -theta * w - sum(math.atan(t * w) for t in lags) + sum(math.atan(t * w) for t in leads)


def response(plant, w):
    """Complex frequency response G(jw)."""
    k, theta, lags, leads = plant
    s = 1j * w
    g = k * np.exp(-theta * s)
    for t in lags:
        g /= t * s + 1
    for t in leads:
        g *= t * s + 1
    return g


def phase_crossing(plant, target):
    """Frequency [rad/s] where the phase equals target, by brentq."""
    hi = 1.0
    while phase(plant, hi) > target:
        hi *= 2.0
    return brentq(lambda w: phase(plant, w) - target, 1e-12, hi, xtol=1e-300, rtol=8.9e-16)


def exact_w(plant):
    return phase_crossing(plant, -math.pi), phase_crossing(plant, -math.pi / 2)


@pytest.mark.parametrize("n", sorted(TABLE))
def test_helper_reproduces_method_table(n):
    plant = PLANTS[n]
    k, wu, ku, tu, w2_ref, ku2 = TABLE[n]
    w1, w2 = exact_w(plant)
    assert plant[0] == pytest.approx(k, abs=5e-7)
    assert w1 == pytest.approx(wu, abs=5e-7)
    assert w2 == pytest.approx(w2_ref, abs=5e-7)
    # gains and period to one unit in the table's last digit
    assert 1 / abs(response(plant, w1)) == pytest.approx(ku, abs=1e-6)
    assert 2 * math.pi / w1 == pytest.approx(tu, abs=1e-5)
    assert w2 / abs(response(plant, w2)) == pytest.approx(ku2, abs=1e-6)


def recover(t1, t2, theta):
    plant = (1.0, theta, (t1, t2), ())
    w1, w2 = exact_w(plant)
    return time_constants(*solve_ab(theta, w1, w2))


@pytest.mark.parametrize("n", [1, 2, 5])
def test_exact_frequencies_recover_paper_plants(n):
    _, theta, (t1, t2), _ = PLANTS[n]
    assert recover(t1, t2, theta) == pytest.approx((t1, t2), rel=1e-9)


def test_exact_frequencies_recover_random_overdamped_plants():
    rng = np.random.default_rng(20230113)
    for _ in range(200):
        t1 = rng.uniform(0.5, 50.0)
        t2 = t1 / rng.uniform(1.5, 20.0)
        theta = t1 * rng.uniform(0.05, 2.0)
        got = recover(t1, t2, theta)
        assert got == pytest.approx((t1, t2), rel=1e-9), (t1, t2, theta)


@pytest.mark.parametrize("lag1, lag2", [(0.4, 0.0), (0.0, 0.7), (0.3, 0.9)])
def test_solve_ab_recovers_the_lags_from_loops_with_delays_of_their_own(lag1, lag2):
    # the -180 deg point of G e^{-lag1 s} and the -90 deg point of G e^{-lag2 s}: a relay
    # loop's input delay (a moving average, the delay of a relay cycling on the sampling)
    t1, t2, theta = 10.0, 2.0, 3.0
    w1 = phase_crossing((1.0, theta + lag1, (t1, t2), ()), -math.pi)
    w2 = phase_crossing((1.0, theta + lag2, (t1, t2), ()), -math.pi / 2)
    got = time_constants(*solve_ab(theta, w1, w2, lag1, lag2))
    assert got == pytest.approx((t1, t2), rel=1e-9)
    # the same frequencies read without the loops' delays give other lags
    assert time_constants(*solve_ab(theta, w1, w2)) != pytest.approx((t1, t2), rel=1e-3)


def test_solve_ab_matches_plain_linear_solve():
    theta, w1, w2 = 2.7, 0.41, 0.12
    t1, t2 = math.tan(theta * w1), math.tan(theta * w2 + math.pi / 2)
    ref = np.linalg.solve([[t1 * w1**2, -w1], [t2 * w2**2, -w2]], [t1, t2])
    assert solve_ab(theta, w1, w2) == pytest.approx(tuple(ref), rel=1e-12)


def test_plant4_paper_inputs():
    a, b = solve_ab(6.1, 0.172, 0.0681)
    assert a == pytest.approx(95.68, abs=0.01)
    assert b == pytest.approx(18.52, abs=0.01)


def perturbed_case2():
    w1, w2 = exact_w(PLANTS[1])
    return solve_ab(0.8 * 3.0, 0.8 * w1, 0.8 * w2)


def test_robustness_case2_b():
    _, b = perturbed_case2()
    assert 13.48 <= b <= 13.50


def test_robustness_case2_a():
    # From exact inputs a = 57.542 (the paper prints 57.47; with its measured theta 3.01 the
    # same perturbation gives 57.378), so compare with the printed value to 0.2 %.
    a, _ = perturbed_case2()
    assert a == pytest.approx(57.47, rel=2e-3)


@pytest.mark.parametrize(
    "args",
    [
        (0.0, 0.4, 0.1),
        (-1.0, 0.4, 0.1),
        (3.0, 0.0, 0.1),
        (3.0, 0.4, -0.1),
        (math.nan, 0.4, 0.1),
        (3.0, math.inf, 0.1),
        (1.0, math.pi, math.pi / 2),  # sin(phi1) = sin(phi2) = 0: b = 0, a undetermined
    ],
)
def test_solve_ab_invalid_or_singular(args):
    assert all(math.isnan(v) for v in solve_ab(*args))


def test_time_constants_order_and_stability():
    assert time_constants(20.0, 12.0) == pytest.approx((10.0, 2.0), rel=1e-15)
    t1, t2 = time_constants(1e-10, 1.0)  # naive (b - sqrt(b^2 - 4a))/2 is 8e-8 off
    assert t2 == pytest.approx(1e-10 / (1.0 - 1e-10), rel=1e-13, abs=0.0)
    assert t1 == pytest.approx(1.0 - 1e-10, rel=1e-15)
    assert time_constants(25.0, 10.0) == (5.0, 5.0)


@pytest.mark.parametrize(
    "a, b", [(11.4, 6.42), (0.0, 1.0), (1.0, 0.0), (-1.0, 3.0), (math.nan, 3.0)]
)
def test_time_constants_invalid(a, b):
    assert all(math.isnan(v) for v in time_constants(a, b))


def test_damped_form():
    t, xi = damped_form(11.4, 6.42)  # the paper's plant 3 model (docs/method.md 10): xi ~ 0.95
    assert t == pytest.approx(3.376389, rel=1e-6)
    assert xi == pytest.approx(0.950719, rel=1e-6)
    assert damped_form(25.0, 10.0) == (5.0, 1.0)
    assert all(math.isnan(v) for v in damped_form(0.0, 1.0))
    assert all(math.isnan(v) for v in damped_form(4.0, -1.0))


def test_critically_damped_plant1_by_hand():
    k, ku, wu = 2.0, 2.534264, 0.387816
    # K*Ku - 1 = 4.068528, sqrt = 2.0170592; gain K/(1 + (Tm wu)^2) = 1/Ku gives Tm,
    # phase pi = theta_c wu + 2 atan(Tm wu) with pi/2 - atan(x) = atan(1/x) gives theta_c.
    tm_ref = 2.0170592 / 0.387816
    theta_c_ref = 2.0 * math.atan(1.0 / 2.0170592) / 0.387816
    tm, theta_c = critically_damped(k, ku, wu)
    assert tm == pytest.approx(tm_ref, rel=1e-7)
    assert theta_c == pytest.approx(theta_c_ref, rel=1e-7)
    assert tm == pytest.approx(5.201073, abs=1e-6)
    assert theta_c == pytest.approx(2.373594, abs=1e-6)


@pytest.mark.parametrize(
    "k, ku, w", [(2.0, 2.534264, 0.387816), (1.0, 7.071899, 0.598512), (0.4, 30.0, 0.05)]
)
def test_critically_damped_model_passes_through_point(k, ku, w):
    tm, theta_c = critically_damped(k, ku, w)
    g = k * np.exp(-1j * w * theta_c) / (1j * w * tm + 1) ** 2
    assert complex(g) == pytest.approx(-1 / ku, rel=1e-12)  # gain 1/Ku, phase -pi
    assert -w * theta_c - 2 * math.atan(w * tm) == pytest.approx(-math.pi, rel=1e-12)


@pytest.mark.parametrize(
    "k, ku, w", [(0.5, 2.0, 0.4), (0.4, 2.0, 0.4), (-2.0, 2.5, 0.4), (2.0, 2.5, 0.0)]
)
def test_critically_damped_invalid(k, ku, w):
    assert all(math.isnan(v) for v in critically_damped(k, ku, w))


def test_ultimate_gain_plant1():
    plant = PLANTS[1]
    w1, _ = exact_w(plant)
    b = 0.1
    # the relay's first harmonic has amplitude 4B/pi
    amplitude = 4 * b / math.pi * abs(response(plant, w1))
    assert ultimate_gain(b, amplitude) == pytest.approx(2.534264, rel=1e-5)
    assert ultimate_gain(1.0, 0.5369) == pytest.approx(4 / (math.pi * 0.5369), rel=1e-15)
    assert math.isnan(ultimate_gain(1.0, 0.0))
    assert math.isnan(ultimate_gain(1.0, math.nan))


@pytest.mark.parametrize("n", [1, 2, 5])
def test_one_point_closed_form_recovers_a_and_b_from_the_ultimate_point(n):
    """K, theta and the exact -180 deg point (w_u, K_u) of an SOPDT plant give its a and b;
    a first-loop delay lag1 moves the point and is accounted for."""
    k, theta, (t1, t2), _ = PLANTS[n]
    for lag1 in (0.0, 0.4):
        plant = (k, theta + lag1, (t1, t2), ())
        wu = phase_crossing(plant, -math.pi)
        ku = 1.0 / abs(response(plant, wu))
        a, b = solve_ab_ultimate(k, theta, wu, ku, lag1)
        assert (a, b) == pytest.approx((t1 * t2, t1 + t2), rel=1e-9)
        a, b = solve_ab_ultimate(-k, theta, wu, ku, lag1)  # reverse acting: |K|
        assert (a, b) == pytest.approx((t1 * t2, t1 + t2), rel=1e-9)


@pytest.mark.parametrize("args", [(2.0, 3.0, 0.0, 2.5), (2.0, 3.0, 0.39, 0.0),
                                  (0.0, 3.0, 0.39, 2.5), (2.0, -1.0, 0.39, 2.5),
                                  (2.0, math.nan, 0.39, 2.5), (2.0, 3.0, math.inf, 2.5)])
def test_one_point_closed_form_refuses_bad_input(args):
    assert all(math.isnan(v) for v in solve_ab_ultimate(*args))
