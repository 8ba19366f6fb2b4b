"""The tuning phases, one function each, and the flat dispatcher.

A phase function takes the block state ``st`` and tuner parameters ``tp`` (record views),
the process value, the time since the test started ``t`` [s] and the scan period ``h`` [s].
It writes its own fields, sets ``st.relay_out`` (the relay's contribution to the output, so
``cv = u0 + relay_out``) and returns the next phase. A fault sets ``st.error_id`` and returns
``Phase.IDLE``; the block then aborts. Tests drive one transition at a time.
"""

import math

import numpy as np

from .conditioning import (
    LSB_EVIDENCE,
    actuator_limited,
    drift_named,
    fit_drift,
    fit_gain,
    freeze_noise,
    freeze_pending,
    freeze_y0,
    lsb_gain_agrees,
    pv_lsb,
    response_floor,
)
from .detectors import (
    CY_A_HIST,
    CY_A_LAST,
    CY_AMPLITUDE,
    CY_CONVERGED,
    CY_HISTORY,
    CY_N,
    CY_P_HIST,
    CY_P_LAST,
    CY_PERIOD,
    CY_T_UP,
    LC_DELAY,
    MA_MAX,
    SS_FINAL,
    SS_FLAT,
    SS_GROW,
    SS_M2,
    SS_RAMP,
    SS_RATIO,
    SS_SCALE,
    cycle_reset,
    cycle_update,
    delayed,
    lc_delay_reset,
    lc_delay_update,
    mean_change_floor,
    moving_average,
    moving_average_reset,
    steady_reset,
    steady_update,
)
from .enums import N_CANDIDATES, Candidate, ErrorId, ModelForm, Phase, Profile, WarningBit
from .identify import (
    THETA_CRITICAL_CAP,
    THETA_LIMIT_CYCLE,
    THETA_PRETEST,
    THETA_STEP_FIT,
    critically_damped,
    solve_ab,
    solve_ab_ultimate,
    time_constants,
    ultimate_gain,
)
from .jit import inline, jit
from .oe_fit import (
    FIT_DONE,
    FIT_K,
    FIT_LNA,
    FIT_LNB,
    FIT_SSE,
    FIT_SST,
    FIT_THETA,
    FIT_THETA_MIN,
    FIT_Y0,
    OE_BLOCKS,
    OE_DECIM,
    OE_LIMIT,
    ZERO_LAG_LEAD,
    ZERO_LEAD,
    ZERO_RHP,
    ZERO_SLOW_LEAD,
    fit_blocks,
    fit_percent,
    gain_model_further_lag,
    gain_model_lead_lag,
    gain_model_step,
    oe_fit_add_lag,
    oe_fit_start,
    oe_fit_step,
    oe_free_gain_sse,
    oe_model_sse,
    oe_segment_sse,
    oe_sst,
    step_index_reweight,
)
from .refine import Loop, model_cycle
from .relay import ideal_relay, saturation_relay
from .sensitivity import (
    band_gain,
    measured_gain_scale,
    measured_ms,
    relay_point,
    robust_tune,
)
from .step_fit import (
    record_reset,
    record_sample,
    record_tail_change,
    record_tail_noise,
    refit_pretest,
)

DISTURBANCE_EXCURSION = 3.0
"""|error| beyond this many |K B| during the cycles means a load disturbance."""
DISTURBANCE_BIAS = 0.1
"""Mean relay output over a cycle, as a fraction of B, that means a biased cycle."""
BIAS_DECAY = 0.7
"""The relay is re-centred on a load step's bias: two cycles in a row biased the same way
beyond DISTURBANCE_BIAS, the second by more than this share of the first. Cycles that
alternate (an underdamped delay-dominant process's) or a bias that decays (the transient of
the relay's start) are not a load."""
QUIET_PERIODS = 3.0
"""Periods without a crossing that mean the oscillation stopped (a period at least twice the
dead time: a relay loop's half period is at least the dead time, and a shorter "period" is
the crossing of a transient left from the phase before)."""
CYCLE_BUDGET = 1.5
"""Time budget of a cycle phase: this many (max_cycles + 2) expected periods."""
SECOND_PERIOD_RATIO = 6.0
"""Upper bound of the integrator loop's period as a multiple of the first relay period (a
lag-dominant process exceeds it: the relay2 budget is at least cycle_timeout_factor pretest
durations too)."""
SLOPE_STEP = 1.15
"""Factor on a saturation relay's slope whose loop stays linear (see _keep_saturating) ..."""
MAX_SLOPE_STEPS = 8
"""... at most this many times in a phase."""
FREEZE_NOISE_SCANS = 50
"""A pv with noise is held for at least this many scans of the freeze: the noise estimate
from its differences is then good to about a tenth (one standard error). From the 6 scans of
the default 10 s freeze at a 1.7 s scan it came out at half the noise, and the pretest took
the noise for the process's response before the dead time had passed."""
RAMP_WINDOWS = 10
"""Successive steady-state windows whose change stays the same (a ramp, autotuner.detectors.
steady_update) that mean an integrating process."""
SIGNATURE_DOUBLINGS = 2
"""Successive window doublings with an integrating (or unstable) signature that decide."""
MAX_WINDOW_SHARE = 1.0 / 6.0
"""Longest steady-state window, as a share of the pretest timeout."""
PRETEST_TIMEOUT_FACTOR = 200.0
"""Pretest timeout: at least this many times the delay before the response started,"""
PRETEST_WINDOWS = 100.0
"""... this many steady-state windows,"""
PRETEST_TAUS = 30.0
"""... and this many of the settling time constants seen (capped by pretest_timeout)."""
RESPONSE_EPS = 1e-9
"""Smallest pv change (relative to |y0|, so in any unit of pv) that counts as a response in the
pretest, and the largest freeze noise that is rounding."""
FIT_TOL = 0.01
"""Change of the fitted dead time, in scan periods, that ends the alternation."""
JITTER_RATIO = 0.5
"""A dead-time step at least this share of the step before it does not converge: the
amplitude-matched estimate jitters (the model cycle is sampled at the scan period), and
steps of that size end the alternation from then on ..."""
JITTER_MAX = 1.0
"""... up to this many scan periods (larger ones are halved)."""
AMPLITUDE_STEP = 0.02
"""Relative dead-time step of the secant on the relay amplitude."""
FILTER_SHARE = 0.5
"""Longest moving average, as a share of the pretest's response delay."""
FILTER_TARGET = 0.002
"""Noise left after the moving average, as a fraction of the pretest step |K B|."""
SCANS_PER_DEAD_TIME = 10.0
"""Scans per dead time the sample time should give. The timer and the limit-cycle delay
count whole scans, so a dead time is known to one scan (10 % at 10 scans; the closed form
moves that error into the lags, hence the smaller lag of such a model too); and the relay
switches up to a scan late, which against the loop's dead time changes a cycle by as much,
so the cycles keep a pattern the convergence test reads as not settling."""
SCANS_PER_DEAD_TIME_MIN = 2.0
"""A model not checked against the record (record_fit off) whose dead time, or the timer's,
spans fewer scans is no model: a worst-case error of 50 % or more."""
SCANS_PER_PERIOD = 20.0
"""Scans per relay period the sample time should give: one scan more on one side of a cycle
moves its mean relay output by B/n, half the bias test's DISTURBANCE_BIAS at 20 scans (below
10 it reads the sampling as a load step); and the relay switches up to one scan late, 5 % of
the period at 20 scans (a pattern detectors.QUANTUM allows)."""
MIN_PERIOD_SCANS = 4.0
"""Fewest scans of a relay-1 period: below, the relay switches on the sampling, and the cycle
has no -180 deg point to measure (sample_time_too_coarse, unless _delay_the_relay)."""
RELAY_DELAY_SCANS = 5
"""Delay [scans] given to relay1's input when it cycles on the sampling (_delay_the_relay): a
process whose phase stays above -180 deg (a lead and no dead time: -90 deg at high
frequency) then cycles where the delay adds the other -90 deg or less, a period of about
four times the loop's delay, about SCANS_PER_PERIOD scans."""
RESOLVED_PRETEST_SCANS = 5.0 * SCANS_PER_PERIOD
"""With noise, a pretest of at least this many scans resolves the process for
_delay_the_relay: it ends only once the last half of its response is flat, several
settling time constants."""
SAMPLE_TIME_SLACK = 1.01
"""The diagnosis needs h above this many times the largest sample time the measurements
support: they are measured, and a hair's difference (T2 = 0.999 s at h = 0.1 s) is no
finding."""
TAIL_SHARE = 0.5
"""With noise, the pretest is steady only when the last TAIL_SHARE of its response, in
TAIL_WINDOWS equal spans, shows no change beyond the noise: the window detector's spans are
set by the response delay, and a lag far longer than them can move by less than the noise
per span while a large part of the step is still to come."""
TAIL_WINDOWS = 3
PRETEST_UNSETTLED = 2
"""st.pretest_predicted of a noisy pretest whose tail had not settled (while it waits, and
when it timed out so): the record fit may replace its gain by one that fits better."""
UNSETTLED_TIMEOUT_FACTOR = 2.0
"""A pretest that pretest_timeout ended unsettled recommends this many times that timeout:
the tail test needs the response's last half flat, and twice the time puts the whole span
that was seen, still settling, in the first half. So does one that it ended not steady
(no_steady_state)."""
GAIN_AGREEMENT = 4.0
"""After a settled noisy pretest, the record fit's free gain replaces the pretest's when
within this many of its standard errors (the pretest's own noise then keeps it from about 6
runs in 100,000, while a higher-order process's fitted gain departs by more; at 3, about 3
in 1,000, a pretest off by 3 of its standard errors kept its error)."""
GAIN_MODEL_EVIDENCE = 20.0
"""With noise, the gain model's gain replaces the SOPDT fit's when the model lowers the
record's residual by more than this many block noise variances (fitted from its first start,
its two more parameters lower it by 2 on average on a process of the SOPDT form: a chance of
about 5e-5 to exceed 20; only past it is it fitted from its other starts and with the
further lag), and stays within GAIN_AGREEMENT standard errors of the pretest's gain."""
FIT_STEP_BLOCKS = OE_BLOCKS
"""Work of the record fit per scan: as many Levenberg-Marquardt steps as keep it within one
step on a record of this many blocks (a full record: one step per scan; a record of a
sixteenth of it, or the gain model's step of oe_fit.STEP_BLOCKS, sixteen)."""
NOISE_FREE_GAIN_MODEL_SHARE = 0.5
"""Noise-free, the gain model's shape replaces the SOPDT fit's when it leaves at most this
share of the residual of the record fit's shape (and that residual is more than
NOISE_FREE_EXACT of the record's sum of squares: a process of the SOPDT form is fitted
exactly)."""
NOISE_FREE_EXACT = 1e-9
NOISE_FREE_GAIN_MODEL_TOL = 1e-12
"""Noise-free, the gain model's fit has converged when a step lowers the residual by at
most this share of the record's sum of squares (a thousandth of NOISE_FREE_EXACT: nothing
against the decision), or by 1e-9 of it."""
STAGE_HELD = 0  # the record fit with the pretest's gain
STAGE_FREE = 1  # ... with its gain fitted (noise)
STAGE_LAG_LEAD = 2  # the gain model from its first start (oe_fit.ZERO_LAG_LEAD)
STAGE_RHP = 3  # ... from its second (ZERO_RHP)
STAGE_LEAD = 4  # ... from its third (ZERO_SLOW_LEAD; with noise ZERO_LEAD, its gain held)
STAGE_FURTHER_LAG = 5  # the best of them with the further lag
STAGE_STEP = 6  # the SOPDT fit to the gain model's step
STAGE_FLOORLESS = 7  # ... again without the dead-time floor
STAGE_INDEX_NORM = 8  # ... then in the index's norm, its gain free
"""The record fit's stages (st.fit_stage), in order."""
INDEX_NORM_ROUNDS = 6
"""Rounds of the reweighted fit of the step approximation in the index's norm ..."""
INDEX_NORM_TOL = 1e-3
"""... which ends when a round lowers that norm by at most this share of it."""
FLOOR_HELD = 1e-6
"""A step fit's dead time within this share of the floor is held there."""
STEP_FIT_MAX_RESIDUAL = 0.1
"""The SOPDT fit to the gain model's step is used only when it leaves at most this share of
the step's sum of squares (a fit that did not converge to the step's shape is no model)."""
GAIN_MODEL_TOL = 0.1
"""The gain model's fit has converged when a step lowers the residual by at most this many
block noise variances: against GAIN_MODEL_EVIDENCE, nothing."""
PREDICT_SHARE = 0.5
"""Short profile: the pretest may end while up to this share of the step is still to come,
once the extrapolated final value has stopped moving (autotuner.detectors.steady_update)."""
SHORT_CYCLES = 2
"""Short profile, noise-free: fewest cycles a relay phase measures. The first starts from the
state the previous phase left and is a transient; the results are the means of the others."""
SHORT_CYCLES_NOISY = 4
"""The same with noise: more cycles average the noise of their periods and amplitudes ..."""
SHORT_CYCLES_RELAY2_NOISY = 2
"""... and relay2 this many, the transient first and one more: the record fit takes the
low-frequency point from the whole record, transients included, and relay2's cycles last
three times relay1's (on the plant family at 1 % noise, seeds 1 to 10, 4 and 2 cycles
instead of 6 (or 4 once their means were known to 1 %) and 3 shorten the median test by
11-13 % and its 90th percentile by 9-19 %, and move 19 of 3,050 models across the index
target, 10 into it and 9 out of it)."""
SHORT_PERIOD_TOL = 0.5
"""Short profile, noise-free: the newest two periods agree to this (relative), else the phase
measures more cycles (the refinement and the record fit take the rest; on the plant family,
against 0.2, it shortens 55 of 610 tests by a cycle, a lag-dominant process's relay cycles
shrinking slowly from the pretest's step, and moves no model across the index target)."""
SKIP_NOISE_RATIO = 1.1
"""Short profile: the second experiment is skipped when the record fit's mean square
residual is at most this many times the noise floor (white noise and LSB; chi-square
spread and the freeze window's noise estimate) ..."""
SKIP_CYCLE_NOISE = 10.0
"""... and only when relay1's first-harmonic amplitude is at least this many times the pv
noise (a lag-dominant process at 1 % noise cycles below it) ..."""
SKIP_MISMATCH = 1e-4
"""... plus the square of this share of |K B|: what a noise-free record of a process of the
SOPDT form leaves (1e-7 and below on the plant family; a lag, lead or zero more leaves 1e-3
and more)."""


