"""Detectors of the experiment, each working on a small float64 memory array.

- steady state: window means of y; the change between windows, extrapolated as a geometric
  series (Aitken), must fall below a tolerance of the step size;
- limit-cycle delay: time from a relay switch until dy/dt reverses;
- limit cycle: zero crossings with hysteresis and linear interpolation in time; period and
  first-harmonic amplitude of each full cycle; convergence when successive cycles agree;
- moving average: the filter that makes crossings of a noisy signal usable.
The memories are sub-arrays of the block state (or local arrays in the refinement), so the
same code measures the process and the simulated model.
"""

import math

import numpy as np

from .jit import inline, jit

# steady-state memory slots
SS_SUM = 0  # sum of y in the current window
SS_N = 1  # samples in the current window
SS_COUNT = 2  # completed windows
SS_M0 = 3  # window means, oldest to newest
SS_M1 = 4
SS_M2 = 5
SS_FINAL = 6  # extrapolated final value
SS_REMAINING = 7  # extrapolated change still to come
SS_RATIO = 8  # ratio of successive window changes (geometric decay per window)
SS_RAMP = 9  # successive windows whose change neither shrank nor grew (a ramp)
SS_SCALE = 10  # window length in use / the window asked for (doubles while no slowing shows)
SS_R_LAST = 11  # ratio of window changes at the last doubling (0: none yet)
SS_FLAT = 12  # successive doublings whose slowing did not grow (no time constant in sight)
SS_GROW = 13  # successive windows whose change grew by more than GROWTH (unstable)
SS_FINAL_LAST = 14  # the final value extrapolated at the window before (NaN: none)
SS_PEAK = 15  # largest |window mean - y_start| so far
SS_MB1 = 16  # the two window means before SS_M0, newer first (the two-mode extrapolation)
SS_MB2 = 17
SS_FINAL2_LAST = 18  # the two-mode final value extrapolated at the window before (NaN: none)
STEADY_SLOTS = 19
PREDICT_AGREEMENT = 0.1
"""An extrapolated final value counts when two successive ones agree to this share of tol:
the value the change would still make settles an order of magnitude inside it."""
DECAY_RATIO_MAX = 0.95
"""Largest ratio of successive window changes that is extrapolated as a decay (one mode's,
or the slower of two)."""

SLOW_RATIO = 0.9
"""Ratio of successive window changes above which no slowing shows: the window doubles."""
GROWTH = 1.02
"""Ratio of successive window changes that means the response accelerates."""
FLAT_RATIO = 0.95
"""A doubling counts as flat (an integrating process's ramp) only with its ratio of window
changes at least this: a ramp's tends to 1, while the rise of a slow underdamped process can
keep a ratio near 0.92 over several doublings before it slows."""
GROW_POWER = 1.5
"""An unstable process's ratio of successive window changes, r = e^(lambda w), squares when
the window doubles; GROW counts a doubling whose ratio is at least r_last^GROW_POWER."""
TWO_MODE_CONDITION = 1e-6
"""The two-mode extrapolation is tried only while its 2x2 system's determinant is above
this share of the squared window change: below, one mode is left and it is the geometric
series (or ill-posed)."""
DOUBLE_ROOT = 1e-3
"""A discriminant of the two modes' ratios down to -this share of p^2 is a double root (two
equal lags) that rounding moved; below, the ratios are complex (an oscillation)."""
RATIO_RESOLUTION = 1e-6
"""Differences of window-change ratios below this are rounding, not slowing."""

