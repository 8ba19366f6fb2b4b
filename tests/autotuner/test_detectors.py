"""Detectors (steady state, limit cycle, limit-cycle delay) and the relay elements."""

import math

import numpy as np
import pytest

from autotuner.detectors import (
    CY_AMPLITUDE,
    CY_CONVERGED,
    CY_N,
    CY_P_LAST,
    CY_PERIOD,
    CY_T_UP,
    CYCLE_SLOTS,
    LC_DELAY,
    LC_PENDING,
    LC_SLOTS,
    SS_FINAL,
    SS_RATIO,
    STEADY_SLOTS,
    cycle_reset,
    cycle_update,
    lc_delay_reset,
    lc_delay_update,
    steady_reset,
    steady_update,
)
from autotuner.relay import ideal_relay, saturation_relay

H = 0.01


# --- steady state ---------------------------------------------------------------------------


def _run_steady(signal, n, window, y_start, tol):
    """Feed signal(k) for k < n; (first k that reported steady or None, memory)."""
    m = np.zeros(STEADY_SLOTS)
    steady_reset(m)
    for k in range(n):
        if steady_update(m, signal(k), window, y_start, tol) == 1:
            return k, m
    return None, m


def test_steady_on_exponential_approach_extrapolates_the_final_value():
    y_start, y_final, tau, tol = 0.3, 2.0, 2.0, 1e-4
    step = y_final - y_start

    def y(k):
        return y_final - step * math.exp(-k * H / tau)

    k, m = _run_steady(y, 20_000, 100.0, y_start, tol)
    assert k is not None
    # declared on a window boundary, after at least three windows
    assert (k + 1) % 100 == 0 and k + 1 >= 300
    # the geometric extrapolation of the window means is (nearly) exact
    assert m[SS_FINAL] == pytest.approx(y_final, rel=1e-6)
    assert m[SS_RATIO] == pytest.approx(math.exp(-100 * H / tau), rel=1e-9)
    # and it is declared when the change still to come is about the tolerance, not later
    remaining = abs(y_final - y(k))
    assert remaining < tol * step
    assert remaining > 0.05 * tol * step


def test_steady_on_exponential_approach_downwards():
    y_start, y_final, tau = 5.0, 1.0, 0.7
    k, m = _run_steady(
        lambda k: y_final + (y_start - y_final) * math.exp(-k * H / tau),
        20_000, 50.0, y_start, 1e-4,
    )
    assert k is not None
    assert m[SS_FINAL] == pytest.approx(y_final, rel=1e-6)


def test_not_steady_while_ramping():
    k, _ = _run_steady(lambda k: 0.5 * k * H, 20_000, 100.0, 0.0, 1e-4)
    assert k is None


def test_not_steady_while_the_exponential_is_still_far_from_its_end():
    # tau = 50 s: after 40 s a large part of the step is still to come
    k, _ = _run_steady(lambda k: 1.0 - math.exp(-k * H / 50.0), 4000, 100.0, 0.0, 1e-4)
    assert k is None


def test_constant_signal_is_steady_after_three_windows():
    k, m = _run_steady(lambda k: 1.25, 1000, 20.0, 0.0, 1e-4)
    assert k == 59
    assert m[SS_FINAL] == 1.25


# --- limit cycle ----------------------------------------------------------------------------


def _run_cycle(signal, n, eps=0.0, min_cycles=4, period_tol=1e-4, amplitude_tol=1e-3, stop=True):
    """Feed signal(t) at t = k h; (scans fed, number of 'cycle ended' returns, memory)."""
    m = np.zeros(CYCLE_SLOTS)
    cycle_reset(m)
    ended = 0
    for k in range(n):
        ended += cycle_update(m, signal(k * H), k * H, H, eps, min_cycles, period_tol,
                              amplitude_tol)
        if stop and m[CY_CONVERGED] == 1.0:
            return k + 1, ended, m
    return n, ended, m


