"""Conditioning of the measurement before the phases' detectors: single-scan outliers, a
linear drift and the resolution (LSB) of a quantized pv (``conditioned`` runs them on every
scan of the test).

A scan whose pv jumps from the last accepted pv by more than the threshold is suspect. If the
next scan is back within half the threshold of the pv before the jump, the suspect was a
spike (a single-scan outlier of the measurement, not the process): the filter is armed, and
from then on a suspect scan is replaced by the last accepted pv. A jump that stays is the
process's: it is taken from the next scan on (armed, one scan late). Until a spike has been
seen, nothing is replaced, so a process without spikes is measured as before.

The threshold [pv units] is SPIKE_SHARE of the pretest step |K B|, SPIKE_NOISE times the
noise or SPIKE_RISE times the largest change between accepted scans, whichever is largest;
in the pretest, before K is known, SPIKE_SHARE of the response so far |pv - y0| instead of
the step. In the freeze the output is held and pv should be
still: a suspect scan there (SPIKE_NOISE times the spread of the freeze's pv differences so
far, after FREEZE_SCANS of them, wider while they are few) is always replaced, so a spike
biases neither y0 nor the noise estimate.
"""

import math

from .enums import ErrorId, Phase
from .jit import inline

OL_STARTED = 0  # 1 after the first scan of the test
OL_PREV = 1  # last accepted pv [pv units]
OL_SUSPECT = 2  # 1: the last scan jumped by more than the threshold
OL_ARMED = 3  # 1: a spike has been seen, suspect scans are replaced
OL_COUNT = 4  # spikes seen
OL_RISE = 5  # largest change between accepted scans [pv units]
OUTLIER_SLOTS = 6

SPIKE_SHARE = 0.5
"""A jump of this share of the pretest step |K B| in one scan is suspect ..."""
SPIKE_NOISE = 8.0
"""... or of this many noise standard deviations, ..."""
SPIKE_RISE = 3.0
"""... or of this many times the largest change between accepted scans (a relay loop scanned
coarsely moves pv by much of |K B| in a scan: that is the process, not a spike), whichever
is largest."""
FREEZE_SCANS = 3
"""Differences of the freeze's pv before their spread is used ..."""
FREEZE_CONFIDENT = 30.0
"""... widened by sqrt(FREEZE_CONFIDENT / n) below this many."""
ROUNDING = 1e-9
"""Jumps below this (relative to |pv|: pv's unit is the user's, from m^3/s to Pa) are rounding,
never suspect."""


@inline
def outlier_reset(m):
    for i in range(m.shape[0]):
        m[i] = 0.0


@inline
def spike_threshold(st, tp, freeze, pretest):
    """The suspect jump [pv units] for the block state ``st``; ``freeze`` or ``pretest`` true
    in those phases (K is not known yet)."""
    threshold = 0.0
    if freeze:
        n = st.phase_scans - 2  # pv differences the freeze has summed
        if n >= FREEZE_SCANS:  # (wider while the spread rests on few differences)
            confidence = max(1.0, math.sqrt(FREEZE_CONFIDENT / n))
            spread = SPIKE_NOISE * confidence * math.sqrt(st.dy2_sum / (2.0 * n))
            threshold = max(spread, ROUNDING * abs(st.outlier[OL_PREV]))
    elif math.isfinite(st.K_pretest):
        threshold = SPIKE_SHARE * abs(st.K_pretest * tp.relay_amplitude)
    elif pretest:
        threshold = SPIKE_SHARE * abs(st.outlier[OL_PREV] - st.y0)
    if threshold > 0.0 and not freeze:
        threshold = max(threshold, SPIKE_NOISE * st.noise_std, SPIKE_RISE * st.outlier[OL_RISE])
    return threshold


@inline
def without_outlier(m, pv, threshold, replace):
    """pv with a single-scan outlier replaced (see the module docstring); ``threshold`` 0
    only tracks pv; ``replace`` true replaces a suspect scan even before a spike was seen.
    (One exit: an inlined kernel with several returns keeps numba's reference counting of
    its array argument inside the caller's loop.)"""
    out = pv
    if m[OL_STARTED] == 0.0:
        m[OL_STARTED] = 1.0
        m[OL_PREV] = pv
    elif m[OL_SUSPECT] == 1.0:
        m[OL_SUSPECT] = 0.0
        change = abs(pv - m[OL_PREV])
        if change <= 0.5 * threshold:  # back: the suspect was a spike
            m[OL_ARMED] = 1.0
            m[OL_COUNT] += 1.0
        else:  # the jump stayed: the process's
            m[OL_RISE] = max(m[OL_RISE], change)
        m[OL_PREV] = pv
    elif threshold > 0.0 and abs(pv - m[OL_PREV]) > threshold:
        m[OL_SUSPECT] = 1.0
        if m[OL_ARMED] == 1.0 or replace:
            out = m[OL_PREV]
    else:
        m[OL_RISE] = max(m[OL_RISE], abs(pv - m[OL_PREV]))
        m[OL_PREV] = pv
    return out