# limit-cycle memory slots
CY_PREV = 0  # crossing signal at the previous scan
CY_SIDE = 1  # +1 / -1 side of the hysteresis band, 0 unknown
CY_T_ZERO = 2  # time of the last upward zero crossing [s]
CY_T_UP = 3  # time of the last accepted upward crossing [s], -1 none
CY_N = 4  # full cycles measured
CY_P_LAST = 5  # period of the last cycle [s]
CY_A_LAST = 6  # first-harmonic amplitude of the last cycle (0 for the first cycle)
CY_CONVERGED = 7
CY_PERIOD = 8  # result: mean period of the settled cycles [s]
CY_AMPLITUDE = 9  # result: mean first-harmonic amplitude of the settled cycles
CY_STARTED = 10  # 1 after the first scan
CY_H_RE = 11  # sums of the running cycle: s e^{-i phi}, e^{-i phi}, s, count
CY_H_IM = 12
CY_E_RE = 13
CY_E_IM = 14
CY_SUM = 15
CY_COUNT = 16
CY_PH_RE = 17  # phasor e^{-i phi} of the running cycle and its rotation per scan
CY_PH_IM = 18
CY_ROT_RE = 19
CY_ROT_IM = 20
CY_HISTORY = 12  # cycles kept
CLEAN_HALF = 2  # noise-free: the newest 2 cycles against the 2 before (a sampled loop may
# alternate between two slightly different cycles)
PATTERN_HALF = 4  # noise-free, also 3 and 4 against as many before: a sampled loop may
# repeat a pattern of three or four slightly different cycles (one scan apart)
NOISY_HALF = 6  # with noise: the newest 6 cycles are compared with the 6 before
PATTERN_MIN_SCANS = 16.0  # patterns and wandering count as settled only for cycles this many
# scans long: a coarser loop's cycles say too little to settle on
QUANTUM = 1.01  # period difference, in scans, that a sampled relay loop may keep
CY_P_HIST = 21  # periods of the last CY_HISTORY cycles, newest first
CY_A_HIST = CY_P_HIST + CY_HISTORY  # their amplitudes
CYCLE_SLOTS = CY_A_HIST + CY_HISTORY

# moving-average memory slots (the samples live in a separate ring array)
MA_SUM = 0
MA_HEAD = 1
MA_FILLED = 2
MA_SLOTS = 3
MA_MAX = 512  # longest moving average, samples
DELAY_MAX = 16  # longest delay line, samples

# limit-cycle delay memory slots
LC_Y_PREV = 0  # output at the previous scan
LC_SWITCH = 1  # scan index of the last relay switch
LC_DIRECTION = 2  # +1 / -1: direction of dy at the switch
LC_PENDING = 3  # 1 while waiting for dy to reverse
LC_DELAY = 4  # last measured delay [s], NaN before the first
LC_SLOTS = 5


@inline
def steady_reset(m):
    for i in range(m.shape[0]):
        m[i] = 0.0
    m[SS_FINAL_LAST] = np.nan
    m[SS_FINAL2_LAST] = np.nan


@inline
def _two_mode_final(m):
    """Final value of the newest window mean continued as two decaying real modes (each
    window change d the sum of two geometric series, d_k = p d_(k-1) + q d_(k-2), fitted to
    the last five window means: a second-order lag's step response exactly). Returns
    (final, slower ratio per window), or (NaN, 0) when the changes fit no such pair."""
    d1 = m[SS_MB1] - m[SS_MB2]
    d2 = m[SS_M0] - m[SS_MB1]
    d3 = m[SS_M1] - m[SS_M0]
    d4 = m[SS_M2] - m[SS_M1]
    det = d2 * d2 - d1 * d3
    if not abs(det) > TWO_MODE_CONDITION * d2 * d2:
        return np.nan, 0.0
    p = (d3 * d2 - d1 * d4) / det
    q = (d2 * d4 - d3 * d3) / det
    disc = p * p + 4.0 * q
    if disc < -DOUBLE_ROOT * p * p:
        return np.nan, 0.0
    root = math.sqrt(max(disc, 0.0))  # two equal lags: a double root, rounded either way
    slow = 0.5 * (p + root)
    fast = 0.5 * (p - root)
    if fast < 0.0 or slow >= DECAY_RATIO_MAX:
        return np.nan, 0.0
    # the sum of all later changes: S = p (d4 + S) + q (d3 + d4 + S)
    rest = (p * d4 + q * (d3 + d4)) / (1.0 - p - q)
    return m[SS_M2] + rest, slow


@inline
def _final_known(final, final_last, remaining, y_start, predict, tol, floor):
    """An extrapolated final value counts: at most ``predict`` of the step still to come
    (``remaining``, from the newest window mean), and the extrapolation of the window before
    within PREDICT_AGREEMENT tol of the step (or the noise floor of a window change)."""
    step = abs(final - y_start)
    if not abs(remaining) <= predict * step:
        return False
    return abs(final - final_last) <= max(PREDICT_AGREEMENT * tol * step, floor)