@inline
def _fail(st, error_id):
    st.error_id = error_id
    return Phase.IDLE


@inline
def _error_signal(st, pv):
    """Control error around the operating point, signed so that positive asks for +B."""
    return st.plant_sign * (st.y0 - pv)


@inline
def _record(st, pv):
    record_sample(st.record, st.record_info, pv)
    st.record_scans += 1


@jit
def phase_freeze(st, tp, pv, t, h):
    """Hold u0 for freeze_time (with noise at least FREEZE_NOISE_SCANS scans): y0 is the mean
    of pv, its noise the standard deviation of the sample-to-sample differences over sqrt 2
    (blind to slow drift; a removed drift's own step taken out, autotuner.conditioning.
    freeze_noise). Then step the relay."""
    if st.phase_scans == 1:
        record_reset(st.record_info)
        st.record_scans = 0
    _record(st, pv)
    st.y_sum += pv
    if st.phase_scans > 1:
        d = pv - st.y_last
        st.dy2_sum += d * d
    st.y_last = pv
    st.relay_out = 0.0
    if st.phase_scans * h < tp.freeze_time - 0.5 * h or st.phase_scans < 3:
        return Phase.FREEZE
    if freeze_pending(st):  # a drift still settling (autotuner.conditioning)
        return Phase.FREEZE
    st.y0 = freeze_y0(st, st.y_sum / st.phase_scans)
    st.noise_std = freeze_noise(st, st.phase_scans - 1, h)
    if st.noise_std <= RESPONSE_EPS * abs(st.y0):
        st.noise_std = 0.0  # rounding, not noise
    elif st.phase_scans < FREEZE_NOISE_SCANS:  # a noise estimate from too few differences
        return Phase.FREEZE
    st.relay_out = st.step_sign * tp.relay_amplitude
    st.step_scan = st.record_scans - 1
    st.step_area = 0.0
    steady_reset(st.steady)
    st.response_scans = 0
    st.pretest_predicted = 0
    return Phase.GAIN_PRETEST


@inline
def _filter_length(st, tp):
    """Moving-average length for the noisy signals: enough samples to bring the noise to
    FILTER_TARGET of |K B|, at most FILTER_SHARE of the pretest response delay."""
    if st.noise_std == 0.0:
        return 1
    target = FILTER_TARGET * abs(st.K * tp.relay_amplitude)
    n = (st.noise_std / target) ** 2
    n = min(n, FILTER_SHARE * st.response_scans, float(MA_MAX))
    return max(1, int(n))


@inline
def _pretest_timeout(st, tp, window_s):
    """Time the pretest may take [s]: a multiple of the response delay, of the window and of
    the settling time constant seen so far, at most pretest_timeout."""
    r = st.steady[SS_RATIO]
    tau = -window_s / math.log(r) if 0.0 < r < 1.0 else 0.0
    scaled = max(PRETEST_TIMEOUT_FACTOR * st.response_scans * tp.sample_time,
                 PRETEST_WINDOWS * window_s, PRETEST_TAUS * tau)
    return min(tp.pretest_timeout, scaled)


@inline
def _tail_first(st):
    """The record scan where the pretest response's last TAIL_SHARE starts."""
    return st.record_scans - TAIL_SHARE * (st.phase_scans - st.response_scans + 1)


@inline
def _pooled_noise(st, freeze_scans):
    """The pv noise [pv units] of the freeze pooled with that of the settled tail of the
    pretest (record_tail_noise), each weighted by its differences: the freeze's few scans
    tell it to about a tenth, the tail's many to a few per cent."""
    tail, m = record_tail_noise(st.record, st.record_info, _tail_first(st))
    if not math.isfinite(tail):
        return st.noise_std
    n = freeze_scans - 1.0
    return math.sqrt((st.noise_std * st.noise_std * n + tail * m) / (n + m))


@inline
def _tail_settled(st, tp, window):
    """Scans averaged in the final value of a steady pretest, 0 while its tail is not
    settled. With noise, the spans of the response's last TAIL_SHARE must agree within the
    noise of their means (3 sigma of a difference) or steady_tol of the step; the newest
    span's mean goes to SS_FINAL when it averages more than the detector's ``window``
    [scans], else the detector's last window mean: its final value adds the last change of
    two window means, which a settled tail does not have and which five times the window
    mean's noise variance would be added to. Noise-free: the window (the detector's
    extrapolated final value)."""
    if st.noise_std == 0.0:
        return window
    per, change, last = record_tail_change(st.record, st.record_info, _tail_first(st),
                                           TAIL_WINDOWS)
    if per < 1.0:
        st.steady[SS_FINAL] = st.steady[SS_M2]
        return window
    step = abs(st.steady[SS_FINAL] - st.y0)
    if change > max(tp.steady_tol * step, mean_change_floor(st.noise_std, per)):
        return 0.0
    if per <= window:
        st.steady[SS_FINAL] = st.steady[SS_M2]
        return window
    st.steady[SS_FINAL] = last
    return per


@jit
def phase_gain_pretest(st, tp, pv, t, h):
    """Relay at +-B until pv is steady: K = dy/B. Then the relay steps back to 0."""
    t_phase = st.phase_scans * h
    _record(st, pv)
    st.step_area += pv - st.y0
    if st.response_scans == 0:
        if t_phase > tp.pretest_timeout:
            return _fail(st, ErrorId.NO_RESPONSE)
        floor = max(RESPONSE_EPS * abs(st.y0), 5.0 * st.noise_std)
        if abs(pv - st.y0) <= response_floor(st, floor):  # (autotuner.conditioning)
            return Phase.GAIN_PRETEST
        st.response_scans = st.phase_scans
    window = max(tp.steady_window / h, float(st.response_scans))
    # noise-free and unquantized only: the extrapolation amplifies the noise, and the
    # rounding, of the window changes
    lsb = pv_lsb(st, LSB_EVIDENCE)
    smooth = st.noise_std == 0.0 and lsb == 0.0
    predict = PREDICT_SHARE if tp.profile == Profile.SHORT and smooth else 0.0
    steady = steady_update(st.steady, pv, window, st.y0, tp.steady_tol, st.noise_std,
                           MAX_WINDOW_SHARE * tp.pretest_timeout / h, predict, lsb)
    window *= st.steady[SS_SCALE]  # the window in use
    if st.steady[SS_GROW] >= SIGNATURE_DOUBLINGS:
        return _fail(st, ErrorId.PLANT_NOT_STABLE)
    if st.steady[SS_FLAT] >= SIGNATURE_DOUBLINGS or st.steady[SS_RAMP] >= RAMP_WINDOWS:
        return _fail(st, drift_named(st, ErrorId.PLANT_INTEGRATING))
    limit = _pretest_timeout(st, tp, window * h)
    timed_out = t_phase > limit
    waited = st.pretest_predicted == PRETEST_UNSETTLED  # steady once, its tail not yet
    if steady == 0 and timed_out and not waited:
        if st.steady[SS_RAMP] >= 3.0:
            return _fail(st, drift_named(st, ErrorId.PLANT_INTEGRATING))
        if limit >= tp.pretest_timeout:  # the user's limit, not the response's own
            st.recommended_pretest_timeout = UNSETTLED_TIMEOUT_FACTOR * tp.pretest_timeout
        return _fail(st, drift_named(st, ErrorId.NO_STEADY_STATE))
    if steady == 0 and not timed_out:
        return Phase.GAIN_PRETEST
    averaged = _tail_settled(st, tp, window) if steady != 0 else 0.0
    if averaged == 0.0:
        st.pretest_predicted = PRETEST_UNSETTLED
        if not timed_out:
            return Phase.GAIN_PRETEST
        st.warnings |= WarningBit.PRETEST_UNSETTLED
        if limit >= tp.pretest_timeout:  # the user's limit, not the response's own
            st.recommended_pretest_timeout = UNSETTLED_TIMEOUT_FACTOR * tp.pretest_timeout
    else:
        st.pretest_predicted = 1 if steady == 2 else 0
    dy = st.steady[SS_FINAL] - st.y0
    st.K = dy / (st.step_sign * tp.relay_amplitude)
    st.K_pretest = st.K
    # its standard error from the noise of the final value and of y0 (the freeze's mean),
    # the noise pooled with the settled tail's (_pooled_noise)
    freeze_scans = st.step_scan + 1.0
    final_scans = averaged if averaged > 0.0 else window
    sigma = st.noise_std
    if averaged > 0.0 and st.noise_std > 0.0:
        sigma = _pooled_noise(st, freeze_scans)
    st.K_pretest_se = sigma * math.sqrt(1.0 / final_scans + 1.0 / freeze_scans) / abs(
        tp.relay_amplitude)
    st.edge_scan = st.record_scans - 1
    if not math.isfinite(st.K) or st.K == 0.0:
        return _fail(st, ErrorId.MEASUREMENTS_INCONSISTENT)
    st.plant_sign = 1.0 if st.K > 0.0 else -1.0
    st.pretest_duration = t_phase
    st.edge_final = st.steady[SS_FINAL]
    st.edge_y = pv if st.noise_std == 0.0 else st.steady[SS_M2]
    r = st.steady[SS_RATIO]
    st.edge_rate = -math.log(r) / (window * h) if r > 0.0 else 0.0
    st.step_tar = _step_residence_time(st, dy, h)
    st.filter_scans = _filter_length(st, tp)
    st.filter_delay = _filter_delay(st, h)
    ratio = st.noise_std / abs(st.K * tp.relay_amplitude)
    if ratio > tp.noise_ratio_max:
        st.warnings |= WarningBit.NOISE_HIGH
        st.recommended_amplitude = 2.0 * tp.relay_amplitude * ratio / tp.noise_ratio_max
    st.hysteresis = max(tp.relay_hysteresis, 3.0 * _filtered_noise(st))
    moving_average_reset(st.ma)
    st.relay_out = 0.0
    return Phase.DEAD_TIME


