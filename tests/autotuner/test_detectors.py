"""Detectors (steady state, limit cycle, limit-cycle delay, moving average) and the relays."""

import math

import numpy as np
import pytest

from autotuner.detectors import (
    CLEAN_HALF,
    CY_A_HIST,
    CY_A_LAST,
    CY_AMPLITUDE,
    CY_CONVERGED,
    CY_N,
    CY_P_HIST,
    CY_P_LAST,
    CY_PERIOD,
    CY_T_UP,
    CYCLE_SLOTS,
    DELAY_MAX,
    LC_DELAY,
    LC_PENDING,
    LC_SLOTS,
    MA_MAX,
    MA_SLOTS,
    NOISY_HALF,
    SS_FINAL,
    SS_RATIO,
    STEADY_SLOTS,
    cycle_reset,
    cycle_update,
    delayed,
    lc_delay_reset,
    lc_delay_update,
    moving_average,
    moving_average_reset,
    steady_reset,
    steady_update,
)
from autotuner.relay import ideal_relay, saturation_relay

H = 0.01


def _noise(n, sigma, seed):
    """Reproducible white noise of standard deviation sigma."""
    return sigma * np.random.default_rng(seed).standard_normal(n)


# --- steady state ---------------------------------------------------------------------------


def _run_steady(signal, n, window, y_start, tol, noise=0.0):
    """Feed signal(k) for k < n; (first k that reported steady or None, memory)."""
    m = np.zeros(STEADY_SLOTS)
    steady_reset(m)
    for k in range(n):
        if steady_update(m, signal(k), window, y_start, tol, noise) == 1:
            return k, m
    return None, m


def _noise_floor(sigma, window):
    """Change between window means that noise of std sigma explains (3 sigma of the difference
    of two means of ``window`` samples)."""
    return 3.0 * sigma * math.sqrt(2.0 / window)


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