def test_cycle_reset_marks_no_crossing():
    m = np.full(CYCLE_SLOTS, 7.0)
    cycle_reset(m)
    assert m[CY_T_UP] == -1.0
    assert m[CY_N] == 0.0 and m[CY_CONVERGED] == 0.0


@pytest.mark.parametrize("period, amplitude, phase", [(7.3, 0.8, 0.4), (2.345, 3.0, -1.1)])
def test_sine_period_to_a_small_fraction_of_a_sample_and_amplitude(period, amplitude, phase):
    w = 2.0 * math.pi / period

    def s(t):
        return amplitude * math.sin(w * t + phase)

    n, ended, m = _run_cycle(s, int(20 * period / H))
    assert m[CY_CONVERGED] == 1.0
    assert m[CY_N] >= 4
    assert ended == m[CY_N]
    assert abs(m[CY_PERIOD] - period) < 1e-3 * H
    assert abs(m[CY_P_LAST] - period) < 1e-3 * H
    assert m[CY_AMPLITUDE] == pytest.approx(amplitude, rel=1e-4)
    # converges as soon as min_cycles periods agree: a few cycles, not the whole budget
    assert n * H < 6.5 * period


def test_interpolated_crossing_time_is_accurate():
    # the period is not a multiple of h, so each sample-grid crossing is off by < h;
    # the interpolated crossing time itself is accurate (checked on the last crossing)
    period = 7.3
    w = 2.0 * math.pi / period
    _, _, m = _run_cycle(lambda t: math.sin(w * t + 0.4), int(20 * period / H))
    t_up = m[CY_T_UP]
    k_cross = (2.0 * math.pi - 0.4) / w
    # the true upward crossing times are k_cross + j*period
    j = round((t_up - k_cross) / period)
    assert abs(t_up - (k_cross + j * period)) < 1e-3 * H


def test_growing_sine_does_not_converge():
    period = 3.0
    w = 2.0 * math.pi / period
    sigma = math.log(1.05) / period  # amplitude +5 % per cycle
    n, ended, m = _run_cycle(lambda t: math.exp(sigma * t) * math.sin(w * t), int(30 * period / H))
    assert m[CY_CONVERGED] == 0.0
    assert m[CY_N] >= 25
    assert ended == m[CY_N]
    # the period is still measured correctly
    assert m[CY_P_LAST] == pytest.approx(period, abs=1e-3 * H)


def test_decaying_sine_does_not_converge():
    period = 3.0
    w = 2.0 * math.pi / period
    sigma = -math.log(1.02) / period
    _, _, m = _run_cycle(lambda t: math.exp(sigma * t) * math.sin(w * t), int(30 * period / H))
    assert m[CY_CONVERGED] == 0.0


def _chatter_sine(period, chatter):
    w = 2.0 * math.pi / period

    def s(t):
        k = round(t / H)
        return math.sin(w * t) + chatter * (1.0 if k % 2 == 0 else -1.0)

    return s


def test_hysteresis_rejects_chatter_around_zero():
    period = 4.0
    s = _chatter_sine(period, 0.02)
    n_cycles = 10
    _, ended, m = _run_cycle(s, int(n_cycles * period / H) + 50, eps=0.05, stop=False)
    # one crossing per true cycle: n_cycles crossings, n_cycles - 1 full cycles
    assert m[CY_N] == n_cycles - 1
    assert ended == n_cycles - 1
    assert m[CY_P_LAST] == pytest.approx(period, abs=0.05)


def test_without_hysteresis_chatter_makes_spurious_cycles():
    period = 4.0
    s = _chatter_sine(period, 0.02)
    n_cycles = 10
    _, _, m = _run_cycle(s, int(n_cycles * period / H) + 50, eps=0.0, stop=False)
    assert m[CY_N] > 2 * n_cycles


# --- limit-cycle delay ------------------------------------------------------------------------