@inline
def _step_residence_time(st, dy, h):
    """Average residence time [s] of the pretest's step response, the area above it over
    the step dy [pv units]: the pretest's time less the integral of (pv - y0) / dy over it
    (the trapezoid rule on its scans, from y0 at the step), plus the share still to come at
    the edge, (edge_final - edge_y) / dy, over the settling's decay rate."""
    area = st.phase_scans * h - (st.step_area - 0.5 * (st.edge_y - st.y0)) / dy * h
    if st.edge_rate > 0.0:
        area += (st.edge_final - st.edge_y) / dy / st.edge_rate
    return area


@inline
def _filter_n(st):
    return max(1, st.filter_scans)


@inline
def _filtered(st, x):
    return moving_average(st.ma, st.ma_ring, x, _filter_n(st))


@inline
def _filter_delay(st, h):
    """Delay of the moving average [s]."""
    return 0.5 * (_filter_n(st) - 1) * h


@inline
def _filtered_noise(st):
    """Noise left on a moving-averaged signal."""
    return st.noise_std / math.sqrt(_filter_n(st))


@jit
def phase_dead_time(st, tp, pv, t, h):
    """Timer from the falling relay edge to the response: the averaged pv leaves the settling
    it was still doing at the edge (continued as the geometric decay the steady-state
    detector saw) by the threshold, in the expected direction. Sample j after the edge gives
    theta = (j-1)*h, less the averaging delay. The output stays at u0 until 2j, recording pv
    for the dead-time fit of a noisy process. (A response at j = 1 gives 0: the dead time is
    below one scan.)"""
    j = st.phase_scans
    timeout = tp.dead_time_timeout if tp.dead_time_timeout > 0.0 else st.pretest_duration
    if math.isnan(st.dead_time) and j * h > timeout:
        return _fail(st, ErrorId.NO_RESPONSE)
    trend = st.edge_y + (st.edge_final - st.edge_y) * (1.0 - math.exp(-st.edge_rate * j * h))
    deviation = (trend - _filtered(st, pv)) * st.step_sign * st.plant_sign
    threshold = max(
        tp.dead_time_threshold * abs(st.K * tp.relay_amplitude),
        4.0 * _filtered_noise(st),
    )
    st.relay_out = 0.0
    _record(st, pv)
    if math.isnan(st.dead_time):
        if j < _filter_n(st) or deviation <= threshold:
            return Phase.DEAD_TIME
        st.dead_time = max(0.0, (j - 1) * h - _filter_delay(st, h))
        if st.pretest_predicted == 1 and st.noise_std == 0.0:
            # the settling the timer continues was extrapolated, not seen: the delay of the
            # rising step, which left rest, is the measurement
            st.dead_time = (st.response_scans - 1) * h
        st.hold_scans = 2 * j
    if j < st.hold_scans:
        return Phase.DEAD_TIME
    _start_cycles(st)
    moving_average_reset(st.ma)
    lc_delay_reset(st.lc, pv)
    return Phase.RELAY1


@inline
def _sample_time_limit(st, h, delay_floor):
    """The largest sample time [s] the measurements so far support: SCANS_PER_PERIOD scans
    per relay-1 period (the running cycle's until it is measured) and, noise-free,
    SCANS_PER_DEAD_TIME scans per the timer's dead time. A dead time of 0 (pv moving within
    the first scan) is below one scan, ``delay_floor`` [s] (h when nothing else tells how
    short); inf while nothing is known."""
    h_max = math.inf
    period = st.period1_relay if st.period1_relay > 0.0 else st.cycle[CY_P_LAST]
    if period > 0.0:
        h_max = period / SCANS_PER_PERIOD
    if st.noise_std == 0.0 and st.dead_time >= 0.0:
        delay = st.dead_time if st.dead_time > 0.0 else delay_floor
        h_max = min(h_max, delay / SCANS_PER_DEAD_TIME)
    return h_max


@inline
def _named(st, h, fault):
    """fault, or sample_time_too_coarse (recommended_sample_time set) when h is above what
    the measurements support: a relay cycle or dead time of few scans keeps a one-scan
    pattern that the detectors read as a cycle that does not settle, stops, or is biased."""
    h_max = _sample_time_limit(st, h, h)
    if not h > SAMPLE_TIME_SLACK * h_max:
        return fault
    st.recommended_sample_time = h_max
    return ErrorId.SAMPLE_TIME_TOO_COARSE


@jit
def _cycle(st, tp, s, e, s_cross, t, h, eps, cross_noise, limit):
    """One scan of a cycle phase: the cycle detector on s and the faults of the phase.

    e is the control error; ``limit`` the phase's time budget [s]. Returns an error id or 0.
    In the first experiment (relay1, sat_relay1) pv noise enters the loop, so the detector
    averages more cycles and allows for their spread; the integrated error of the second is
    smooth (only its small crossing jitter widens the tolerances).
    In the first experiment a cycle whose mean relay output is off zero (a load step biases
    the duty cycle) re-centres the relay on u0 + bias and repeats the phase. A cycle that does
    not settle, stops or stays biased at a sample time the measurements do not support is
    named sample_time_too_coarse (_named)."""
    c = st.cycle
    first_experiment = st.phase <= Phase.SAT_RELAY1
    noise = st.noise_std if first_experiment else 0.0
    ended = cycle_update(
        c, s, s_cross, t, h, eps, tp.min_cycles, tp.period_tol, tp.amplitude_tol, noise,
        cross_noise,
    )
    st.relay_sum += st.relay_out
    st.relay_count += 1.0
    if ended == 1:  # the mean relay output over the cycle that ended [cv]
        st.cycle_bias_prev = st.cycle_bias
        st.cycle_bias = st.relay_sum / st.relay_count
        st.relay_sum = 0.0
        st.relay_count = 0.0
    kb = abs(st.K_pretest * tp.relay_amplitude)
    if abs(e) > DISTURBANCE_EXCURSION * kb + 6.0 * st.noise_std:
        return ErrorId.LOAD_DISTURBANCE
    if c[CY_N] >= tp.max_cycles:
        return _named(st, h, ErrorId.NOT_CONVERGING)
    if c[CY_N] >= 1.0 and t - c[CY_T_UP] > QUIET_PERIODS * max(c[CY_P_LAST], 2.0 * st.dead_time):
        return _named(st, h, ErrorId.NO_OSCILLATION)
    if st.phase_scans * h > limit:  # (no cycle at all is no sampling pattern)
        return ErrorId.NO_OSCILLATION if c[CY_N] == 0.0 else _named(st, h, ErrorId.NOT_CONVERGING)
    if ended == 1 and first_experiment:
        max_amp = tp.max_amplitude if tp.max_amplitude > 0.0 else 2.0 * kb + 3.0 * st.noise_std
        if c[CY_A_LAST] > max_amp:
            return ErrorId.AMPLITUDE_TOO_LARGE
        bias = st.cycle_bias
        prev = st.cycle_bias_prev  # a load's bias stays; a transient's decays or alternates
        limit = DISTURBANCE_BIAS * tp.relay_amplitude
        lasting = bias * prev > 0.0 and abs(prev) > limit and abs(bias) > BIAS_DECAY * abs(prev)
        if c[CY_N] >= 3.0 and abs(bias) > limit and lasting:
            if st.disturbance_retries >= tp.max_disturbance_retries:
                return _named(st, h, ErrorId.LOAD_DISTURBANCE)
            st.disturbance_retries += 1
            st.u_bias += bias
            cycle_reset(c)
    return 0


@inline
def _short_settled(st, tp, cycles_before, noisy_needed):
    """Short profile: 1 on the scan the phase has measured its cycles (SHORT_CYCLES, or
    ``noisy_needed`` with noise, SHORT_CYCLES_RELAY2_NOISY for relay2; noise-free the newest
    two periods within SHORT_PERIOD_TOL),
    -1 when the last cycle's mean relay output is off zero by more than DISTURBANCE_BIAS B (a
    load step). The period and first-harmonic amplitude, the means of all but the first
    cycle, are left in the detector's result slots. Cycles the detector finds converged
    sooner (to period_tol) end the phase the same way: the short profile runs no saturation
    relay."""
    c = st.cycle
    if tp.profile != Profile.SHORT or c[CY_N] == cycles_before:
        return 0
    if c[CY_CONVERGED] == 1.0:  # converged before the count: the detector's results stand,
        if abs(st.cycle_bias) <= DISTURBANCE_BIAS * tp.relay_amplitude:  # unless biased
            return 1
        cycle_reset(c)  # (then the cycles are counted anew)
        return 0
    needed = SHORT_CYCLES if st.noise_std == 0.0 else noisy_needed
    if c[CY_N] < needed:
        return 0
    if st.noise_std == 0.0:
        newest = c[CY_P_HIST]
        if abs(newest - c[CY_P_HIST + 1]) > SHORT_PERIOD_TOL * newest:
            return 0
    if abs(st.cycle_bias) > DISTURBANCE_BIAS * tp.relay_amplitude:
        return -1  # a load step biases the duty cycle: these cycles are not the process's
    k = min(int(c[CY_N]) - 1, CY_HISTORY)
    period = 0.0
    amplitude = 0.0
    for i in range(k):
        period += c[CY_P_HIST + i]
        amplitude += c[CY_A_HIST + i]
    c[CY_PERIOD] = period / k
    c[CY_AMPLITUDE] = amplitude / k
    c[CY_CONVERGED] = 1.0
    return 1


@inline
def _start_cycles(st):
    cycle_reset(st.cycle)
    st.relay_sum = 0.0
    st.relay_count = 0.0


@inline
def _delay_the_relay(st, h):
    """1 when relay1, cycling on the sampling, starts again with its input delayed by
    RELAY_DELAY_SCANS (a known delay of the loop that the closed form, the refinement and
    the limit-cycle delay take out): the pretest's settling time constant spans at least
    SCANS_PER_PERIOD scans (with noise or a quantized pv, whose settled tail shows no decay
    rate, the pretest at least RESOLVED_PRETEST_SCANS), so the sample time resolves the
    process and the missing -180 deg point is the process's own (a lead and no dead time),
    not a coarse sample time. Else 0 (and once delayed, 0). A re-centring of the relay so
    far is undone: cycles of a few scans are biased by the sampling (one scan more on one
    side of a 3-scan cycle is B/3), not by a load."""
    if st.noise_std > 0.0 or pv_lsb(st, LSB_EVIDENCE) > 0.0:
        resolved = st.pretest_duration >= RESOLVED_PRETEST_SCANS * h
    else:
        resolved = st.edge_rate > 0.0 and 1.0 / (st.edge_rate * h) >= SCANS_PER_PERIOD
    if st.relay_delay > 0 or not resolved:
        return 0
    st.relay_delay = RELAY_DELAY_SCANS
    st.filter_delay += RELAY_DELAY_SCANS * h
    st.u_bias = 0.0
    st.disturbance_retries = 0
    st.delay_ring[:] = 0.0
    st.warnings |= WarningBit.RELAY_DELAYED
    _start_cycles(st)
    return 1