@inline
def _double_window(m, r, extreme):
    """No slowing shows over the window (ratio r of successive changes >= SLOW_RATIO): look
    over twice the window. Against the ratio at the last doubling: a lag slows twice as much
    over twice the window, while an integrating process's ratio tends to 1 (m[SS_FLAT]
    counts such doublings in a row, at FLAT_RATIO or above); a change that grows by more
    than GROWTH, and over twice the window by at least the power GROW_POWER of the last
    ratio, while pv is further from
    its start than ever (``extreme``), is an unstable process's (m[SS_GROW]): an exponential's
    ratio squares when the window doubles, while the onset of a stable high-order response (a
    power of t) keeps about the same ratio and an underdamped one swings back."""
    last = m[SS_R_LAST]
    flat = r >= FLAT_RATIO and abs(1.0 - r) <= abs(1.0 - last) + RATIO_RESOLUTION
    if last > 0.0 and r <= GROWTH and flat:
        m[SS_FLAT] += 1.0
    else:
        m[SS_FLAT] = 0.0
    if extreme and last > 0.0 and r > GROWTH and math.log(r) >= GROW_POWER * math.log(last):
        m[SS_GROW] += 1.0
    else:
        m[SS_GROW] = 0.0
    m[SS_R_LAST] = r
    m[SS_SCALE] *= 2.0
    m[SS_COUNT] = 0.0  # three windows of the new length before the next verdict
    m[SS_FINAL_LAST] = np.nan
    m[SS_FINAL2_LAST] = np.nan


@inline
def mean_change_floor(noise, n):
    """3 standard deviations of the difference of two n-sample means of white noise of
    standard deviation ``noise``: a change between them that the noise explains."""
    return 3.0 * noise * np.sqrt(2.0 / n)


@inline
def steady_update(m, y, window, y_start, tol, noise, max_window=0.0, predict=0.0, lsb=0.0):
    """Feed one sample; returns 1 when y is steady. ``window`` in samples (>= 1); ``noise`` is
    the standard deviation of y's noise (0 when noise-free): changes between window means
    that it explains count as steady, only changes well above it are extrapolated, and with
    noise two successive window changes must be small. ``lsb`` > 0 is y's quantization step:
    the mean of a slowly moving quantized y is off by up to half a step, the same for every
    sample of a window, so two window means can differ by a step of rounding; their ratio
    tells no acceleration (ramp, growth) or absence of slowing (a doubling of the window)
    unless the changes exceed that step (ten of them for a ratio). Steady still takes the
    changes themselves: a slow tail that moves less than a step per window is still moving.

    A response much slower than the window (successive changes shrink by less than
    SLOW_RATIO, or grow) doubles the window, up to ``max_window`` samples (0: never), so a lag
    far longer than the window is still seen to slow down (see _double_window for what the
    doublings tell of an integrating or unstable process); with ``predict``, only once
    neither extrapolation below follows it. The final value estimate is left
    in m[SS_FINAL].

    ``predict`` > 0 (a share of the step) also counts as steady a response whose final value
    is known before it gets there: the geometric extrapolations of two successive windows
    agree to PREDICT_AGREEMENT tol (of the step) while the change still to come is at most
    ``predict``; the return value is then 2. Noise-free, the same holds for the final value
    of two decaying modes fitted to the last five window means (_two_mode_final), whose
    series ends a second-order lag's step as early as one mode's ends a first-order lag's."""
    if m[SS_SCALE] < 1.0:
        m[SS_SCALE] = 1.0
    n_window = window * m[SS_SCALE]
    m[SS_SUM] += y
    m[SS_N] += 1.0
    if m[SS_N] < n_window:
        return 0
    mean = m[SS_SUM] / m[SS_N]
    m[SS_SUM] = 0.0
    m[SS_N] = 0.0
    m[SS_MB2] = m[SS_MB1]
    m[SS_MB1] = m[SS_M0]
    m[SS_M0] = m[SS_M1]
    m[SS_M1] = m[SS_M2]
    m[SS_M2] = mean
    extreme = abs(mean - y_start) > m[SS_PEAK]  # (pv further from its start than ever)
    m[SS_PEAK] = max(m[SS_PEAK], abs(mean - y_start))
    m[SS_COUNT] += 1.0
    if m[SS_COUNT] < 3.0:
        return 0
    d1 = m[SS_M1] - m[SS_M0]
    d2 = m[SS_M2] - m[SS_M1]
    noise_floor = mean_change_floor(noise, n_window)
    shape_floor = max(noise_floor, lsb)  # (the changes whose ratio tells a shape)
    # a ramp's changes stay the same; an S-shaped onset's grow (by more than GROWTH, or the
    # noise of a change) until its inflection, and it is no ramp however long that takes
    ramp = d1 * d2 > 0.0 and abs(d2) >= 0.99 * abs(d1) and abs(d2) > shape_floor
    ramp = ramp and abs(d2) <= GROWTH * abs(d1) + shape_floor
    m[SS_RAMP] = m[SS_RAMP] + 1.0 if ramp else 0.0
    remaining = d2
    m[SS_RATIO] = 0.0
    final_last = m[SS_FINAL_LAST]
    m[SS_FINAL_LAST] = np.nan
    if d1 != 0.0 and abs(d1) > 10.0 * noise_floor:
        r = d2 / d1
        if 0.0 <= r < DECAY_RATIO_MAX:
            remaining = d2 * r / (1.0 - r)
            m[SS_RATIO] = r
            m[SS_FINAL_LAST] = mean + remaining
    m[SS_REMAINING] = remaining
    m[SS_FINAL] = mean + remaining
    step = abs(m[SS_FINAL] - y_start)
    if predict > 0.0 and m[SS_RATIO] > 0.0:
        if _final_known(m[SS_FINAL], final_last, remaining, y_start, predict, tol,
                        noise_floor):
            return 2
    if predict > 0.0 and m[SS_COUNT] >= 5.0 and noise == 0.0:
        final2, slow = _two_mode_final(m)
        final2_last = m[SS_FINAL2_LAST]
        m[SS_FINAL2_LAST] = final2
        if _final_known(final2, final2_last, final2 - mean, y_start, predict, tol, 0.0):
            m[SS_FINAL] = final2
            m[SS_REMAINING] = final2 - mean
            m[SS_RATIO] = slow
            return 2
    settled = abs(d2) + abs(remaining) <= max(tol * step, noise_floor)
    if step > 0.0 and settled and abs(d1) <= max(tol * step, 2.0 * noise_floor) + abs(remaining):
        return 1
    if abs(d1) > 10.0 * shape_floor and d1 * d2 > 0.0:
        r = d2 / d1
        # predicting, the window doubles only when neither extrapolation follows the
        # response: five windows with no pair of decaying modes in them, and no geometric
        # final value that agrees with the window before's (an S-shaped onset accelerates
        # before its two modes show, a first-order lag's series is exact at any window)
        geometric = final_last - m[SS_FINAL_LAST]  # NaN unless both windows extrapolated
        follows = abs(geometric) <= PREDICT_AGREEMENT * tol * step or math.isfinite(
            m[SS_FINAL2_LAST])
        blind = m[SS_COUNT] >= 5.0 and not follows
        if r >= SLOW_RATIO and (predict == 0.0 or blind) and 2.0 * n_window <= max_window:
            _double_window(m, r, extreme)
    return 0