@pytest.mark.parametrize("stop, k_steady", [(1000, 1299), (1050, 1399)])
def test_a_ramp_that_stops_needs_two_unchanged_windows(stop, k_steady):
    # windows of 100 samples; the ramp stops at sample ``stop``. The first window whose mean
    # equals the one before (d2 = 0) still follows a large change (d1): not steady yet; the
    # window after it is.
    k, m = _run_steady(lambda k: 1e-3 * min(k, stop), 5000, 100.0, 0.0, 1e-4)
    assert k == k_steady
    assert m[SS_FINAL] == pytest.approx(1e-3 * stop, rel=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_constant_is_steady_after_three_windows(seed):
    sigma, window = 1e-3, 100.0
    e = _noise(5000, sigma, seed)
    k, m = _run_steady(lambda k: 1.25 + e[k], 5000, window, 0.0, 1e-4, sigma)
    # window-mean changes of the order of the noise count as steady
    assert k == 299
    assert abs(m[SS_FINAL] - 1.25) < 2.0 * _noise_floor(sigma, window)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_exponential_is_not_steady_until_it_has_settled(seed):
    sigma, window, tau = 1e-3, 100.0, 2.0
    e = _noise(100_000, sigma, seed)

    def y(k):
        return 1.0 - math.exp(-k * H / tau) + e[k]

    k, m = _run_steady(y, 100_000, window, 0.0, 1e-4, sigma)
    assert k is not None
    # the noise must not make the early, still large window changes look steady...
    assert k * H > 5.0 * tau
    # ...and it is declared once the change still to come is within what the noise explains
    floor = _noise_floor(sigma, window)
    assert math.exp(-k * H / tau) < floor
    assert abs(m[SS_FINAL] - 1.0) < 2.0 * floor


def _first_predicted(signal, n, window, tol, predict):
    """First k at which steady_update reports the final value known (2), and the memory."""
    m = np.zeros(STEADY_SLOTS)
    steady_reset(m)
    for k in range(n):
        if steady_update(m, signal(k), window, 0.0, tol, 0.0, 1e9, predict) == 2:
            return k, m
    return None, m


@pytest.mark.parametrize("t1, t2", [(2.0, 1.0), (1.5, 1.5), (1.5, 1.5 * (1 - 1e-4)), (3.0, 0.3)])
def test_two_modes_are_extrapolated_long_before_they_settle(t1, t2):
    """A second-order lag's step (two modes, or a double root when the lags are equal): the
    final value is known to 1e-6 of the step while a large share of it is still to come,
    where a single geometric series would wait for the faster mode to die out."""
    if t1 == t2:
        def y(k):
            t = k * H
            return 1.0 - (1.0 + t / t1) * math.exp(-t / t1)
    else:
        def y(k):
            t = k * H
            return 1.0 - (t1 * math.exp(-t / t1) - t2 * math.exp(-t / t2)) / (t1 - t2)
    k, m = _first_predicted(y, 100_000, 20.0, 1e-4, 0.5)
    assert k is not None
    assert m[SS_FINAL] == pytest.approx(1.0, abs=1e-6)
    assert 1.0 - y(k) > 0.01  # more than 1 % of the step still to come
    assert k * H < 3.0 * (t1 + t2)
    k_settled, _ = _run_steady(y, 100_000, 20.0, 0.0, 1e-4)
    assert k_settled is not None and k < 0.6 * k_settled


def test_two_modes_are_not_extrapolated_without_predict():
    def y(k):
        t = k * H
        return 1.0 - (2.0 * math.exp(-t / 2.0) - math.exp(-t))

    k, _ = _first_predicted(y, 20_000, 20.0, 1e-4, 0.0)
    assert k is None


@pytest.mark.parametrize("n, tau", [(8, 5.0), (3, 40.0), (2, 200.0)])
def test_doubling_windows_settle_high_order_and_slow_lags_without_a_ramp_verdict(n, tau):
    """Step responses of 1/(tau s + 1)^n (S-shaped, slow) with a 1 s window that may double:
    steady in the end, never an integrating or unstable signature on the way."""
    from scipy.special import gammainc

    from autotuner.detectors import SS_FLAT, SS_GROW, SS_SCALE

    m = np.zeros(STEADY_SLOTS)
    steady_reset(m)
    worst_flat = worst_grow = 0.0
    for k in range(int(40 * n * tau / H)):
        y = float(gammainc(n, k * H / tau))
        done = steady_update(m, y, 100.0, 0.0, 1e-4, 0.0, 1e6)
        worst_flat = max(worst_flat, m[SS_FLAT])
        worst_grow = max(worst_grow, m[SS_GROW])
        if done:
            break
    assert done == 1
    assert m[SS_FINAL] == pytest.approx(1.0, abs=2e-4)
    assert worst_flat < 2 and worst_grow < 2
    assert m[SS_SCALE] > 1.0  # the window did grow


def test_noisy_ramp_is_not_steady():
    sigma = 1e-3
    e = _noise(20_000, sigma, 3)
    k, _ = _run_steady(lambda k: 0.05 * k * H + e[k], 20_000, 100.0, 0.0, 1e-4, sigma)
    assert k is None


# --- moving average -------------------------------------------------------------------------


def _ma():
    m = np.zeros(MA_SLOTS)
    moving_average_reset(m)
    return m, np.zeros(MA_MAX)


@pytest.mark.parametrize("n", [1, 5, DELAY_MAX])
def test_delayed_gives_the_sample_of_n_scans_before(n):
    ring = np.zeros(DELAY_MAX)
    x = np.random.default_rng(n).standard_normal(4 * n + 3)
    for k, xk in enumerate(x):
        assert delayed(ring, xk, n, k) == (x[k - n] if k >= n else 0.0)


def test_delayed_by_nothing_is_the_sample_itself():
    ring = np.zeros(DELAY_MAX)
    assert delayed(ring, 1.5, 0, 7) == 1.5 and not ring.any()


@pytest.mark.parametrize("n", [2, 7, 64, MA_MAX])
def test_moving_average_is_the_mean_of_the_last_n_samples(n):
    m, ring = _ma()
    x = np.random.default_rng(n).standard_normal(3 * n + 11)  # wraps the ring a few times
    for k, xk in enumerate(x):
        expected = np.mean(x[max(0, k - n + 1):k + 1])  # fewer while filling
        assert moving_average(m, ring, xk, n) == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_moving_average_of_a_ramp_lags_by_half_the_window():
    n = 9
    m, ring = _ma()
    for k in range(100):
        out = moving_average(m, ring, 0.5 * k, n)
        if k >= n - 1:  # delay (n - 1)/2 scans once filled
            assert out == pytest.approx(0.5 * (k - 0.5 * (n - 1)), rel=1e-12)


@pytest.mark.parametrize("n", [0, 1])
def test_moving_average_of_one_sample_passes_the_input(n):
    m, ring = _ma()
    for x in (3.0, -1.5, 7.25):
        assert moving_average(m, ring, x, n) == x
    assert np.all(m == 0.0)


def test_moving_average_reset_forgets_the_past():
    m, ring = _ma()
    for _ in range(10):
        moving_average(m, ring, 100.0, 4)
    moving_average_reset(m)
    assert moving_average(m, ring, 1.0, 4) == 1.0
    assert moving_average(m, ring, 3.0, 4) == 2.0


# --- limit cycle ----------------------------------------------------------------------------


def _run_cycle(signal, n, eps=0.0, min_cycles=4, period_tol=1e-4, amplitude_tol=1e-3, stop=True,
               noise=None, cross=None, noise_std=0.0, cross_noise=0.0):
    """Feed s = signal(t) (+ noise[k]) at t = k h; the crossing signal is s, or cross(s) when
    given (a filter called once per scan). (scans fed, 'cycle ended' returns, memory)."""
    m = np.zeros(CYCLE_SLOTS)
    cycle_reset(m)
    ended = 0
    for k in range(n):
        s = signal(k * H) + (noise[k] if noise is not None else 0.0)
        s_cross = cross(s) if cross is not None else s
        ended += cycle_update(m, s, s_cross, k * H, H, eps, min_cycles, period_tol,
                              amplitude_tol, noise_std, cross_noise)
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


@pytest.mark.parametrize("period", [2.345, 3.217])
def test_first_harmonic_of_each_cycle_is_accurate_when_the_period_is_not_whole_samples(period):
    # a cycle spans floor or ceil(P/h) samples: each cycle of the same sine gives its amplitude
    w = 2.0 * math.pi / period
    _, _, m = _run_cycle(lambda t: math.sin(w * t + 0.3), int(10 * period / H), stop=False)
    amplitudes = m[CY_A_HIST:CY_A_HIST + 8]
    assert m[CY_N] >= 9
    assert np.all(np.abs(amplitudes - 1.0) < 1e-4)


def test_first_cycle_has_no_amplitude_and_convergence_compares_whole_halves():
    # the first full cycle ran before any period was known, so its harmonic is not measured;
    # noise-free the newest CLEAN_HALF cycles are compared with the CLEAN_HALF before, all
    # with amplitudes: at least 2 CLEAN_HALF + 1 cycles even with min_cycles = 2
    period = 4.0
    w = 2.0 * math.pi / period
    m = np.zeros(CYCLE_SLOTS)
    cycle_reset(m)
    seen = []
    for k in range(int(12 * period / H)):
        s = 0.5 * math.sin(w * k * H + 0.2)
        if cycle_update(m, s, s, k * H, H, 0.0, 2, 1e-4, 1e-3, 0.0, 0.0) == 1:
            seen.append((m[CY_N], m[CY_A_LAST], m[CY_CONVERGED]))
    assert seen[0] == (1.0, 0.0, 0.0)
    assert seen[1][0] == 2.0 and seen[1][1] == pytest.approx(0.5, rel=1e-4)
    first = 2 * CLEAN_HALF + 1
    assert [c for c in seen if c[2] == 1.0][0][0] == first
    assert all(c[2] == 0.0 for c in seen[:first - 1])


def test_noise_free_results_are_the_means_of_the_cycles_compared():
    # a slowly stretching period: the cycles differ, the results are the mean of the
    # 2 CLEAN_HALF newest
    def s(t):
        return math.sin(2.0 * math.pi * (t / 3.0 - 0.002 * t * t / 9.0))

    _, _, m = _run_cycle(s, int(40 * 3.0 / H), period_tol=0.1, amplitude_tol=0.1)
    assert m[CY_CONVERGED] == 1.0
    assert m[CY_P_HIST] != m[CY_P_HIST + 1]
    k2 = 2 * CLEAN_HALF
    assert m[CY_PERIOD] == pytest.approx(np.mean(m[CY_P_HIST:CY_P_HIST + k2]), rel=1e-14)
    assert m[CY_AMPLITUDE] == pytest.approx(np.mean(m[CY_A_HIST:CY_A_HIST + k2]), rel=1e-14)
    assert m[CY_P_LAST] == m[CY_P_HIST] and m[CY_A_LAST] == m[CY_A_HIST]


def test_amplitude_is_the_first_harmonic_around_the_mean():
    # a sine on a DC offset: the offset is removed, the first harmonic is the sine's amplitude
    period = 5.0
    w = 2.0 * math.pi / period
    _, _, m = _run_cycle(lambda t: 0.3 + math.sin(w * t), int(20 * period / H))
    assert m[CY_CONVERGED] == 1.0
    assert m[CY_AMPLITUDE] == pytest.approx(1.0, rel=1e-4)
    assert m[CY_PERIOD] == pytest.approx(period, abs=1e-3 * H)


def test_amplitude_of_a_square_wave_is_4_over_pi_times_its_height():
    # the first harmonic of a square wave of height A is 4A/pi, not A (half peak-to-peak)
    period, height = 5.0, 0.7
    w = 2.0 * math.pi / period
    _, _, m = _run_cycle(lambda t: height if math.sin(w * t) >= 0.0 else -height,
                         int(20 * period / H))
    assert m[CY_CONVERGED] == 1.0
    assert m[CY_AMPLITUDE] == pytest.approx(4.0 / math.pi * height, rel=1e-4)
    assert m[CY_PERIOD] == pytest.approx(period, abs=H)


def test_crossings_of_a_filtered_copy_amplitude_of_the_raw_signal():
    # s_cross is a moving average of s: delayed and attenuated, but the crossings are equally
    # spaced, so the period is exact; the amplitude is measured on s itself
    period, amplitude, n_ma = 5.0, 0.4, 51
    w = 2.0 * math.pi / period
    ma, ring = _ma()

    def cross(s):
        return moving_average(ma, ring, s, n_ma)

    _, _, m = _run_cycle(lambda t: amplitude * math.sin(w * t), int(20 * period / H),
                         cross=cross)
    assert m[CY_CONVERGED] == 1.0
    assert m[CY_PERIOD] == pytest.approx(period, abs=1e-3 * H)
    assert m[CY_AMPLITUDE] == pytest.approx(amplitude, rel=1e-4)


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


# noisy cycles: sine of period 5 s, white noise of std 0.05; the crossings are found on a
# moving average of 20 samples with a hysteresis of 3 times its remaining noise (as relay1)
NOISY_PERIOD = 5.0
NOISE_STD = 0.05
NOISY_FILTER = 20


def _run_noisy_cycle(growth, seed, cycles=40, noise_std=NOISE_STD):
    w = 2.0 * math.pi / NOISY_PERIOD
    n = int(cycles * NOISY_PERIOD / H)
    ma, ring = _ma()
    cross_noise = NOISE_STD / math.sqrt(NOISY_FILTER)
    return _run_cycle(
        lambda t: math.exp(growth * t) * math.sin(w * t), n, eps=3.0 * cross_noise,
        noise=_noise(n, NOISE_STD, seed), cross=lambda s: moving_average(ma, ring, s, NOISY_FILTER),
        noise_std=noise_std, cross_noise=cross_noise,
    )


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_noisy_sine_converges_with_the_period_within_a_few_tenths_of_a_percent(seed):
    n, ended, m = _run_noisy_cycle(0.0, seed)
    assert m[CY_CONVERGED] == 1.0
    # with noise NOISY_HALF cycles are compared with the NOISY_HALF before
    assert m[CY_N] >= 2 * NOISY_HALF + 1
    assert ended == m[CY_N]  # no spurious crossings from the noise
    assert m[CY_PERIOD] == pytest.approx(NOISY_PERIOD, rel=3e-3)
    assert m[CY_AMPLITUDE] == pytest.approx(1.0, rel=0.01)
    # the results are the means of the cycles compared
    k2 = 2 * NOISY_HALF
    assert m[CY_PERIOD] == pytest.approx(np.mean(m[CY_P_HIST:CY_P_HIST + k2]), rel=1e-14)
    assert m[CY_AMPLITUDE] == pytest.approx(np.mean(m[CY_A_HIST:CY_A_HIST + k2]), rel=1e-14)
    assert n * H < (k2 + 6) * NOISY_PERIOD


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_growing_noisy_sine_does_not_converge(seed):
    growth = math.log(1.05) / NOISY_PERIOD  # +5 % per cycle
    n, ended, m = _run_noisy_cycle(growth, seed, cycles=30)
    assert m[CY_CONVERGED] == 0.0
    assert m[CY_N] >= 25
    assert m[CY_P_LAST] == pytest.approx(NOISY_PERIOD, rel=0.01)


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


def _cycles(periods, h=0.01, amplitude=1.0):
    """A sine-like signal whose successive cycles last ``periods`` [s]; the detector's
    memory after it (noise-free, min 4 cycles, period_tol 1e-4)."""
    from autotuner.detectors import CYCLE_SLOTS, cycle_reset, cycle_update

    m = np.zeros(CYCLE_SLOTS)
    cycle_reset(m)
    t = 0.0
    k = 0
    for p in periods:
        n = int(round(p / h))
        for i in range(n):
            s = amplitude * math.sin(2.0 * math.pi * i / n)
            cycle_update(m, s, s, k * h, h, 0.0, 4, 1e-4, 1e-3, 0.0, 0.0)
            k += 1
        t += n * h
    return m


@pytest.mark.parametrize("pattern", [(1.0, 1.05, 0.97), (1.0, 1.05, 0.97, 1.02)])
def test_a_repeating_pattern_of_cycles_converges_to_its_mean(pattern):
    from autotuner.detectors import CY_CONVERGED, CY_PERIOD

    m = _cycles(list(pattern) * 4)
    assert m[CY_CONVERGED] == 1.0
    assert m[CY_PERIOD] == pytest.approx(sum(pattern) / len(pattern), rel=2e-3)


def test_cycles_that_keep_drifting_do_not_converge():
    from autotuner.detectors import CY_CONVERGED

    m = _cycles([1.0 * 1.01**i for i in range(20)])
    assert m[CY_CONVERGED] == 0.0


def test_cycles_that_wander_quasi_periodically_converge_on_their_spread():
    from autotuner.detectors import CY_CONVERGED, CY_N, CY_PERIOD

    wander = [1.0 + 0.01 * math.sin(2.0 * math.pi * i / 7.0) for i in range(20)]
    m = _cycles(wander)
    assert m[CY_CONVERGED] == 1.0 and m[CY_N] >= 13
    assert m[CY_PERIOD] == pytest.approx(1.0, abs=0.005)


@pytest.mark.parametrize("t1, t2", [(2.0, 1.0), (1.5, 1.5 * (1 - 1e-4)), (3.0, 0.3)])
def test_an_s_shaped_onset_keeps_the_window_for_the_two_mode_extrapolation(t1, t2):
    """A second-order lag's step seen through windows of a fifteenth of its residence time:
    the accelerating onset (successive changes growing) does not double the window, so the
    two-mode extrapolation has its five windows early and the final value is known to 1e-6
    about when half the step has come (a doubled window needs five windows of the new
    length first: 2.2 residence times)."""
    from autotuner.detectors import SS_SCALE

    def y(k):
        t = k * H
        return 1.0 - (t1 * math.exp(-t / t1) - t2 * math.exp(-t / t2)) / (t1 - t2)

    window = (t1 + t2) / 15.0 / H
    k, m = _first_predicted(y, 100_000, window, 1e-4, 0.5)
    assert k is not None and m[SS_SCALE] == 1.0
    assert m[SS_FINAL] == pytest.approx(1.0, abs=1e-6)
    assert k * H < 1.2 * (t1 + t2)


def test_a_lag_the_geometric_extrapolation_follows_keeps_its_window():
    """A first-order lag of fifteen windows (ratio 0.936 per window): the geometric
    extrapolation follows it, so it is predicted at the window length asked for, right after
    half of the step has come."""
    from autotuner.detectors import SS_SCALE

    tau = 3.0
    k, m = _first_predicted(lambda k: 1.0 - math.exp(-k * H / tau), 100_000,
                            tau / 15.0 / H, 1e-4, 0.5)
    assert k is not None and m[SS_SCALE] == 1.0
    assert m[SS_FINAL] == pytest.approx(1.0, abs=1e-6)
    assert 0.5 <= 1.0 - math.exp(-k * H / tau) < 0.6


def test_a_response_neither_extrapolation_follows_still_doubles_the_window():
    """A lead with a pair of lags that is barely complex, (4.207 s + 1) / (8.146 s^2 + 5.708 s
    + 1): the step overshoots by 2 % and peaks after 120 s, where successive window means
    agree as they would at steady state. Through windows of 0.105 s neither extrapolation
    follows it (no pair of real decaying modes, and the geometric final values drift), so
    the window doubles until the two-mode one does: the final value is predicted, and the
    peak is never taken for it."""
    import scipy.signal

    from autotuner.detectors import SS_SCALE

    _, ys = scipy.signal.step(([4.207, 1.0], [8.146, 5.708, 1.0]), T=np.arange(200_000) * H)
    m = np.zeros(STEADY_SLOTS)
    steady_reset(m)
    verdict = next(r for r in (steady_update(m, float(v), 10.55, 0.0, 1e-4, 0.0, 1e9, 0.5)
                               for v in ys) if r != 0)  # the pretest's first verdict
    assert ys.max() > 1.02
    assert verdict == 2 and m[SS_SCALE] > 1.0
    assert m[SS_FINAL] == pytest.approx(1.0, abs=1e-6)