def test_lc_delay_is_nan_before_the_first_measurement():
    m = np.zeros(LC_SLOTS)
    lc_delay_reset(m, 0.5)
    assert math.isnan(m[LC_DELAY])
    lc_delay_update(m, 0.6, False, 1, H)
    assert math.isnan(m[LC_DELAY])


def test_lc_delay_from_switch_to_reversal_of_dy():
    # y rises until scan 50 (its peak), falls until scan 90, then rises again
    def y(k):
        if k <= 50:
            return 0.01 * k
        if k <= 90:
            return 0.5 - 0.01 * (k - 50)
        return 0.1 + 0.01 * (k - 90)

    m = np.zeros(LC_SLOTS)
    lc_delay_reset(m, y(0))
    delays = {}
    for k in range(1, 120):
        lc_delay_update(m, y(k), k in (20, 60), k, H)
        delays[k] = m[LC_DELAY]
        if k == 20 or k == 60:
            assert m[LC_PENDING] == 1.0
    # switch at 20 while rising: dy first negative at scan 51 -> delay (51 - 1 - 20) h
    assert math.isnan(delays[50])
    assert delays[51] == pytest.approx(30 * H, rel=1e-12)
    # switch at 60 while falling: dy first positive at scan 91 -> (91 - 1 - 60) h
    assert delays[90] == pytest.approx(30 * H, rel=1e-12)
    assert delays[91] == pytest.approx(30 * H, rel=1e-12)
    assert m[LC_PENDING] == 0.0


def test_lc_delay_measures_each_switch_separately():
    # peak at 40 after a switch at 35 -> 5 h; then a trough at 70 after a switch at 50 -> 20 h
    def y(k):
        if k <= 40:
            return 0.01 * k
        if k <= 70:
            return 0.4 - 0.01 * (k - 40)
        return 0.1 + 0.01 * (k - 70)

    m = np.zeros(LC_SLOTS)
    lc_delay_reset(m, y(0))
    seen = []
    for k in range(1, 100):
        lc_delay_update(m, y(k), k in (35, 50), k, H)
        if not math.isnan(m[LC_DELAY]) and (not seen or seen[-1] != m[LC_DELAY]):
            seen.append(m[LC_DELAY])
    assert seen == pytest.approx([5 * H, 20 * H])


# --- relays ---------------------------------------------------------------------------------


def test_ideal_relay_hysteresis_holds_inside_the_band():
    A, eps = 0.3, 0.1
    out = 0.0
    seq = []
    for s in (0.05, -0.05, -0.099, -0.15, -0.05, 0.05, 0.099, 0.15, 0.05):
        out = ideal_relay(s, out, A, eps)
        seq.append(out)
    assert seq == [A, A, A, -A, -A, -A, -A, A, A]


def test_ideal_relay_band_edges_do_not_switch():
    assert ideal_relay(0.1, -0.3, 0.3, 0.1) == -0.3
    assert ideal_relay(-0.1, 0.3, 0.3, 0.1) == 0.3


@pytest.mark.parametrize(
    "s, expected", [(0.05, 0.3), (0.0, 0.3), (-0.05, -0.3), (0.5, 0.3), (-0.5, -0.3)]
)
def test_ideal_relay_first_call_takes_the_side_of_s(s, expected):
    assert ideal_relay(s, 0.0, 0.3, 0.1) == expected


def test_ideal_relay_without_hysteresis_switches_on_sign():
    assert ideal_relay(1e-12, -1.0, 1.0, 0.0) == 1.0
    assert ideal_relay(-1e-12, 1.0, 1.0, 0.0) == -1.0


@pytest.mark.parametrize(
    "s, expected",
    [(0.0, 0.0), (0.1, 0.2), (-0.1, -0.2), (0.25, 0.5), (-0.25, -0.5), (0.3, 0.5), (-3.0, -0.5)],
)
def test_saturation_relay_slope_and_clipping(s, expected):
    assert saturation_relay(s, 2.0, 0.5) == pytest.approx(expected, rel=1e-15, abs=0.0)