@inline
def _on_the_sampling(c, h):
    """Whether the last cycle of detector c was shorter than MIN_PERIOD_SCANS scans."""
    return c[CY_N] >= 1.0 and c[CY_P_LAST] < MIN_PERIOD_SCANS * h


@inline
def _relay_input(st, s_f):
    """relay1's input: the (averaged) error, delayed by relay_delay scans."""
    return delayed(st.delay_ring, s_f, st.relay_delay, st.phase_scans)


@jit
def phase_relay1(st, tp, pv, t, h):
    """Ideal relay around u0 (on the averaged error when noisy): Ku1 = 4B/(pi A) from the
    first harmonic A of the error, the relay period, the limit-cycle delay."""
    s = _error_signal(st, pv)
    s_f = _filtered(st, s)
    previous = st.relay_out
    st.relay_out = ideal_relay(_relay_input(st, s_f), previous, tp.relay_amplitude,
                               st.hysteresis)
    switched = previous != 0.0 and st.relay_out != previous
    lc_delay_update(st.lc, -st.plant_sign * s_f, switched, st.tune_scans, h)
    limit = tp.cycle_timeout_factor * st.pretest_duration
    cycles_before = st.cycle[CY_N]
    fault = _cycle(st, tp, s, s, s_f, t, h, st.hysteresis, _filtered_noise(st), limit)
    few = st.cycle[CY_N] >= 1.0 and st.cycle[CY_P_LAST] < SCANS_PER_PERIOD * h
    if fault == ErrorId.SAMPLE_TIME_TOO_COARSE and few and _delay_the_relay(st, h) == 1:
        return Phase.RELAY1  # (cycles of fewer scans than the bias test and the paper
        # profile's period_tol need, of a process the pretest resolved)
    if fault != 0:
        return _fail(st, fault)
    short = _short_settled(st, tp, cycles_before, SHORT_CYCLES_NOISY)
    if st.cycle[CY_CONVERGED] == 1.0:
        if actuator_limited(tp, 0.5 * st.cycle[CY_PERIOD]):  # (autotuner.conditioning)
            return _fail(st, ErrorId.ACTUATOR_LIMITED)
        if not (st.cycle[CY_AMPLITUDE] > 0.0 and st.cycle[CY_PERIOD] >= MIN_PERIOD_SCANS * h):
            if _delay_the_relay(st, h) == 1:
                return Phase.RELAY1
            st.period1_relay = st.cycle[CY_PERIOD]  # a cycle of a few scans: no -180 deg point
            st.recommended_sample_time = _sample_time_limit(st, h, h)
            return _fail(st, ErrorId.SAMPLE_TIME_TOO_COARSE)
        st.amplitude1 = st.cycle[CY_AMPLITUDE]
        st.Ku1 = ultimate_gain(tp.relay_amplitude, st.amplitude1)
        st.period1_relay = st.cycle[CY_PERIOD]
        st.slope1 = tp.sat_slope_factor * st.Ku1
        st.slope_steps = 0
        lc = st.lc[LC_DELAY] - _filter_delay(st, h)
        st.limit_cycle_delay = lc if lc > 0.0 else math.nan  # noise can fake a reversal
        _start_cycles(st)
        if short == 1:  # no saturation relay: w1 from the relay period (the refinement
            st.period1 = st.period1_relay  # corrects it in the relay loop)
            return _defer_second_experiment(st)
        return Phase.SAT_RELAY1
    return Phase.RELAY1


@inline
def _keep_saturating(st, tp, cycles_before, slope):
    """The slope for the next scan: raised by SLOPE_STEP (and the cycles counted anew) when a
    cycle just ended with its amplitude inside the linear zone B / slope. The relay then
    never saturates: the loop is linear and below its critical gain, so the oscillation
    decays. The ideal relay's Ku1 = 4B/(pi A) is low on a lag-dominant process (its hysteresis
    and the scan hold its cycles short of -180 deg), so 1.15 Ku1 can fall below Ku."""
    c = st.cycle
    if c[CY_N] > cycles_before and c[CY_N] >= 2.0 and st.slope_steps < MAX_SLOPE_STEPS:
        if c[CY_A_LAST] < tp.relay_amplitude / slope:
            st.slope_steps += 1
            _start_cycles(st)
            return slope * SLOPE_STEP
    return slope


@jit
def phase_sat_relay1(st, tp, pv, t, h):
    """Saturation relay of slope 1.15*Ku1 (on the averaged error when noisy, a pure delay the
    closed form accounts for): the accurate phase-crossover frequency w1."""
    s = _error_signal(st, pv)
    s_f = _filtered(st, s)
    st.relay_out = saturation_relay(_relay_input(st, s_f), st.slope1, tp.relay_amplitude)
    limit = CYCLE_BUDGET * (tp.max_cycles + 2) * st.period1_relay
    cycles_before = st.cycle[CY_N]
    fault = _cycle(st, tp, s, s, s_f, t, h, st.hysteresis, _filtered_noise(st), limit)
    if fault != 0:
        return _fail(st, fault)
    st.slope1 = _keep_saturating(st, tp, cycles_before, st.slope1)
    if st.cycle[CY_CONVERGED] == 1.0:
        st.period1 = st.cycle[CY_PERIOD]
        return _start_second_experiment(st, tp)
    return Phase.SAT_RELAY1


@inline
def _defer_second_experiment(st):
    """Short profile: the record so far (the pretest's step, the relay cycles) may already
    hold what the second experiment measures, its -90 deg point being low-frequency
    information like the step response. The model is computed and fitted to that record
    with the output back at u0 (the test goes on recording); the fit then decides
    (_second_experiment_needed)."""
    st.omega1 = 2.0 * math.pi / st.period1
    st.second_skipped = 1
    st.oe_info[OE_LIMIT] = max(1.0, float(fit_blocks(st.oe_info)))
    return _end_experiment(st)


@inline
def _second_experiment_needed(st, tp):
    """After the fit of a deferred record: 0 when the best candidate explains it to the
    noise floor, mean square residual per block at most SKIP_NOISE_RATIO times the block
    mean's noise (white noise sigma^2 / scans per block, and the quantization's LSB^2/12) plus
    (SKIP_MISMATCH |K B|)^2; then the record holds what the second experiment would add.
    Else 1: the process has more than the SOPDT form in it, or the first experiment's cycles
    are too small against the noise (SKIP_CYCLE_NOISE), and the second experiment's
    low-frequency point is measured."""
    if not st.amplitude1 >= SKIP_CYCLE_NOISE * st.noise_std:
        return 1  # cycles in the noise: their shape pins no dead time, the -90 deg point does
    best = -math.inf
    for i in range(N_CANDIDATES):
        f = st.cand_fit[i]
        if f > best:
            best = f
    n = fit_blocks(st.oe_info)
    if not (n > 0 and math.isfinite(best)):
        return 1
    mean_square = st.oe_fit[FIT_SST] * (1.0 - 0.01 * best) ** 2 / n
    lsb = pv_lsb(st, LSB_EVIDENCE)
    floor = st.noise_std * st.noise_std / st.oe_info[OE_DECIM] + lsb * lsb / 12.0
    mismatch = SKIP_MISMATCH * st.K_pretest * tp.relay_amplitude
    return 0 if mean_square <= SKIP_NOISE_RATIO * floor + mismatch * mismatch else 1


@inline
def _start_second_experiment(st, tp):
    """w1 from period1; the second experiment starts from where the first left the loop.
    The first loop's cycle goes on for a while and integrates to a ripple of A1 P1 / (2 pi)
    on z: in the short profile, the relay's first switch waits until z leaves that band, so
    the ripple does not start a cycle at the first experiment's period."""
    st.omega1 = 2.0 * math.pi / st.period1
    _start_cycles(st)
    st.bias_recounts = 0
    st.integrator = 0.0
    st.ripple_band = 0.0
    if tp.profile == Profile.SHORT:
        st.ripple_band = st.amplitude1 * st.period1_relay / (2.0 * math.pi)
    return Phase.RELAY2


@inline
def _integrated_error(st, pv, h):
    st.integrator += _error_signal(st, pv) * h
    return st.integrator


@inline
def _integral_noise(st, h):
    """Noise of the integrated error over a cycle: sigma * sqrt(h * P1)."""
    return st.noise_std * math.sqrt(h * st.period1_relay)


@inline
def _relay2_hysteresis(st, h):
    """The second experiment's relay hysteresis: 3 times the integrated error's noise."""
    return 3.0 * _integral_noise(st, h)


@inline
def _undoes_recentring(st, tp):
    """Whether relay2's settled biased cycles show that relay1's re-centring (u_bias) took a
    transient's bias for a load: the integrator holds the mean error at 0, so their mean
    relay output is the loop's whole offset, and it cancels u_bias to within
    DISTURBANCE_BIAS B (a dead-time dominant process's relay1 half periods are the dead
    time whatever the centre, and its cycles hide the offset)."""
    left = abs(st.u_bias + st.cycle_bias)
    return st.u_bias != 0.0 and left <= DISTURBANCE_BIAS * tp.relay_amplitude


@inline
def _delay_relay2(st, h, cycles_before):
    """1 when relay2, a cycle of it just ended in fewer than MIN_PERIOD_SCANS scans, starts
    again with its input delayed by RELAY_DELAY_SCANS: after relay1 needed the delay
    (_delay_the_relay), the process with the integrator has no -180 deg point either (its
    phase stays above -90 deg). Else 0 (and once delayed, 0)."""
    sampled = st.cycle[CY_N] > cycles_before and _on_the_sampling(st.cycle, h)
    if not (sampled and st.relay_delay > 0 and st.relay2_delay == 0):
        return 0
    st.relay2_delay = RELAY_DELAY_SCANS
    st.second_delay = RELAY_DELAY_SCANS * h
    st.delay_ring[:] = 0.0
    _start_cycles(st)
    return 1


@inline
def _relay2_input(st, z):
    """relay2's input: the integrated error, delayed by relay2_delay scans."""
    return delayed(st.delay_ring, z, st.relay2_delay, st.phase_scans)