# --- linear drift ------------------------------------------------------------------------
#
# In the freeze the output is held: a pv that keeps moving at a steady rate is drifting. The
# freeze is cut into windows of half its length; the least-squares slope of each window is
# compared with the one before. A slope the noise does not explain extends the freeze, window
# by window (at most DRIFT_WINDOWS), until two successive slopes agree (the old controller's
# transient has died out); that slope is the drift, removed from pv for the rest of the test
# (pv - drift (t - t_ref), t_ref the end of the freeze, where y0 is the fitted line's value).

DR_N = 0  # samples in the current window
DR_ST = 1  # sums of the window: t (from the window's start, [s]), pv, t^2, t pv
DR_SY = 2
DR_STT = 3
DR_STY = 4
DR_T0 = 5  # start of the current window [s]
DR_SLOPE_LAST = 6  # slope of the last window [pv/s] (NaN: none yet)
DR_WINDOWS = 7  # windows completed
DR_RATE = 8  # the drift removed [pv/s] (0: none)
DR_T_REF = 9  # time the removal is measured from [s]
DR_Y_REF = 10  # the fitted line's value at t_ref
DR_PENDING = 11  # 1 while the drift is not settled: the freeze goes on
DRIFT_SLOTS = 12

DRIFT_WINDOWS = 24
"""Longest freeze, in windows of half the freeze time, while a drift settles."""
DRIFT_TOL = 0.05
"""Relative difference of successive window slopes that counts as settled."""
DRIFT_SIGNIFICANCE = 5.0
"""A window slope of this many standard errors (from the noise) is a drift."""


@inline
def drift_reset(m):
    for i in range(m.shape[0]):
        m[i] = 0.0
    m[DR_SLOPE_LAST] = math.nan


@inline
def _window_fit(m, tau_end):
    """(slope [pv/s], value at tau_end [s]) of the current window's least squares."""
    n = m[DR_N]
    den = n * m[DR_STT] - m[DR_ST] * m[DR_ST]
    slope = (n * m[DR_STY] - m[DR_ST] * m[DR_SY]) / den if den > 0.0 else 0.0
    return slope, m[DR_SY] / n + slope * (tau_end - m[DR_ST] / n)


@inline
def drift_freeze_sample(m, pv, t, window_scans, noise_std, h):
    """Feed a freeze scan's pv at time t [s]; on a window's last scan judge the slopes:
    m[DR_PENDING] is 1 while the freeze must go on."""
    if m[DR_N] == 0.0:
        m[DR_T0] = t
    tau = t - m[DR_T0]
    m[DR_N] += 1.0
    m[DR_ST] += tau
    m[DR_SY] += pv
    m[DR_STT] += tau * tau
    m[DR_STY] += tau * pv
    if m[DR_N] >= window_scans:
        n = m[DR_N]
        slope, y_end = _window_fit(m, tau)
        # standard error of a least-squares slope of n samples h apart, white noise
        se = noise_std * math.sqrt(12.0 / (n * (n * n - 1.0))) / h
        still = abs(slope) * n * h <= ROUNDING * abs(pv)
        significant = not still and abs(slope) > DRIFT_SIGNIFICANCE * se
        last = m[DR_SLOPE_LAST]
        settled = abs(slope - last) <= DRIFT_TOL * abs(slope) + 3.0 * math.sqrt(2.0) * se
        m[DR_WINDOWS] += 1.0
        m[DR_PENDING] = 0.0
        if significant:
            if settled or m[DR_WINDOWS] >= DRIFT_WINDOWS:
                m[DR_RATE] = slope
                m[DR_T_REF] = t
                m[DR_Y_REF] = y_end
            else:
                m[DR_PENDING] = 1.0
        m[DR_SLOPE_LAST] = slope
        m[DR_N] = m[DR_ST] = m[DR_SY] = m[DR_STT] = m[DR_STY] = 0.0


@inline
def drift_removed(m, pv, t):
    """pv at time t [s] less the drift since t_ref (pv itself while none is removed)."""
    return pv - m[DR_RATE] * (t - m[DR_T_REF]) if m[DR_RATE] != 0.0 else pv


@inline
def drift_window(tp, h):
    """Scans of a drift window: half the freeze time, at least 3."""
    return max(3.0, math.floor(0.5 * tp.freeze_time / h + 0.5))


