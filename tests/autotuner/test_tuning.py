"""PID tuning rules: hand-checked values and frequency-response identities."""

import math

import numpy as np
import pytest

from autotuner.tuning import (
    RULE_NAMES,
    RULE_SIMC,
    RULE_ZN,
    simc_pid,
    tune,
    ziegler_nichols_pid,
)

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
    assert ziegler_nichols_pid(2.534264, 16.20145) == pytest.approx(
        (1.5205584, 8.100725, 2.02518125), rel=1e-14
    )
    for args in [(0.0, 16.0), (2.5, 0.0), (2.5, -1.0), (math.nan, 16.0), (2.5, math.inf)]:
        assert all(math.isnan(v) for v in ziegler_nichols_pid(*args))


def test_tune_dispatch():
    assert RULE_NAMES[RULE_SIMC] == "simc" and RULE_NAMES[RULE_ZN] == "zn"
    model = (2.0, 3.0, 20.0, 12.0, 3.0)
    cycle = (2.534264, 16.20145)
    assert tune(RULE_SIMC, *model, *cycle) == pytest.approx((1.0, 12.0, 20.0 / 12.0), rel=1e-14)
    assert tune(RULE_ZN, *model, *cycle) == pytest.approx((1.5205584, 8.100725, 2.02518125))
    for rule in (-1, 2, 99):
        assert all(math.isnan(v) for v in tune(rule, *model, *cycle))