@jit
def phase_relay2(st, tp, pv, t, h):
    """Ideal relay on the integrated error (loop phase -90 deg lower): Ku2 of G/s. With noise
    the relay and the crossings get a hysteresis of 3 times the integrated noise; until its
    first switch, also the ripple band (_start_second_experiment)."""
    z = _integrated_error(st, pv, h)
    noise = _integral_noise(st, h)
    eps = max(_relay2_hysteresis(st, h), st.ripple_band)
    previous = st.relay_out
    st.relay_out = ideal_relay(_relay2_input(st, z), previous, tp.relay_amplitude, eps)
    if st.relay_out != previous:
        st.ripple_band = 0.0
    limit = CYCLE_BUDGET * (tp.max_cycles + 2) * SECOND_PERIOD_RATIO * st.period1_relay
    limit = max(limit, tp.cycle_timeout_factor * st.pretest_duration)
    cycles_before = st.cycle[CY_N]
    fault = _cycle(st, tp, z, _error_signal(st, pv), z, t, h, eps, noise, limit)
    if fault != ErrorId.LOAD_DISTURBANCE and _delay_relay2(st, h, cycles_before) == 1:
        return Phase.RELAY2  # (an excursion beyond the load band still ends the test)
    if fault != 0:
        return _fail(st, fault)
    short = _short_settled(st, tp, cycles_before, SHORT_CYCLES_RELAY2_NOISY)
    if short == -1:  # biased cycles: the integrator's own transient, or a load step
        if st.bias_recounts >= tp.max_disturbance_retries:
            return _fail(st, _named(st, h, ErrorId.LOAD_DISTURBANCE))
        st.bias_recounts += 1  # the transient's bias decays, a load's stays: count anew
        if _undoes_recentring(st, tp):
            st.u_bias = 0.0
        cycle_reset(st.cycle)
    if st.cycle[CY_CONVERGED] == 1.0:
        st.amplitude2 = st.cycle[CY_AMPLITUDE]
        st.Ku2 = ultimate_gain(tp.relay_amplitude, st.amplitude2)
        st.period2_relay = st.cycle[CY_PERIOD]
        st.slope2 = tp.sat_slope_factor * st.Ku2
        st.slope_steps = 0
        _start_cycles(st)
        if short == 1:  # no saturation relay (see relay 1)
            st.period2 = st.period2_relay
            return _end_experiment(st)
        return Phase.SAT_RELAY2
    return Phase.RELAY2


@jit
def phase_sat_relay2(st, tp, pv, t, h):
    """Saturation relay of slope 1.15*Ku2 on the integrated error: the -90 deg frequency w2."""
    z = _integrated_error(st, pv, h)
    st.relay_out = saturation_relay(_relay2_input(st, z), st.slope2, tp.relay_amplitude)
    limit = CYCLE_BUDGET * (tp.max_cycles + 2) * st.period2_relay
    noise = _integral_noise(st, h)
    eps = _relay2_hysteresis(st, h)
    cycles_before = st.cycle[CY_N]
    fault = _cycle(st, tp, z, _error_signal(st, pv), z, t, h, eps, noise, limit)
    if fault != 0:
        return _fail(st, fault)
    st.slope2 = _keep_saturating(st, tp, cycles_before, st.slope2)
    if st.cycle[CY_CONVERGED] == 1.0:
        st.period2 = st.cycle[CY_PERIOD]
        return _end_experiment(st)
    return Phase.SAT_RELAY2


@inline
def _end_experiment(st):
    st.omega2 = 2.0 * math.pi / st.period2 if st.second_skipped == 0 else math.nan
    st.relay_out = 0.0
    return Phase.COMPUTE


@inline
def model_form(a, b):
    """Overdamped, critically damped or underdamped, from the discriminant b^2 - 4a."""
    disc = b * b - 4.0 * a
    if abs(disc) <= 1e-9 * b * b:
        return ModelForm.CRITICAL
    return ModelForm.OVERDAMPED if disc > 0.0 else ModelForm.UNDERDAMPED


@jit
def _fit_record(st, tp, w1, w2, h):
    """Fit K and theta to the recorded pretest (a and b from the closed form with w1, w2);
    returns theta (NaN on failure) and, after a pretest that timed out unsettled
    (PRETEST_UNSETTLED), updates K: a settled pretest's averaged tail is the finer gain,
    which a gain fitted with the closed form's a and b trades for the shape of the rise of a
    higher-order process. The fit depends on w1 and w2 alone: with
    the frequencies of the last fit it is that fit; after a first fit, the search starts
    from its theta (w1, w2 change little between refinement iterations)."""
    if w1 == st.record_w1 and w2 == st.record_w2:
        return st.record_theta
    theta_max = (st.record_scans - st.edge_scan) * h
    theta, _, gain = refit_pretest(
        st.record, st.record_info, h, st.step_scan, st.edge_scan, w1, w2,
        (st.filter_delay, st.second_delay), theta_max, st.record_theta,
    )
    st.record_theta = theta
    st.record_w1 = w1
    st.record_w2 = w2
    K = gain / (st.step_sign * tp.relay_amplitude)
    if not (theta > 0.0 and K * st.plant_sign > 0.0):
        st.record_w1 = math.nan  # nothing to reuse
        return math.nan
    if st.pretest_predicted == PRETEST_UNSETTLED:
        st.K = K
    return theta


@jit
def _closed_form(st, theta):
    """The closed-form model for dead time theta; 0 if a or b is not positive."""
    st.theta = theta
    st.rtheta = theta
    st.a, st.b = solve_ab(theta, st.omega1, st.omega2, st.filter_delay, st.second_delay)
    if not (st.a > 0.0 and st.b > 0.0):
        return 0
    st.form = model_form(st.a, st.b)
    st.T1, st.T2 = time_constants(st.a, st.b)
    return 1


@jit
def phase_compute(st, tp, pv, t, h):
    """Closed form from the pretest dead time: a and b, T1 and T2; the critically damped
    model (its theta_c caps the dead time in the refinement)."""
    st.relay_out = 0.0
    st.Tm, st.theta_c = critically_damped(abs(st.K), st.Ku1, st.omega1)
    st.theta_c -= st.filter_delay  # the first loop's filter delay is not the plant's
    st.theta_source = THETA_PRETEST
    theta = st.dead_time
    st.record_theta = math.nan  # no fit yet: the first is a full search
    st.record_w1 = math.nan
    st.amplitude_slope = math.nan
    st.refine_iter = 0
    st.refined = 0
    if st.second_skipped == 1:  # one frequency: the closed form from K and the ultimate point
        return _one_point_model(st, theta)  # (the record fit takes the dead time)
    if st.noise_std > 0.0:  # the timer is late with noise: fit the recorded pretest
        theta = _fit_record(st, tp, st.omega1, st.omega2, h)
        st.theta_source = THETA_STEP_FIT
    if not (theta > 0.0 and _closed_form(st, theta) == 1):
        st.form = ModelForm.NONE
        if tp.record_fit == 1:  # the record fit still finds the model that fits
            return Phase.FIT
        if not theta > 0.0:  # a dead time below one scan (or none)
            return _fail(st, _named(st, h, ErrorId.MEASUREMENTS_INCONSISTENT))
        return _fail(st, ErrorId.MEASUREMENTS_INCONSISTENT)
    st.omega1_eff = st.omega1
    st.omega2_eff = st.omega2
    st.theta_move = math.inf
    st.theta_tol = FIT_TOL * h
    return Phase.REFINE if tp.refine == 1 else _after_refine(tp)


@jit
def _one_point_model(st, theta):
    """Without the second experiment: a and b through the relay's -180 deg point for the
    measured dead time (autotuner.identify.solve_ab_ultimate); the record fit starts from
    the best of it and the critically damped model."""
    st.theta = theta
    st.rtheta = theta
    st.a, st.b = solve_ab_ultimate(st.K, theta, st.omega1, st.Ku1, st.filter_delay)
    st.form = ModelForm.NONE
    if st.a > 0.0 and st.b > 0.0:
        st.form = model_form(st.a, st.b)
        st.T1, st.T2 = time_constants(st.a, st.b)
    return Phase.FIT


@inline
def _after_refine(tp):
    return Phase.FIT if tp.record_fit == 1 else Phase.TUNE


@inline
def _refine_again(st, tp):
    return _after_refine(tp) if st.refine_iter >= tp.refine_max_iter else Phase.REFINE


@inline
def _relative_gap(measured, model):
    return abs(measured / model - 1.0) if model > 0.0 else math.inf


@inline
def _dead_time_rule(st, tp, amplitude_model):
    """Limit-cycle-delay rule, judged once on the first model; 1 when theta changed.

    The ideal-relay cycle's amplitude is measured but not used by the closed form. If the
    model (pretest dead time) misses it by more than mismatch_tol (plus what the noise
    explains), the process has lag the SOPDT form does not hold: the limit-cycle delay becomes
    the dead time, capped at theta_c, and the closed form is recomputed with it."""
    st.high_order = 0
    allowance = 3.0 * _filtered_noise(st) / st.amplitude1
    if not _relative_gap(st.amplitude1, amplitude_model) > tp.mismatch_tol + allowance:
        return 0
    st.high_order = 1
    theta = st.limit_cycle_delay
    source = THETA_LIMIT_CYCLE
    if theta > st.theta_c:
        theta = st.theta_c
        source = THETA_CRITICAL_CAP
    if not theta > st.dead_time:
        return 0
    st.theta_source = source
    if _closed_form(st, theta) == 0:
        st.form = ModelForm.NONE
        if tp.record_fit == 0:
            st.error_id = ErrorId.MEASUREMENTS_INCONSISTENT
    st.omega1_eff = st.omega1
    st.omega2_eff = st.omega2
    return 1


@inline
def _relay_amplitude(st, tp, theta, h):
    """The model's ideal-relay cycle amplitude for dead time theta (a, b from the closed form
    with the effective frequencies)."""
    a, b = solve_ab(theta, st.omega1_eff, st.omega2_eff, st.filter_delay, st.second_delay)
    if not (a > 0.0 and b > 0.0):
        return math.nan
    _, amplitude = model_cycle(
        st.K, theta, a, b, h, Loop.RELAY, 0.0, tp.relay_amplitude, st.hysteresis,
        st.filter_scans, st.period1_relay, tp, st,
    )
    return amplitude


@inline
def _amplitude_dead_time(st, tp, a, b, h, amplitude_now):
    """Dead time at which the model reproduces the measured ideal-relay amplitude: one
    Newton step from the current theta (the amplitude grows about 1 % per 0.1 s of theta).
    It pins theta independently of the recorded pretest. The amplitude's slope against
    theta is a secant taken once, at the first theta: the refinement moves theta by a few
    per cent, over which the slope is nearly constant. ``amplitude_now``: the model's
    amplitude at the current theta and frequencies when already simulated, else NaN."""
    theta = st.rtheta
    a0 = amplitude_now
    if math.isnan(a0):
        a0 = _relay_amplitude(st, tp, theta, h)
    if not st.amplitude_slope > 0.0:
        step = max(AMPLITUDE_STEP * theta, 2.0 * h)
        a1 = _relay_amplitude(st, tp, theta + step, h)
        st.amplitude_slope = (a1 - a0) / step
    slope = st.amplitude_slope
    if not slope > 0.0:
        return math.nan
    move = (st.amplitude1 - a0) / slope
    return theta + max(-0.5 * theta, min(0.5 * theta, move))


@inline
def _combined_dead_time(theta_record, theta_amplitude):
    """Mean of the two independent estimates of a noisy process (either alone if the other
    failed)."""
    if theta_record > 0.0 and theta_amplitude > 0.0:
        return 0.5 * (theta_record + theta_amplitude)
    if theta_record > 0.0:
        return theta_record
    return theta_amplitude