@inline
def conditioned_reset(st):
    outlier_reset(st.outlier)
    drift_reset(st.drift)
    lsb_reset(st.lsb)


@inline
def conditioned(st, tp, pv, h):
    """pv of this tuning scan for the phases: a single-scan outlier replaced, then the drift
    measured in the freeze (from the freeze's pv) removed."""
    freeze = st.phase == Phase.FREEZE
    threshold = spike_threshold(st, tp, freeze, st.phase == Phase.GAIN_PRETEST)
    pv = without_outlier(st.outlier, pv, threshold, freeze)
    t = st.tune_scans * h
    if freeze:
        n = max(st.phase_scans - 2, 1)  # the freeze's pv differences summed so far
        noise = math.sqrt(st.dy2_sum / (2.0 * n))
        drift_freeze_sample(st.drift, pv, t, drift_window(tp, h), noise, h)
    else:
        pv = drift_removed(st.drift, pv, t)
    if st.phase <= Phase.GAIN_PRETEST:
        lsb_sample(st.lsb, pv)
    if freeze:
        st.lsb[LS_FREEZE] = pv_lsb(st, 1.0)
    return pv


@inline
def freeze_pending(st):
    """True while a drift seen in the freeze has not settled: the freeze goes on."""
    return st.drift[DR_PENDING] == 1.0


@inline
def freeze_y0(st, y0):
    """The operating point's pv: the drift line's value at the end of the freeze when a
    drift is removed, else y0 (the freeze's mean)."""
    return st.drift[DR_Y_REF] if st.drift[DR_RATE] != 0.0 else y0


@inline
def freeze_noise(st, n, h):
    """The pv noise from the freeze's n sample-to-sample differences (their mean square
    over 2, blind to slow drift), less the step a removed drift makes each scan: a
    noise-free pv drifting at rate r has differences r h, no noise [pv units]."""
    step = st.drift[DR_RATE] * h
    return math.sqrt(max(st.dy2_sum / n - step * step, 0.0) / 2.0)


@inline
def drift_named(st, error_id):
    """ErrorId.DRIFT for a fault that a removed drift explains: pv ramping on, not settling,
    or leaving the band around the operating point (past what the removal holds); else
    error_id."""
    return ErrorId.DRIFT if st.drift[DR_RATE] != 0.0 else error_id


# --- the measurement's resolution (LSB) ---------------------------------------------------
#
# Over the freeze and the pretest, every change of a quantized pv is a whole number of LSB:
# the greatest common divisor of the changes seen (Euclid's, to a tolerance) is the LSB. Of
# a smooth or noisy pv it collapses towards the tolerance: below LSB_RANGE times less than
# the largest change, the pv is not quantized. Changes below ROUNDING are the arithmetic's.

LS_STARTED = 0
LS_PREV = 1  # pv of the last scan
LS_MIN = 2  # greatest common divisor of the changes seen [pv units] (0: none)
LS_COUNT = 3  # changes seen
LS_GRID = 4  # 1 while the changes keep a common divisor
LS_FREEZE = 5  # the LSB the freeze showed (one change on the grid is enough; 0: none)
LS_MAX = 6  # largest change seen [pv units]
LSB_SLOTS = 7

LSB_TOLERANCE = 1e-6
"""A remainder within this many LSB (plus the arithmetic's rounding) of 0 or of the LSB
is none."""
LSB_RANGE = 1e5
"""A common divisor this many times below the largest change is no LSB ..."""
LSB_FLOOR = 1e3
"""... nor one below this many times ROUNDING (a finer LSB than 1e-6 of pv is no converter's:
that is the tolerance's own scale, where Euclid's remainders end for any reals)."""
LSB_EVIDENCE = 20
"""Changes on the grid that show the pv is quantized."""
LSB_RESPONSE = 1.5
"""The pretest's response must exceed this many LSB: a one-LSB step is a dither."""
GAIN_AGREEMENT_LSB = 3.0
"""Standard errors of the noisy pretest's gain a quantized record's fitted gain may depart
by beyond its LSB band (lsb_gain_agrees)."""


@inline
def lsb_reset(m):
    for i in range(m.shape[0]):
        m[i] = 0.0
    m[LS_GRID] = 1.0


@inline
def _common_divisor(a, b, rounding):
    """Euclid's greatest common divisor of a, b > 0 to a tolerance; 0 if none is found."""
    if a < b:
        a, b = b, a
    for _ in range(64):
        tol = LSB_TOLERANCE * b + rounding
        r = a - b * math.floor(a / b)
        if r <= tol or r >= b - tol:
            return b
        a, b = b, r
    return 0.0