@inline
def cycle_reset(m):
    for i in range(m.shape[0]):
        m[i] = 0.0
    m[CY_T_UP] = -1.0


@inline
def _start_cycle(m, h):
    """New cycle: clear the harmonic sums, phasor at 1, rotation by the last period."""
    m[CY_H_RE] = m[CY_H_IM] = m[CY_E_RE] = m[CY_E_IM] = m[CY_SUM] = m[CY_COUNT] = 0.0
    m[CY_PH_RE] = 1.0
    m[CY_PH_IM] = 0.0
    if m[CY_P_LAST] > 0.0:
        step = 2.0 * np.pi * h / m[CY_P_LAST]
        m[CY_ROT_RE] = np.cos(step)
        m[CY_ROT_IM] = -np.sin(step)


@inline
def _harmonic_amplitude(m, period_scans):
    """First-harmonic amplitude of the finished cycle (mean removed), normalised by the
    cycle's own length in scans (not its whole-sample count); 0 without a period."""
    n = m[CY_COUNT]
    if m[CY_ROT_RE] == 0.0 and m[CY_ROT_IM] == 0.0 or n < 4.0:
        return 0.0
    mean = m[CY_SUM] / n
    re = m[CY_H_RE] - mean * m[CY_E_RE]
    im = m[CY_H_IM] - mean * m[CY_E_IM]
    return 2.0 * np.sqrt(re * re + im * im) / period_scans


@inline
def _half_stats(m, base, start, k):
    """Mean and variance of k history entries from index start."""
    mean = 0.0
    for i in range(k):
        mean += m[base + start + i]
    mean /= k
    var = 0.0
    for i in range(k):
        d = m[base + start + i] - mean
        var += d * d
    return mean, var / max(k - 1, 1)