@jit
def phase_refine(st, tp, pv, t, h):
    """One refinement iteration per scan: simulate the model in the experiment's loops (the
    first iteration also applies the dead-time rule) and shift the effective frequencies by
    the period mismatch."""
    st.relay_out = 0.0
    a, b = solve_ab(st.rtheta, st.omega1_eff, st.omega2_eff, st.filter_delay, st.second_delay)
    if not (a > 0.0 and b > 0.0):
        return _after_refine(tp)
    st.refine_iter += 1
    B = tp.relay_amplitude
    amplitude_now = math.nan  # the model's relay amplitude at this theta, a and b
    if st.refine_iter == 1:
        _, amplitude_now = model_cycle(
            st.K, st.rtheta, a, b, h, Loop.RELAY, 0.0, B, st.hysteresis, st.filter_scans,
            st.period1_relay, tp, st,
        )
        st.amplitude1_model = amplitude_now
        if _dead_time_rule(st, tp, amplitude_now) == 1:
            if st.error_id != ErrorId.NONE:
                return Phase.IDLE
            return Phase.FIT if st.form == ModelForm.NONE else Phase.REFINE
    if st.theta_source == THETA_STEP_FIT:
        theta = _combined_dead_time(
            _fit_record(st, tp, st.omega1_eff, st.omega2_eff, h),
            _amplitude_dead_time(st, tp, a, b, h, amplitude_now),
        )
        move = abs(theta - st.rtheta)
        if theta > 0.0 and move > st.theta_tol:
            stalled = move >= JITTER_RATIO * st.theta_move
            if stalled and move <= JITTER_MAX * h:
                st.theta_tol = move  # jitter, not convergence: keep theta, go on
            else:
                if stalled:  # overshooting steps: halve them (settles a 2-cycle)
                    theta = 0.5 * (st.rtheta + theta)
                    move *= 0.5
                st.rtheta = theta
                st.theta_move = move
                return _refine_again(st, tp)
        st.theta_move = math.inf  # the frequencies move, and the dead time with them
    if tp.profile == Profile.SHORT:  # the ideal-relay cycles (no saturation relays ran)
        p1, _ = model_cycle(
            st.K, st.rtheta, a, b, h, Loop.RELAY, 0.0, B, st.hysteresis, st.filter_scans,
            st.period1, tp, st,
        )
        p2, _ = model_cycle(
            st.K, st.rtheta, a, b, h, Loop.RELAY_INTEGRAL, 0.0, B, _relay2_hysteresis(st, h),
            st.filter_scans, st.period2, tp, st,
        )
    else:
        p1, _ = model_cycle(
            st.K, st.rtheta, a, b, h, Loop.SATURATION, st.slope1, B, 0.0, st.filter_scans,
            st.period1, tp, st,
        )
        p2, _ = model_cycle(
            st.K, st.rtheta, a, b, h, Loop.SATURATION_INTEGRAL, st.slope2, B, 0.0,
            st.filter_scans, st.period2, tp, st,
        )
    if not (p1 > 0.0 and p2 > 0.0):
        return _after_refine(tp)
    w1_model = 2.0 * math.pi / p1
    w2_model = 2.0 * math.pi / p2
    mismatch = max(abs(w1_model / st.omega1 - 1.0), abs(w2_model / st.omega2 - 1.0))
    tol = tp.refine_tol
    if tp.profile == Profile.SHORT:  # an ideal relay switches on scans: its period moves in
        tol = max(tol, h / st.period1_relay)  # steps of about a scan as the model changes
    if mismatch <= tol:
        st.refined = 1
        st.ra = a
        st.rb = b
        st.rform = model_form(a, b)
        st.rT1, st.rT2 = time_constants(a, b)
        return _after_refine(tp)
    st.omega1_eff += st.omega1 - w1_model
    st.omega2_eff += st.omega2 - w2_model
    return _refine_again(st, tp)


@inline
def used_model(st, tp):
    """(K, theta, a, b, form) of the model the block tunes from: the candidate chosen by the
    record fit, else the refined model when it converged (and is chosen), else the closed
    form."""
    if tp.record_fit == 1:
        m = st.model_used
        if m == Candidate.RECORD_FIT:
            return st.fK, st.ftheta, st.fa, st.fb, st.fform
        if m == Candidate.CRITICAL:
            return st.K, st.theta_c, st.Tm * st.Tm, 2.0 * st.Tm, ModelForm.CRITICAL
        if m == Candidate.REFINED:
            return st.K, st.rtheta, st.ra, st.rb, st.rform
        return st.K, st.theta, st.a, st.b, st.form
    if st.refined == 1 and tp.tune_from_refined == 1:
        return st.K, st.rtheta, st.ra, st.rb, st.rform
    return st.K, st.theta, st.a, st.b, st.form


@inline
def _candidate(st, i):
    """(K, theta, a, b) of candidate i (NaNs where it does not exist)."""
    nan = math.nan
    if i == Candidate.CLOSED_FORM:
        if st.form == ModelForm.NONE:
            return nan, nan, nan, nan
        return st.K, st.theta, st.a, st.b
    if i == Candidate.REFINED:
        if st.refined == 0:
            return nan, nan, nan, nan
        return st.K, st.rtheta, st.ra, st.rb
    if i == Candidate.CRITICAL:
        return st.K, st.theta_c, st.Tm * st.Tm, 2.0 * st.Tm
    if st.fitted == 0:
        return nan, nan, nan, nan
    return st.fK, st.ftheta, st.fa, st.fb


@jit
def _score(st, i, h):
    """Candidate i's fit on the record [%] (stored in cand_fit; NaN without the model)."""
    K, theta, a, b = _candidate(st, i)
    st.cand_fit[i] = _record_fit_percent(st, K, theta, a, b, h)
    return st.cand_fit[i]


@inline
def _record_fit_percent(st, K, theta, a, b, h):
    """The model's fit on the record [%] (autotuner.oe_fit.fit_percent; NaN when it has no
    finite residual)."""
    sse = oe_model_sse(K, theta, a, b, st.oe_u, st.oe_y, st.oe_info, h, fit_drift(st))
    return fit_percent(sse, st.oe_fit[FIT_SST]) if sse < math.inf else math.nan


@inline
def _fit_start(st, h):
    """(theta, a, b) the record fit starts from: the best on the record of the other
    candidates and a critically damped lag of 1/w1 behind the measured dead time (a start
    that fits the record worse than that lag may end in a model with no response in it),
    and after relay 1 needed a delayed input (_delay_the_relay: its w1 is that of the loop
    with the delay, not the process's) a critically damped lag as slow as the pretest's
    step (its average residence time step_tar)."""
    theta, a, b = max(st.dead_time, h), 1.0 / (st.omega1 * st.omega1), 2.0 / st.omega1
    best = _record_fit_percent(st, st.K, theta, a, b, h)
    if math.isnan(best):
        best = -math.inf
    lag = 0.5 * (st.step_tar - theta)
    if st.relay_delay > 0 and lag > 0.0:
        f = _record_fit_percent(st, st.K, theta, lag * lag, 2.0 * lag, h)
        if f > best:
            best = f
            a, b = lag * lag, 2.0 * lag
    for i in range(N_CANDIDATES - 1):
        f = _score(st, i, h)
        if f > best:
            best = f
            _, theta, a, b = _candidate(st, i)
    return theta, a, b


@inline
def _theta_floor(st):
    """Least dead time a model may have [s]: noise-free, the timer saw no response before
    the measured dead time, so a model that answers sooner (a lead or a fast lag fitted in
    its place) would be tuned for a loop faster than the process; 0 with noise (the timer is
    late by the noise threshold) or with a quantized pv (late by the LSB)."""
    exact = st.noise_std == 0.0 and pv_lsb(st, LSB_EVIDENCE) == 0.0
    return st.dead_time if exact and st.dead_time > 0.0 else 0.0


@inline
def _start_gain_model(st, h, drift, zero, gain):
    """Start the fit of the gain model (autotuner.oe_fit) from the record fit's model, its
    lead-lag's zero placed by ``zero`` (oe_fit.ZERO_LAG_LEAD, ZERO_RHP, ZERO_LEAD or
    ZERO_SLOW_LEAD); the first start keeps the residual of the record fit's shape, its gain
    free, for the comparison; returns 0 when it cannot start."""
    if zero == ZERO_LAG_LEAD:
        st.fit_sse_free = oe_free_gain_sse(st.ftheta, st.fa, st.fb, st.oe_u, st.oe_y,
                                           st.oe_info, h, drift)
    tol = GAIN_MODEL_TOL * _block_variance(st)
    if st.noise_std == 0.0:
        tol = NOISE_FREE_GAIN_MODEL_TOL * st.oe_fit[FIT_SST]
    return oe_fit_start(st.oe_fit, st.ftheta, st.fa, st.fb, st.oe_u, st.oe_y, st.oe_info, h,
                        drift, gain, _theta_floor(st), True, tol, zero)


@inline
def _keep_better_gain_model(st, agreeing_first=False):
    """The gain model fitted last, or the one kept (gain_fit_kept) when it is no better: the
    lower residual; with ``agreeing_first`` a gain that could be taken (_gain_agrees) before
    one that could not."""
    better = st.oe_fit[FIT_SSE] < st.gain_fit_kept[FIT_SSE]
    if agreeing_first:
        last = _gain_agrees(st, st.oe_fit[FIT_K])
        if last != _gain_agrees(st, st.gain_fit_kept[FIT_K]):
            better = last
    if not better:
        st.oe_fit[:] = st.gain_fit_kept


@inline
def _gain_agrees(st, K):
    """Whether a gain model's gain K may replace the record fit's: of the plant's sign and,
    with noise, within GAIN_AGREEMENT standard errors of the pretest's."""
    close = abs(K - st.K_pretest) <= GAIN_AGREEMENT * st.K_pretest_se or st.noise_std == 0.0
    return close and K * st.plant_sign > 0.0


@inline
def _block_variance(st):
    """The white noise's variance in a record block's mean [pv^2]."""
    return st.noise_std * st.noise_std / st.oe_info[OE_DECIM]


@inline
def _gain_model_evidence(st):
    """How far the gain model in oe_fit lowers the residual of the record fit's shape (its
    gain free) [block noise variances]."""
    return (st.fit_sse_free - st.oe_fit[FIT_SSE]) / _block_variance(st)


@inline
def _gain_model_explains_more(st):
    """Whether the gain model in oe_fit explains the record beyond the SOPDT form: with
    noise by more than GAIN_MODEL_EVIDENCE block variances, noise-free by
    NOISE_FREE_GAIN_MODEL_SHARE of the residual."""
    if st.noise_std > 0.0:
        return _gain_model_evidence(st) > GAIN_MODEL_EVIDENCE
    free = st.fit_sse_free
    return (st.oe_fit[FIT_SSE] < NOISE_FREE_GAIN_MODEL_SHARE * free
            and free > NOISE_FREE_EXACT * st.oe_fit[FIT_SST])


@inline
def _take_gain_model(st):
    """The gain model's gain replaces the record fit's when the model explains the record
    better (_gain_model_explains_more) and agrees with the pretest's gain (GAIN_AGREEMENT;
    noise-free the fit held it): a process of higher order than the SOPDT, whose shape then
    comes from the gain model's step (_start_step_fit)."""
    st.K_gain_model = st.oe_fit[FIT_K]
    if _gain_model_taken(st):
        st.fK = st.K_gain_model
        st.gain_from_model = 1


@inline
def _gain_model_taken(st):
    """Whether the gain model in oe_fit gives the record fit's gain (_take_gain_model)."""
    return _gain_model_explains_more(st) and _gain_agrees(st, st.oe_fit[FIT_K])


@inline
def _start_step_fit(st, h):
    """Start the SOPDT fit to the gain model's unit step response (gain held at 1), from the
    SOPDT with the same Tar and s^2 coefficient of the denominator (the numerator's zero
    counted in Tar only); 0 if it cannot start."""
    st.step_gain = 1.0
    st.step_dt = gain_model_step(st.oe_fit, st.step_u, st.step_y, st.step_info)
    if not st.step_dt > 0.0:
        return 0
    fit = st.oe_fit
    theta, a, b = fit[FIT_THETA], math.exp(fit[FIT_LNA]), math.exp(fit[FIT_LNB])
    c, d = gain_model_lead_lag(fit)
    e = gain_model_further_lag(fit)
    b0 = b + d + e - c if b + d + e - c > 0.0 else b
    return oe_fit_start(st.step_fit, theta, a + b * (d + e) + d * e, b0, st.step_u,
                        st.step_y, st.step_info, st.step_dt, False, 1.0, _theta_floor(st))