@inline
def lsb_sample(m, pv):
    """Feed a scan's pv (the freeze and the pretest)."""
    if m[LS_STARTED] == 0.0:
        m[LS_STARTED] = 1.0
    elif m[LS_GRID] == 1.0:
        d = abs(pv - m[LS_PREV])
        rounding = ROUNDING * abs(pv)
        if d > rounding:
            g = d if m[LS_MIN] == 0.0 else _common_divisor(d, m[LS_MIN], rounding)
            m[LS_MAX] = max(m[LS_MAX], d)
            if not (g * LSB_RANGE >= m[LS_MAX] and g >= LSB_FLOOR * rounding):
                m[LS_GRID] = 0.0
            m[LS_MIN] = g
            m[LS_COUNT] += 1.0
    m[LS_PREV] = pv


@inline
def pv_lsb(st, evidence):
    """The pv's LSB [pv units] once ``evidence`` changes on its grid were seen, else 0."""
    m = st.lsb
    return m[LS_MIN] if m[LS_GRID] == 1.0 and m[LS_COUNT] >= evidence else 0.0


@inline
def response_floor(st, floor):
    """The pretest's response threshold [pv units]: floor, at least LSB_RESPONSE LSB of a pv
    quantized in the freeze (one change on the grid is enough there)."""
    return max(floor, LSB_RESPONSE * st.lsb[LS_FREEZE])


@inline
def fit_gain(st, tp):
    """The gain the record fit holds: NaN (fitted too) for a quantized pv, whose pretest
    levels are known to half an LSB only while the whole record's crossings of the LSB
    grid tell the gain finer (unless that fit's gain left the band those levels allow:
    st.lsb_gain_held, lsb_gain_agrees), and behind a backlash (the pretest step moved the
    plant's input by less than B); else the pretest's K."""
    quantized = pv_lsb(st, LSB_EVIDENCE) > 0.0 and st.lsb_gain_held == 0
    free = quantized or tp.actuator_backlash > 0.0
    return math.nan if free else st.K_pretest


@inline
def lsb_gain_agrees(st, tp, K):
    """Whether a gain K fitted to a quantized record is one the pretest allows: its two
    levels are each known to half an LSB, so its gain to LSB / |B| (and, with noise, to
    GAIN_AGREEMENT_LSB of its standard errors more). A fit that departs further trades the
    static gain for the shape of a process the SOPDT form does not hold."""
    band = pv_lsb(st, LSB_EVIDENCE) / abs(tp.relay_amplitude)
    return abs(K - st.K_pretest) <= band + GAIN_AGREEMENT_LSB * st.K_pretest_se


@inline
def fit_drift(st):
    """Whether the record fit also fits a drift: when one was removed (what is left of it)."""
    return st.drift[DR_RATE] != 0.0


# --- a known actuator ---------------------------------------------------------------------
#
# The actuator's slew limit and backlash (tuner settings actuator_rate, actuator_backlash)
# turn the block's output into the plant's input as the simulator's actuator does
# (plant_sim.conditions.actuated); the record of the test keeps that input, so its fit
# identifies the plant behind the actuator. The backlash is taken centred on u0 at the start.

AC_SLEWED = 0  # the slewed output [cv]
AC_POSITION = 1  # the backlash's output [cv]
ACTUATOR_SLOTS = 2

SWING_SHARE = 0.5
"""A relay swing (2 B at the slew limit) longer than this share of the relay-1 half period,
or a backlash as wide as the swing, is an actuator the relay cannot swing in time."""


@inline
def actuator_reset(st):
    st.actuator[AC_SLEWED] = st.u0
    st.actuator[AC_POSITION] = st.u0


@inline
def actuator_input(st, tp, cv, h):
    """The plant's input [cv] for the output cv of this scan (the actuator's state moves)."""
    u = cv
    m = st.actuator
    if tp.actuator_rate > 0.0:
        step = tp.actuator_rate * h
        u = min(max(u, m[AC_SLEWED] - step), m[AC_SLEWED] + step)
        m[AC_SLEWED] = u
    if tp.actuator_backlash > 0.0:
        half = 0.5 * tp.actuator_backlash
        if u > m[AC_POSITION] + half:
            m[AC_POSITION] = u - half
        elif u < m[AC_POSITION] - half:
            m[AC_POSITION] = u + half
        u = m[AC_POSITION]
    return u


@inline
def actuator_limited(tp, half_period):
    """True when the relay cannot swing the actuator in time: the backlash is as wide as the
    swing 2 B, or the slew across it takes more than SWING_SHARE of ``half_period`` [s]
    (inf before a period is known)."""
    swing = 2.0 * tp.relay_amplitude
    if tp.actuator_backlash >= swing:
        return True
    return tp.actuator_rate > 0.0 and swing / tp.actuator_rate > SWING_SHARE * half_period