@inline
def _settled(m, k, h, period_tol, amplitude_tol, noise, cross_noise, spread):
    """Means of the newest k cycles against the k before: agree within the tolerances,
    widened by the noise (the predicted crossing jitter, or with noise or ``spread`` the
    spread the cycles show, whichever is larger). Writes the results."""
    p_new, vp_new = _half_stats(m, CY_P_HIST, 0, k)
    p_old, vp_old = _half_stats(m, CY_P_HIST, k, k)
    a_new, va_new = _half_stats(m, CY_A_HIST, 0, k)
    a_old, va_old = _half_stats(m, CY_A_HIST, k, k)
    m[CY_PERIOD] = 0.5 * (p_new + p_old)
    m[CY_AMPLITUDE] = 0.5 * (a_new + a_old)
    if not (a_new > 0.0 and a_old > 0.0):
        return 0
    # crossing-time jitter: noise / slope at the crossing (2 pi A / P); per period x sqrt 2
    jitter = np.sqrt(2.0) * cross_noise * p_new / (2.0 * np.pi * a_new)
    p_spread = jitter * np.sqrt(2.0 / k)
    # first harmonic of white noise over n = P/h samples: std noise * sqrt(2/n)
    a_spread = max(noise, cross_noise) * np.sqrt(2.0 * h / p_new) * np.sqrt(2.0 / k)
    if noise > 0.0 or spread:
        p_spread = max(p_spread, np.sqrt((vp_new + vp_old) / k))
        a_spread = max(a_spread, np.sqrt((va_new + va_old) / k))
    # a sampled loop may settle into a pattern of periods one scan apart: allow h
    p_ok = abs(p_new - p_old) <= max(period_tol * p_new, QUANTUM * h) + 3.0 * p_spread
    a_ok = abs(a_new - a_old) <= amplitude_tol * a_new + 3.0 * a_spread
    return 1 if p_ok and a_ok else 0


@jit
def _accept_crossing(m, h, min_cycles, period_tol, amplitude_tol, noise, cross_noise):
    """An accepted upward crossing (once per cycle): close the running cycle (period,
    first-harmonic amplitude, history, convergence) and start the next; returns 1 when a
    full cycle ended. ``m`` is a plain array view (``m[:]``), so one compiled kernel serves
    the block's record field and the refinement's local array."""
    ended = 0
    tc = m[CY_T_ZERO]
    if m[CY_T_UP] >= 0.0:
        for i in range(CY_HISTORY - 1, 0, -1):
            m[CY_P_HIST + i] = m[CY_P_HIST + i - 1]
            m[CY_A_HIST + i] = m[CY_A_HIST + i - 1]
        m[CY_A_LAST] = _harmonic_amplitude(m, (tc - m[CY_T_UP]) / h)
        m[CY_P_LAST] = tc - m[CY_T_UP]
        m[CY_P_HIST] = m[CY_P_LAST]
        m[CY_A_HIST] = m[CY_A_LAST]
        m[CY_N] += 1.0
        ended = 1
        k = CLEAN_HALF if noise == 0.0 else NOISY_HALF
        resolved = noise == 0.0 and m[CY_P_LAST] >= PATTERN_MIN_SCANS * h
        longest = PATTERN_HALF if resolved else k
        while k <= longest and m[CY_CONVERGED] == 0.0 and m[CY_N] >= max(min_cycles, 2 * k + 1):
            m[CY_CONVERGED] = _settled(m, k, h, period_tol, amplitude_tol, noise, cross_noise,
                                       False)
            k += 1
        if m[CY_CONVERGED] == 0.0 and resolved and m[CY_N] >= 2 * NOISY_HALF + 1:
            # no short pattern: a sampled loop's cycles may wander quasi-periodically; their
            # spread then stands for noise
            m[CY_CONVERGED] = _settled(m, NOISY_HALF, h, period_tol, amplitude_tol, noise,
                                       cross_noise, True)
    m[CY_T_UP] = tc
    _start_cycle(m, h)
    return ended


