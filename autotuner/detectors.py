"""Detectors of the experiment, each working on a small float64 memory array.

- steady state: window means of y; the change between windows, extrapolated as a geometric
  series (Aitken), must fall below a tolerance of the step size;
- limit-cycle delay: time from a relay switch until dy/dt reverses;
- limit cycle: zero crossings with hysteresis and linear interpolation in time; period and
  amplitude of each full cycle; convergence when successive cycles agree.
The memories are sub-arrays of the block state (or local arrays in the refinement), so the
same code measures the process and the simulated model.
"""

import numpy as np

from .jit import jit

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
STEADY_SLOTS = 9

# limit-cycle memory slots
CY_PREV = 0  # signal at the previous scan
CY_SIDE = 1  # +1 / -1 side of the hysteresis band, 0 unknown
CY_T_ZERO = 2  # time of the last upward zero crossing [s]
CY_T_UP = 3  # time of the last accepted upward crossing [s], -1 none
CY_N = 4  # full cycles measured
CY_P_LAST = 5  # last two periods [s]
CY_P_PREV = 6
CY_A_LAST = 7  # last two amplitudes (half peak-to-peak)
CY_A_PREV = 8
CY_MAX = 9  # extremes of the running cycle
CY_MIN = 10
CY_CONVERGED = 11
CY_PERIOD = 12  # result: mean of the last two periods
CY_AMPLITUDE = 13  # result: mean of the last two amplitudes
CY_STARTED = 14  # 1 after the first scan
CYCLE_SLOTS = 15

# limit-cycle delay memory slots
LC_Y_PREV = 0  # output at the previous scan
LC_SWITCH = 1  # scan index of the last relay switch
LC_DIRECTION = 2  # +1 / -1: direction of dy at the switch
LC_PENDING = 3  # 1 while waiting for dy to reverse
LC_DELAY = 4  # last measured delay [s], NaN before the first
LC_SLOTS = 5


@jit
def steady_reset(m):
    for i in range(m.shape[0]):
        m[i] = 0.0


@jit
def steady_update(m, y, window, y_start, tol):
    """Feed one sample; returns 1 when y is steady. ``window`` in samples (>= 1).

    The final value estimate is left in m[SS_FINAL]."""
    m[SS_SUM] += y
    m[SS_N] += 1.0
    if m[SS_N] < window:
        return 0
    mean = m[SS_SUM] / m[SS_N]
    m[SS_SUM] = 0.0
    m[SS_N] = 0.0
    m[SS_M0] = m[SS_M1]
    m[SS_M1] = m[SS_M2]
    m[SS_M2] = mean
    m[SS_COUNT] += 1.0
    if m[SS_COUNT] < 3.0:
        return 0
    d1 = m[SS_M1] - m[SS_M0]
    d2 = m[SS_M2] - m[SS_M1]
    remaining = d2
    m[SS_RATIO] = 0.0
    if d1 != 0.0:
        r = d2 / d1
        if 0.0 <= r < 0.95:
            remaining = d2 * r / (1.0 - r)
            m[SS_RATIO] = r
    m[SS_REMAINING] = remaining
    m[SS_FINAL] = mean + remaining
    step = abs(m[SS_FINAL] - y_start)
    if step > 0.0 and abs(d2) + abs(remaining) <= tol * step:
        return 1
    return 0


@jit
def cycle_reset(m):
    for i in range(m.shape[0]):
        m[i] = 0.0
    m[CY_T_UP] = -1.0


@jit
def cycle_update(m, s, t, h, eps, min_cycles, period_tol, amplitude_tol):
    """Feed the signal ``s`` at time ``t`` [s]; returns 1 on the scan a full cycle ends.

    Crossings are upward passes through zero, accepted when s leaves the band [-eps, eps]
    on the positive side; their time is interpolated linearly between samples."""
    ended = 0
    if m[CY_STARTED] == 0.0:
        m[CY_STARTED] = 1.0
        m[CY_PREV] = s
        m[CY_MAX] = s
        m[CY_MIN] = s
        m[CY_SIDE] = 1.0 if s > eps else (-1.0 if s < -eps else 0.0)
        m[CY_T_ZERO] = t
        return 0
    prev = m[CY_PREV]
    if prev <= 0.0 < s:
        m[CY_T_ZERO] = t - h * s / (s - prev)
    if s > m[CY_MAX]:
        m[CY_MAX] = s
    if s < m[CY_MIN]:
        m[CY_MIN] = s
    if s > eps and m[CY_SIDE] < 0.0:
        tc = m[CY_T_ZERO]
        if m[CY_T_UP] >= 0.0:
            m[CY_P_PREV] = m[CY_P_LAST]
            m[CY_A_PREV] = m[CY_A_LAST]
            m[CY_P_LAST] = tc - m[CY_T_UP]
            m[CY_A_LAST] = 0.5 * (m[CY_MAX] - m[CY_MIN])
            m[CY_N] += 1.0
            ended = 1
            if m[CY_N] >= max(min_cycles, 2):
                p1 = m[CY_P_LAST]
                p0 = m[CY_P_PREV]
                a1 = m[CY_A_LAST]
                a0 = m[CY_A_PREV]
                m[CY_PERIOD] = 0.5 * (p0 + p1)
                m[CY_AMPLITUDE] = 0.5 * (a0 + a1)
                if abs(p1 - p0) <= period_tol * p1 and abs(a1 - a0) <= amplitude_tol * a1:
                    m[CY_CONVERGED] = 1.0
        m[CY_T_UP] = tc
        m[CY_MAX] = s
        m[CY_MIN] = s
    if s > eps:
        m[CY_SIDE] = 1.0
    elif s < -eps:
        m[CY_SIDE] = -1.0
    m[CY_PREV] = s
    return ended


@jit
def lc_delay_reset(m, y):
    for i in range(m.shape[0]):
        m[i] = 0.0
    m[LC_Y_PREV] = y
    m[LC_DELAY] = np.nan


@jit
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