@inline
def _fit_scan(fit, ubuf, ybuf, info, h, drift, gain, tp):
    """A scan's Levenberg-Marquardt steps of ``fit`` (autotuner.oe_fit.oe_fit_step): as many
    as the work of one step on FIT_STEP_BLOCKS blocks allows, or one on a deferred record
    (the scans the fit takes hold the output at u0 before the second experiment); 1 once
    the fit is done."""
    steps = 1
    if info[OE_LIMIT] == 0.0:
        steps = max(1, FIT_STEP_BLOCKS // max(fit_blocks(info), 1))
    for _ in range(steps):
        if oe_fit_step(fit, ubuf, ybuf, info, h, drift, gain, tp.fit_max_iter) == 1:
            return 1
    return 0


@inline
def _step_fit_scan(st, tp):
    """A scan's steps of the step fit (_fit_scan); once done, its model is the record fit's
    (with the gain model's gain) when it follows the step (STEP_FIT_MAX_RESIDUAL). A fit held at
    the dead-time floor (_theta_floor) then fits again without it (STAGE_FLOORLESS): a lead's
    step is approximated better by a shorter dead time, and the floored model stays the
    alternative the tuning is checked on (st.floored, phase_tune). The approximation taken is
    then fitted in the index's norm (_start_index_norm). Returns 1 when done."""
    sf = st.step_fit
    gain = math.nan if st.fit_stage == STAGE_INDEX_NORM else 1.0
    if _fit_scan(sf, st.step_u, st.step_y, st.step_info, st.step_dt, False, gain, tp) == 0:
        return 0
    theta, a, b = sf[FIT_THETA], math.exp(sf[FIT_LNA]), math.exp(sf[FIT_LNB])
    if st.fit_stage == STAGE_INDEX_NORM:
        return _index_norm_round(st, theta, a, b, sf[FIT_K])
    if sf[FIT_SSE] <= STEP_FIT_MAX_RESIDUAL * sf[FIT_SST] and theta >= 0.0:
        if st.fit_stage == STAGE_FLOORLESS and not theta < st.floored[0]:
            return _start_index_norm(st)  # no shorter dead time: the floored model stands
        st.ftheta, st.fa, st.fb = theta, a, b
        st.fform = model_form(a, b)
        st.step_approx = 1
        floor = _theta_floor(st)
        if st.fit_stage == STAGE_STEP and floor > 0.0 and theta <= floor * (1.0 + FLOOR_HELD):
            st.floored[0], st.floored[1], st.floored[2] = theta, a, b
            st.fit_stage = STAGE_FLOORLESS
            if oe_fit_start(sf, theta, a, b, st.step_u, st.step_y, st.step_info,
                            st.step_dt, False, 1.0, 0.0) == 1:
                return 0
            st.floored[:] = math.nan
        return _start_index_norm(st)
    return 1


@inline
def _start_index_norm(st):
    """Start the fit of the step approximation in the index's norm (sum of |error|, the norm
    of I): reweighted least squares from the approximation taken, its gain free, its dead
    time at the floor or above unless it is already below it (STAGE_INDEX_NORM); returns 1
    when it cannot start (the approximation stands)."""
    st.fit_stage = STAGE_INDEX_NORM
    st.step_rounds = 0
    st.step_norm = step_index_reweight(st.ftheta, st.fa, st.fb, 1.0, st.step_u, st.step_y,
                                       st.step_info, st.step_dt)
    if not math.isfinite(st.step_norm):
        return 1
    floor = _theta_floor(st)
    return _start_index_round(st, st.ftheta, st.fa, st.fb, floor if st.ftheta >= floor else 0.0)


@inline
def _start_index_round(st, theta, a, b, theta_min):
    """Start a round of the reweighted fit from (theta, a, b), its gain free, the dead time
    at theta_min [s] or above, on the weights step_index_reweight wrote last; returns 1 when
    it cannot start (the approximation stands)."""
    return 1 - oe_fit_start(st.step_fit, theta, a, b, st.step_u, st.step_y, st.step_info,
                            st.step_dt, False, math.nan, theta_min)


@inline
def _index_norm_round(st, theta, a, b, k):
    """After a round of the reweighted fit: its model (gain k times the gain model's) replaces
    the approximation when it lowers the index's norm, and the next round starts from it
    with the weights of its residual, up to INDEX_NORM_ROUNDS rounds or until a round lowers
    the norm by at most INDEX_NORM_TOL of it; returns 1 when done."""
    norm = step_index_reweight(theta, a, b, k, st.step_u, st.step_y, st.step_info,
                               st.step_dt)
    if not (norm < st.step_norm and k > 0.0 and theta >= 0.0):
        return 1
    gained = st.step_norm - norm > INDEX_NORM_TOL * st.step_norm
    st.step_norm = norm
    st.ftheta, st.fa, st.fb = theta, a, b
    st.fform = model_form(a, b)
    st.step_gain = k
    st.fK = st.K_gain_model * k
    st.step_rounds += 1
    if not gained or st.step_rounds >= INDEX_NORM_ROUNDS:
        return 1
    return _start_index_round(st, theta, a, b, st.step_fit[FIT_THETA_MIN])


@jit
def phase_fit(st, tp, pv, t, h):
    """The model fitted to the whole recorded test (output error, Levenberg-Marquardt steps,
    as many a scan as _fit_scan allows), then the candidate that fits the record best is
    chosen for tuning.

    The fit holds the pretest's gain (not the noisy pretest refit's, which depends on the
    closed form's a and b), unless autotuner.conditioning.fit_gain frees it. With noise a
    second fit, from the first's result, fits the gain too. After a pretest that timed out
    before its tail settled (PRETEST_UNSETTLED) its gain replaces the pretest's when it fits
    the freeze and the pretest (where the record shows the static response) better; after a
    settled one, when it is within GAIN_AGREEMENT standard errors of the pretest's: a gain
    fitted to a high-order process trades the static gain for the shape of the cycles. With
    noise, the gain model follows from three starts, the third's gain held at the one taken
    without it, the best kept and refitted with a further lag, its gain free (STAGE_LAG_LEAD
    to STAGE_FURTHER_LAG: _start_gain_model, _take_gain_model), and when its gain is taken
    the SOPDT fit to its step (STAGE_STEP: _start_step_fit, _step_fit_scan), refitted in the
    index's norm (STAGE_INDEX_NORM), gives the record fit's model. Noise-free the same
    stages follow the first fit (not on a deferred record), the gain held at the pretest's
    exact one, and the gain model's shape is taken when it explains the record beyond the
    SOPDT form (_gain_model_explains_more)."""
    st.relay_out = 0.0
    if st.phase_scans > 1 and st.fit_stage >= STAGE_STEP:
        if _step_fit_scan(st, tp) == 0:
            return Phase.FIT
        return _choose_model(st, tp, t, h)
    fit = st.oe_fit
    drift = fit_drift(st)  # (autotuner.conditioning)
    gain = fit_gain(st, tp) if st.fit_stage == STAGE_HELD or st.noise_std == 0.0 else (
        st.gain_model_gain)
    if st.phase_scans == 1:
        st.fitted = 0
        st.fit_stage = STAGE_HELD
        st.gain_from_model = 0
        st.step_approx = 0
        st.floored[:] = math.nan
        st.K_gain_model = st.gain_model_gain = math.nan
        st.lsb_gain_held = 0
        gain = fit_gain(st, tp)
        fit[FIT_SST] = oe_sst(st.oe_y, st.oe_info)  # the scores' reference
        theta, a, b = _fit_start(st, h)
        if oe_fit_start(fit, theta, a, b, st.oe_u, st.oe_y, st.oe_info, h, drift, gain,
                        _theta_floor(st)) == 1:
            return Phase.FIT
    elif _fit_scan(fit, st.oe_u, st.oe_y, st.oe_info, h, drift, gain, tp) == 0:
        return Phase.FIT
    if st.fit_stage == STAGE_LAG_LEAD:  # the gain model from its first start; from the
        # others and with the further lag only when the first shows more in the record than
        # the SOPDT form
        st.gain_fit_kept[:] = fit
        st.fit_stage = STAGE_RHP if _gain_model_explains_more(st) else STAGE_FURTHER_LAG
        if st.fit_stage == STAGE_RHP and _start_gain_model(st, h, drift, ZERO_RHP,
                                                           gain) == 1:
            return Phase.FIT
    if st.fit_stage == STAGE_RHP:  # the better of the two, then from the third start, its
        # gain held (with noise at the gain taken without it: a free gain trades the gain
        # for the lead; not on a deferred record, whose fit takes no gain model's shape)
        _keep_better_gain_model(st)
        st.gain_fit_kept[:] = fit
        st.fit_stage = STAGE_LEAD
        if st.noise_std > 0.0:
            taken = fit[FIT_K] if _gain_model_taken(st) else st.fK
            full = st.fitted == 1 and st.oe_info[OE_LIMIT] == 0.0
            st.gain_model_gain = taken if full else math.nan
            gain = st.gain_model_gain
        startable = st.noise_std == 0.0 or not math.isnan(gain)
        # (noise-free from a lag slower than the fit's; with noise that start took right-
        # half-plane zeros whose own fit had stopped short of the noise floor for leads)
        lead = ZERO_SLOW_LEAD if st.noise_std == 0.0 else ZERO_LEAD
        if startable and _start_gain_model(st, h, drift, lead, gain) == 1:
            return Phase.FIT
    if st.fit_stage == STAGE_LEAD:  # the best of the three, refitted with the further lag,
        st.gain_model_gain = math.nan  # its gain free again
        gain = math.nan if st.noise_std > 0.0 else gain
        _keep_better_gain_model(st)
        st.gain_fit_kept[:] = fit
        st.fit_stage = STAGE_FURTHER_LAG
        if fit[FIT_SSE] < math.inf and oe_fit_add_lag(fit, st.oe_u, st.oe_y, st.oe_info, h,
                                                      drift, gain) == 1:
            return Phase.FIT
    if st.fit_stage == STAGE_FURTHER_LAG:  # (a refit that departs from the gain the lead
        # start held is no better than the lead's fit)
        _keep_better_gain_model(st, True)
        if fit[FIT_SSE] < math.inf:
            _take_gain_model(st)
    elif fit[FIT_DONE] == 1.0 and fit[FIT_SSE] < math.inf:
        K = fit[FIT_K]
        a, b = math.exp(fit[FIT_LNA]), math.exp(fit[FIT_LNB])
        held = st.fit_stage == STAGE_HELD
        quantized_free = held and math.isnan(gain) and pv_lsb(st, LSB_EVIDENCE) > 0.0
        if quantized_free and tp.actuator_backlash == 0.0 and not lsb_gain_agrees(st, tp, K):
            st.lsb_gain_held = 1  # fitted again from there, the pretest's gain held
            if oe_fit_start(fit, fit[FIT_THETA], a, b, st.oe_u, st.oe_y, st.oe_info, h,
                            drift, fit_gain(st, tp), _theta_floor(st)) == 1:
                return Phase.FIT
        # the gain is static: judged on the freeze and the pretest, before the falling edge
        pretest_sse = oe_segment_sse(K, fit[FIT_Y0], fit[FIT_THETA], a, b, st.oe_u, st.oe_y,
                                     st.oe_info, h, st.edge_scan)
        # a free gain: after an unsettled pretest when it fits the static response better,
        # after a settled one when it agrees with the pretest's (a process of the SOPDT
        # form: the whole record's gain is the finer estimate), not when it departs (a
        # high-order process's fit trades the static gain for the shape of the cycles)
        if st.pretest_predicted == PRETEST_UNSETTLED:
            better = held or pretest_sse < st.fit_sse_held
        else:
            better = held or abs(K - st.K_pretest) <= GAIN_AGREEMENT * st.K_pretest_se
        if better and K * st.plant_sign > 0.0 and fit[FIT_THETA] >= 0.0:
            st.fK, st.ftheta, st.fa, st.fb = K, fit[FIT_THETA], a, b
            st.fform = model_form(a, b)
            st.fitted = 1
            if held:
                st.fit_sse_held = pretest_sse
    if (st.fit_stage == STAGE_HELD and st.noise_std > 0.0 and st.fitted == 1
            and not math.isnan(gain)):
        st.fit_stage = STAGE_FREE
        if oe_fit_start(fit, st.ftheta, st.fa, st.fb, st.oe_u, st.oe_y, st.oe_info, h, drift,
                        math.nan, _theta_floor(st)) == 1:
            return Phase.FIT
    noise_free = (st.fit_stage == STAGE_HELD and st.noise_std == 0.0 and not math.isnan(gain)
                  and st.oe_info[OE_LIMIT] == 0.0)
    if (st.fit_stage == STAGE_FREE or noise_free) and st.fitted == 1:
        st.fit_stage = STAGE_LAG_LEAD
        if _start_gain_model(st, h, drift, ZERO_LAG_LEAD, gain) == 1:
            return Phase.FIT
    # (not on a deferred record: whether the SOPDT explains it decides the second experiment)
    if (st.fit_stage == STAGE_FURTHER_LAG and st.gain_from_model == 1
            and st.oe_info[OE_LIMIT] == 0.0):
        st.fit_stage = STAGE_STEP
        if _start_step_fit(st, h) == 1:
            return Phase.FIT
    return _choose_model(st, tp, t, h)


@inline
def _choose_model(st, tp, t, h):
    """The candidate to tune from: the best on the record (noise-free none with a dead time
    below the measured one), or the record fit's model when it is the gain model's step
    approximation (the gain model explains the record better than any SOPDT); then TUNE, or
    the deferred second experiment."""
    best = -math.inf
    st.model_used = -1
    floor = _theta_floor(st)
    for i in range(N_CANDIDATES):
        f = _score(st, i, h)
        if f > best and not _candidate(st, i)[1] < floor:
            best = f
            st.model_used = i
    if st.step_approx == 1:
        st.model_used = Candidate.RECORD_FIT
    if st.model_used < 0:  # nothing scored (no record): the refined model, else the closed form
        if st.refined == 1:
            st.model_used = Candidate.REFINED
        elif st.form != ModelForm.NONE:
            st.model_used = Candidate.CLOSED_FORM
        else:
            return _fail(st, ErrorId.MEASUREMENTS_INCONSISTENT)
    if st.oe_info[OE_LIMIT] > 0.0:  # a deferred second experiment: decided on this fit
        st.oe_info[OE_LIMIT] = 0.0
        if _second_experiment_needed(st, tp) == 1:
            st.second_skipped = 0  # compute and fit were part of the first experiment
            st.phase_end[Phase.RELAY1] = t
            for ph in (Phase.COMPUTE, Phase.FIT):  # (they run again after the experiment)
                st.phase_start[ph] = math.nan
                st.phase_end[ph] = math.nan
            return _start_second_experiment(st, tp)
    return Phase.TUNE


@inline
def _sampling_check(st, tp, theta, a, b, h):
    """The sample time against what the test measured, for the model (theta, a, b) it hands
    back: _sample_time_limit and, for a closed-form or refined model whose dead time counts
    whole scans (the timer's or the limit-cycle delay), SCANS_PER_DEAD_TIME scans per dead
    time and per smaller lag. Above it: the warning and recommended_sample_time. A model not
    checked against the record (record_fit off) is no model (sample_time_too_coarse returned,
    else 0) when its dead time or the timer's spans fewer than SCANS_PER_DEAD_TIME_MIN scans,
    or when it is the closed form of a refinement that did not converge: only the refinement
    models the sampling, the closed form misses the hold's half-scan delay. A timer that read
    no dead time at a sample time the relay period supports, with the record fit's model,
    is judged by that model's effective delay (its dead time and half its smaller lag)
    instead of one scan: a process without dead time is not too coarsely sampled for it."""
    fitted = tp.record_fit == 1
    floor = h
    fine_period = not h > SAMPLE_TIME_SLACK * _sample_time_limit(st, h, math.inf)
    if fitted and st.model_used == Candidate.RECORD_FIT and fine_period:
        _, t2 = time_constants(st.fa, st.fb)
        floor = max(h, st.ftheta + 0.5 * (t2 if t2 > 0.0 else math.sqrt(st.fa)))
    h_max = _sample_time_limit(st, h, floor)
    analytic = not fitted or st.model_used == Candidate.CLOSED_FORM
    analytic = analytic or st.model_used == Candidate.REFINED
    counted = analytic and (st.theta_source == THETA_PRETEST
                            or st.theta_source == THETA_LIMIT_CYCLE)
    if counted:
        _, t2 = time_constants(a, b)
        lag = t2 if t2 > 0.0 else math.sqrt(a)  # critically or underdamped: sqrt(a)
        h_max = min(h_max, theta / SCANS_PER_DEAD_TIME, lag / SCANS_PER_DEAD_TIME)
    if not h > SAMPLE_TIME_SLACK * h_max:
        return 0
    st.recommended_sample_time = h_max
    if not fitted:
        short = SCANS_PER_DEAD_TIME_MIN * h
        closed_form = not (st.refined == 1 and tp.tune_from_refined == 1)
        if (counted and theta < short) or (st.noise_std == 0.0 and st.dead_time < short):
            return ErrorId.SAMPLE_TIME_TOO_COARSE
        if closed_form and st.refine_iter > 0:
            return ErrorId.SAMPLE_TIME_TOO_COARSE
    st.warnings |= WarningBit.SAMPLE_TIME_TOO_COARSE
    return 0


@inline
def _lag_as_dead_time(st, theta, a, b):
    """(theta, a, b) of the model's alternative with its smaller lag T2 as dead time, when a
    noisy record cannot tell them apart: with noise, and T2 above the model's dead time (a
    lag-dominant process's few-scan dead time is easily fitted as a short lag) or relay-1
    cycles within SKIP_CYCLE_NOISE sigma (whose shape pins no split of the two); else
    NaNs."""
    t1, t2 = time_constants(a, b)
    small = st.amplitude1 < SKIP_CYCLE_NOISE * st.noise_std
    if st.noise_std > 0.0 and t2 > 0.0 and (t2 > theta or small):
        return theta + t2, 0.0, t1
    return math.nan, math.nan, math.nan


@jit
def phase_tune(st, tp, pv, t, h):
    """PID settings from the model chosen to tune from (autotuner.phases.used_model), detuned
    until their sensitivity peak on that model is at most ms_max (autotuner.sensitivity.
    robust_tune; the warning detuned when they were), and on the model raised to the gain
    relay 1 measured at w1 where it falls short of it (measured_gain_scale); then the sample
    time is checked against what the test measured (_sampling_check). After relay1 needed a
    delay (_delay_the_relay) the settings are tuned for a dead time of at least that delay:
    the test measured the process up to w1 of the loop with it, and the SOPDT form of a
    process with a lead and no dead time falls off faster than the process above w1. In any
    case the settings are detuned until they cross over nowhere above w1 on a process that
    falls off from the gain relay 1 measured there at least as 1/w (sensitivity.band_gain):
    a model fitted to a record whose -180 deg point an actuator the block was not told of
    gave (a slew before a lead) falls off as 1/w^2 there, the process as 1/w."""
    st.relay_out = 0.0
    K, theta, a, b, _ = used_model(st, tp)
    Tu = 2.0 * math.pi / st.omega1
    theta_alt, a_alt, b_alt = _lag_as_dead_time(st, theta, a, b)
    if st.model_used == Candidate.RECORD_FIT and st.floored[0] > theta:
        theta_alt, a_alt, b_alt = st.floored[0], st.floored[1], st.floored[2]
    st.alternative[0], st.alternative[1], st.alternative[2] = theta_alt, a_alt, b_alt
    w_relay = 2.0 * math.pi / st.period1_relay  # (where Ku1 was measured)
    scale = measured_gain_scale(K, a, b, st.Ku1, w_relay)
    scale_alt = measured_gain_scale(K, a_alt, b_alt, st.Ku1, w_relay)
    delay = st.relay_delay * h  # (the settings stay within the bandwidth the test saw)
    tuned_alt = theta_alt if math.isnan(theta_alt) else max(theta_alt, delay)  # (NaN: none)
    points = _measured_points(st, h)
    st.new_kp, st.new_ti, st.new_td, st.ms_model, st.detune = robust_tune(
        tp.rule, K, max(theta, delay), a, b, tp.tau_c, st.Ku1, Tu, st.deriv_filter, h,
        tp.ms_max, tuned_alt, a_alt, b_alt, scale, scale_alt, True, points)
    if not (math.isfinite(st.new_kp) and math.isfinite(st.new_ti) and math.isfinite(st.new_td)):
        return _fail(st, ErrorId.MEASUREMENTS_INCONSISTENT)
    st.band_gain = band_gain(st.new_kp, st.new_ti, st.new_td, st.deriv_filter, st.Ku1,
                             st.omega1, h)
    st.ms_measured = measured_ms(st.new_kp, st.new_ti, st.new_td, st.deriv_filter, points)
    fault = _sampling_check(st, tp, theta, a, b, h)
    if fault != 0:
        return _fail(st, fault)
    if st.detune > 1.0:
        st.warnings |= WarningBit.DETUNED
    return Phase.IDLE


@inline
def _measured_points(st, h):
    """The process's response at the two relays' oscillations (sensitivity.relay_point):
    relay 1's on the filtered error, relay 2's on the integrated error (NaN rows for a relay
    that did not run)."""
    points = np.empty((2, 3))
    points[0, 0], points[0, 1], points[0, 2] = relay_point(
        st.Ku1, 2.0 * math.pi / st.period1_relay, st.filter_delay, st.hysteresis,
        st.amplitude1, st.plant_sign, False)
    points[1, 0], points[1, 1], points[1, 2] = relay_point(
        st.Ku2, 2.0 * math.pi / st.period2_relay, st.second_delay,
        _relay2_hysteresis(st, h), st.amplitude2, st.plant_sign, True)
    return points


@inline
def run_phase(st, tp, pv, t, h):
    """Flat dispatcher: the current phase's function, returning the next phase."""
    ph = st.phase
    if ph == Phase.FREEZE:
        return phase_freeze(st, tp, pv, t, h)
    if ph == Phase.GAIN_PRETEST:
        return phase_gain_pretest(st, tp, pv, t, h)
    if ph == Phase.DEAD_TIME:
        return phase_dead_time(st, tp, pv, t, h)
    if ph == Phase.RELAY1:
        return phase_relay1(st, tp, pv, t, h)
    if ph == Phase.SAT_RELAY1:
        return phase_sat_relay1(st, tp, pv, t, h)
    if ph == Phase.RELAY2:
        return phase_relay2(st, tp, pv, t, h)
    if ph == Phase.SAT_RELAY2:
        return phase_sat_relay2(st, tp, pv, t, h)
    if ph == Phase.COMPUTE:
        return phase_compute(st, tp, pv, t, h)
    if ph == Phase.REFINE:
        return phase_refine(st, tp, pv, t, h)
    if ph == Phase.FIT:
        return phase_fit(st, tp, pv, t, h)
    if ph == Phase.TUNE:
        return phase_tune(st, tp, pv, t, h)
    return _fail(st, ErrorId.PARAMETER_INVALID)