@inline
def cycle_update(
    m, s, s_cross, t, h, eps, min_cycles, period_tol, amplitude_tol, noise, cross_noise
):
    """Feed one scan; returns 1 on the scan a full cycle ends.

    ``s`` is the relay's input signal, ``s_cross`` the same signal for the crossing detector
    (filtered when noisy; a constant filter delay does not change periods). Crossings are
    upward passes of s_cross through zero, accepted when it leaves the band [-eps, eps] on
    the positive side; their time is interpolated linearly between samples. The amplitude of
    a cycle is the first harmonic of s. ``noise`` and ``cross_noise`` are the standard deviations
    of the noise on s and on s_cross (0 when noise-free): with noise the convergence tolerances
    widen by what it explains and more cycles are averaged.
    Converged when the mean of the newest k cycles agrees with the k before (k = CLEAN_HALF
    noise-free, or up to PATTERN_HALF for a repeating pattern of cycles; NOISY_HALF with
    noise, and noise-free after 2 NOISY_HALF + 1 cycles with the spread of the cycles for the
    noise: a sampled loop's cycles may wander quasi-periodically; patterns and wandering only
    for cycles of PATTERN_MIN_SCANS scans or more) after at least min_cycles;
    the results are their means. (One exit only: an inlined kernel with several returns
    keeps numba's reference counting of its array argument inside the caller's loop.)"""
    ended = 0
    if m[CY_STARTED] == 0.0:
        m[CY_STARTED] = 1.0
        m[CY_PREV] = s_cross
        m[CY_SIDE] = 1.0 if s_cross > eps else (-1.0 if s_cross < -eps else 0.0)
        m[CY_T_ZERO] = t
        _start_cycle(m, h)
    else:
        prev = m[CY_PREV]
        if prev <= 0.0 < s_cross:
            m[CY_T_ZERO] = t - h * s_cross / (s_cross - prev)
        if s_cross > eps and m[CY_SIDE] < 0.0:
            ended = _accept_crossing(
                m[:], h, min_cycles, period_tol, amplitude_tol, noise, cross_noise
            )
        # harmonic sums of the running cycle
        pr, pi = m[CY_PH_RE], m[CY_PH_IM]
        m[CY_H_RE] += s * pr
        m[CY_H_IM] += s * pi
        m[CY_E_RE] += pr
        m[CY_E_IM] += pi
        m[CY_SUM] += s
        m[CY_COUNT] += 1.0
        m[CY_PH_RE] = pr * m[CY_ROT_RE] - pi * m[CY_ROT_IM]
        m[CY_PH_IM] = pr * m[CY_ROT_IM] + pi * m[CY_ROT_RE]
        if s_cross > eps:
            m[CY_SIDE] = 1.0
        elif s_cross < -eps:
            m[CY_SIDE] = -1.0
        m[CY_PREV] = s_cross
    return ended


@inline
def lc_delay_reset(m, y):
    for i in range(m.shape[0]):
        m[i] = 0.0
    m[LC_Y_PREV] = y
    m[LC_DELAY] = np.nan


@inline
def lc_delay_update(m, y, switched, k, h):
    """Feed the output y of scan k; ``switched`` is true on the scan the relay switched.

    The delay is (k - 1 - k_switch) * h for the first scan k at which dy has reversed."""
    dy = y - m[LC_Y_PREV]
    if switched:
        m[LC_SWITCH] = k
        m[LC_DIRECTION] = 1.0 if dy > 0.0 else -1.0
        m[LC_PENDING] = 1.0
    elif m[LC_PENDING] == 1.0 and dy * m[LC_DIRECTION] < 0.0:
        m[LC_DELAY] = (k - 1 - m[LC_SWITCH]) * h
        m[LC_PENDING] = 0.0
    m[LC_Y_PREV] = y


@inline
def moving_average_reset(m):
    for i in range(m.shape[0]):
        m[i] = 0.0


@inline
def delayed(ring, x, n, k):
    """x of n scans before scan k (0 for the first n scans after the ring was zeroed; n = 0:
    x itself); ``ring`` holds at least n samples."""
    if n <= 0:
        return x
    i = k % n
    out = ring[i]
    ring[i] = x
    return out


@inline
def moving_average(m, ring, x, n):
    """Mean of the last n samples (n <= ring size; fewer while filling). Delay (n-1)/2 scans.
    (One exit: see cycle_update.)"""
    mean = x
    if n > 1:
        head = np.uint64(m[MA_HEAD])  # unsigned: numba adds no wraparound check to ring[head]
        filled = int(m[MA_FILLED])
        if filled == n:
            m[MA_SUM] -= ring[head]
        else:
            filled += 1
            m[MA_FILLED] = filled
        ring[head] = x
        m[MA_SUM] += x
        following = m[MA_HEAD] + 1.0
        m[MA_HEAD] = 0.0 if following == n else following
        mean = m[MA_SUM] / filled
    return mean
