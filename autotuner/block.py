"""The function block's scan step: modes, commands, the PID and the supervisory tuner.

Call ``scan_step`` once per scan with the record arrays (one element each):

    cv = scan_step(state, tuner_params, pid_params, pid_state,
                   pv, sp, mode_request, start, abort, manual_value)

- ``mode_request``: Mode.MANUAL or Mode.AUTO; ``start``/``abort``: booleans acting on their
  rising edge; ``manual_value``: the output in manual.
- While tuning, the tuner owns the output (u = u0 + relay), the PID tracks it. On success
  the new settings are written to ``pid_params`` and the block returns to automatic
  bumplessly; on any fault the saved settings return, the output goes back to u0 and the
  block returns to the mode it had before the test.
- Outputs are fields of ``state``: cv, mode, phase, busy, done, error, error_id, warnings,
  the measurements, the models and new_kp/new_ti/new_td.
The block reads no clock: time is the scan count times ``tuner_params.sample_time``.
"""

import math

import numpy as np

from .conditioning import (
    actuator_input,
    actuator_limited,
    actuator_reset,
    conditioned,
    conditioned_reset,
    drift_named,
)
from .detectors import SS_N, SS_SUM
from .enums import (
    N_CANDIDATES,
    N_PHASES,
    PROFILE_NAMES,
    ErrorId,
    Mode,
    ModelForm,
    Phase,
    WarningBit,
)
from .identify import THETA_CRITICAL_CAP, THETA_LIMIT_CYCLE
from .jit import inline, jit
from .oe_fit import OE_COUNT, OE_DECIM, OE_LIMIT, OE_N, OE_YSUM, oe_record_reset, oe_record_sample
from .phases import run_phase, used_model
from .pid import clip, pid_step, pid_track
from .step_fit import REC_COUNT, REC_DECIM, REC_N, REC_SUM
from .tuning import RULE_NAMES


@inline
def _params_valid(tp, pp):
    ok = tp.sample_time > 0.0 and tp.relay_amplitude > 0.0 and tp.relay_hysteresis >= 0.0
    ok = ok and tp.steady_window >= 0.0 and tp.steady_tol > 0.0 and tp.freeze_time >= 0.0
    ok = ok and tp.pretest_timeout > 0.0 and tp.min_cycles >= 2 and tp.max_cycles > tp.min_cycles
    ok = ok and tp.period_tol > 0.0 and tp.amplitude_tol > 0.0 and tp.sat_slope_factor > 1.0
    ok = ok and tp.dead_time_threshold > 0.0 and tp.cycle_timeout_factor > 0.0
    ok = ok and 0 <= tp.rule < len(RULE_NAMES) and tp.refine_max_iter >= 1 and tp.refine_tol > 0.0
    ok = ok and tp.mismatch_tol > 0.0 and 0 <= tp.profile < len(PROFILE_NAMES)
    ok = ok and math.isfinite(tp.sample_time + tp.relay_amplitude + tp.relay_hysteresis)
    ok = ok and math.isfinite(tp.steady_tol + tp.period_tol + tp.amplitude_tol)
    ok = ok and math.isfinite(tp.sat_slope_factor + tp.refine_tol + tp.mismatch_tol)
    ok = ok and tp.ms_max > 1.0 and math.isfinite(tp.ms_max)
    return ok and pp.out_max > pp.out_min and math.isfinite(pp.out_max + pp.out_min)


@inline
def _clear_results(st):
    nan = np.nan
    st.K = st.K_pretest = st.K_pretest_se = st.dead_time = st.limit_cycle_delay = nan
    st.K_gain_model = st.fit_sse_free = st.gain_model_gain = st.step_tar = nan
    st.gain_from_model = st.step_approx = 0
    st.floored[:] = nan
    st.amplitude1 = st.Ku1 = st.period1_relay = st.period1 = st.omega1 = nan
    st.amplitude2 = st.Ku2 = st.period2_relay = st.period2 = st.omega2 = nan
    st.slope1 = st.slope2 = nan
    st.theta = st.theta_c = st.Tm = st.a = st.b = st.T1 = st.T2 = nan
    st.ra = st.rb = st.rT1 = st.rT2 = st.omega1_eff = st.omega2_eff = nan
    st.new_kp = st.new_ti = st.new_td = st.ms_model = st.band_gain = st.ms_measured = nan
    st.detune = nan
    st.alternative[:] = nan
    st.fK = st.ftheta = st.fa = st.fb = nan
    st.theta_source = st.form = st.rform = st.refined = st.refine_iter = 0
    st.fform = st.fitted = st.model_used = st.second_skipped = 0
    for i in range(N_CANDIDATES):
        st.cand_fit[i] = nan
    for i in range(N_PHASES):
        st.phase_start[i] = nan
        st.phase_end[i] = nan


@jit
def _start_test(st, tp, pp, ps, mode_request, sp):
    """Freeze the output at u0, save the settings, enter the first phase.

    In automatic with integral action u0 is the PID's integral term, its steady output: the
    last output also carries the proportional kick of the last noise sample."""
    _clear_results(st)
    st.error = 0
    st.error_id = ErrorId.NONE
    st.done = 0
    st.warnings = 0
    st.recommended_sample_time = np.nan
    st.recommended_pretest_timeout = np.nan
    if not _params_valid(tp, pp):
        st.error = 1
        st.error_id = ErrorId.PARAMETER_INVALID
        return
    st.u0 = st.cv
    if st.mode == Mode.AUTO and pp.ti > 0.0 and math.isfinite(ps.integral):
        st.u0 = clip(ps.integral, pp.out_min, pp.out_max)
    if st.u0 + tp.relay_amplitude > pp.out_max or st.u0 - tp.relay_amplitude < pp.out_min:
        st.error = 1  # the relay cycles swing u0 +- B: both sides must fit
        st.error_id = ErrorId.OUTPUT_LIMITS
        return
    if not math.isfinite(sp):
        st.error = 1
        st.error_id = ErrorId.SETPOINT_CHANGED
        return
    if actuator_limited(tp, math.inf):  # a backlash the relay cannot cross
        st.error = 1
        st.error_id = ErrorId.ACTUATOR_LIMITED
        return
    st.step_sign = 1.0
    st.sp0 = sp
    st.stale_count = 0
    st.pv_good = ps.pv_prev
    st.pv_slope = 0.0
    st.bridge_scans = 0
    st.bridge_error = 0.0
    st.disturbance_retries = 0
    st.u_bias = 0.0
    st.recommended_amplitude = np.nan
    st.mode_before = st.mode
    st.mode_request_at_start = mode_request
    st.old_kp, st.old_ti, st.old_td = pp.kp, pp.ti, pp.td
    st.deriv_filter = pp.deriv_filter
    st.mode = Mode.TUNING
    st.busy = 1
    st.tune_scans = 0
    st.phase_scans = 0
    st.y_sum = 0.0
    st.dy2_sum = 0.0
    st.noise_std = 0.0
    st.filter_scans = 1
    st.filter_delay = 0.0
    st.relay_delay = 0
    st.relay2_delay = 0
    st.second_delay = 0.0
    st.hysteresis = tp.relay_hysteresis
    st.relay_out = 0.0
    st.plant_sign = 1.0
    st.max_excursion = 0.0
    st.pretest_excursion = 0.0
    st.phase = Phase.FREEZE
    st.phase_start[Phase.FREEZE] = 0.0
    oe_record_reset(st.oe_info)
    conditioned_reset(st)
    actuator_reset(st)


@jit
def _end_test(st, pp, ps, pv, sp, h, u):
    """Common exit: output to u, PID seeded for a bumpless start."""
    t = st.tune_scans * h
    st.phase_end[st.phase] = t
    st.phase = Phase.IDLE
    st.busy = 0
    st.relay_out = 0.0
    st.cv = clip(u, pp.out_min, pp.out_max)
    pid_track(pp, ps, sp, pv, h, st.cv)


@inline
def _clear_model(st):
    """No model and no PID settings from a test that ended in a fault (measurements stay)."""
    nan = np.nan
    st.theta = st.theta_c = st.Tm = st.a = st.b = st.T1 = st.T2 = nan
    st.rtheta = st.ra = st.rb = st.rT1 = st.rT2 = nan
    st.fK = st.ftheta = st.fa = st.fb = nan
    st.new_kp = st.new_ti = st.new_td = st.ms_model = st.band_gain = st.ms_measured = nan
    st.detune = nan
    st.alternative[:] = nan
    st.form = st.rform = st.refined = st.fform = st.fitted = st.gain_from_model = 0
    st.step_approx = 0
    st.floored[:] = nan
    for i in range(N_CANDIDATES):
        st.cand_fit[i] = nan


@jit
def _abort(st, pp, ps, pv, sp, h, error_id):
    pp.kp, pp.ti, pp.td = st.old_kp, st.old_ti, st.old_td
    _clear_model(st)
    st.error = 1
    st.error_id = error_id
    st.mode = st.mode_before
    _end_test(st, pp, ps, pv if math.isfinite(pv) else ps.pv_prev, sp, h, st.u0)


@jit
def _finish(st, tp, pp, ps, pv, sp, h):
    pp.kp, pp.ti, pp.td = st.new_kp, st.new_ti, st.new_td
    if st.refined == 0 and st.refine_iter > 0:
        st.warnings |= WarningBit.REFINE_NOT_CONVERGED
    if used_model(st, tp)[4] == ModelForm.UNDERDAMPED:
        st.warnings |= WarningBit.UNDERDAMPED
    if st.disturbance_retries > 0:
        st.warnings |= WarningBit.DISTURBANCE_HANDLED
    if st.theta_source == THETA_LIMIT_CYCLE or st.theta_source == THETA_CRITICAL_CAP:
        st.warnings |= WarningBit.HIGH_ORDER  # the warning says what theta_source says
    st.done = 1
    st.mode = Mode.AUTO
    _end_test(st, pp, ps, pv, sp, h, st.u0 + st.u_bias)


@inline
def _tuning_scan(st, tp, pp, ps, pv, sp, h):
    """A scan of the test on pv conditioned (autotuner.conditioning: a single-scan outlier
    replaced, a drift removed)."""
    st.tune_scans += 1
    st.phase_scans += 1
    if st.stale_count == 0 and 0 < st.bridge_scans <= BRIDGE_SCANS and st.phase < Phase.COMPUTE:
        _correct_bridged(st)
    pv = conditioned(st, tp, pv, h)
    current = st.phase
    nxt = run_phase(st, tp, pv, st.tune_scans * h, h)
    _after_phase(st, tp, pp, ps, pv, sp, h, current, nxt)


@jit
def _after_phase(st, tp, pp, ps, pv, sp, h, current, nxt):
    """The rest of a tuning scan: abort on the phase's error, finish after the tuning phase,
    else enter the next phase and output u0 + bias + relay."""
    if st.error_id != ErrorId.NONE:
        _abort(st, pp, ps, pv, sp, h, st.error_id)
        return
    if current == Phase.TUNE:
        _finish(st, tp, pp, ps, pv, sp, h)
        return
    if nxt != current:
        t = st.tune_scans * h
        st.phase_end[current] = t
        st.phase_start[nxt] = t
        st.phase = nxt
        st.phase_scans = 0
    st.cv = clip(st.u0 + st.u_bias + st.relay_out, pp.out_min, pp.out_max)
    experiment = current <= Phase.SAT_RELAY2 or Phase.FREEZE <= nxt <= Phase.SAT_RELAY2
    if experiment or st.oe_info[OE_LIMIT] > 0.0:  # the experiment (and the scans in which
        # the fit decides on a second one): the output this scan and its pv
        u = actuator_input(st, tp, st.cv, h)  # the plant's input (autotuner.conditioning)
        oe_record_sample(st.oe_u, st.oe_y, st.oe_info, u - st.u0, pv)
        if current >= Phase.GAIN_PRETEST:  # the process upset, from y0 (known after freeze)
            excursion = abs(pv - st.y0)
            st.max_excursion = max(st.max_excursion, excursion)
            if current == Phase.GAIN_PRETEST:
                st.pretest_excursion = max(st.pretest_excursion, excursion)
    pid_track(pp, ps, sp, pv, h, st.cv)


BRIDGED = -2  # _supervise: a held scan that runs the phase on the substitute pv
HELD = -1  # _supervise: a held scan that makes no phase progress
BRIDGE_SCANS = 10
"""Held scans in a row that still run an experiment phase (freeze to the second saturation
relay), on the last fresh pv extrapolated along its last slope, so the block's time keeps
step with the plant's through lost frames (the default stale_scans aborts after as many). A
longer outage, allowed by a larger stale_scans, holds, and so do the phases that compute
from what was measured: a test never concludes on a stale measurement."""


@jit
def _supervise(st, tp, pv, sp, mode_request, abort_edge, pv_fresh):
    """Fault checks of a tuning scan, in priority order: an error id, BRIDGED or HELD for a
    scan without a fresh pv, or 0 when the scan may run on pv."""
    if abort_edge:
        return ErrorId.ABORTED
    if mode_request != st.mode_request_at_start:
        return ErrorId.MANUAL_OVERRIDE
    if not pv_fresh:
        st.stale_count += 1
        if st.stale_count > tp.stale_scans:
            return ErrorId.STALE_INPUT
        if st.stale_count <= BRIDGE_SCANS and st.phase < Phase.COMPUTE:
            return BRIDGED
        return HELD
    if not math.isfinite(pv):
        return ErrorId.PV_NOT_FINITE
    if not (abs(sp - st.sp0) <= tp.setpoint_tol):
        return ErrorId.SETPOINT_CHANGED
    if st.phase > Phase.FREEZE and abs(pv - st.y0) > _pv_band(st, tp):
        return drift_named(st, ErrorId.PV_OUT_OF_BAND)
    st.bridge_scans = st.stale_count
    st.bridge_error = pv - (st.pv_good + st.pv_slope * (st.stale_count + 1))
    st.pv_slope = (pv - st.pv_good) / (st.stale_count + 1)
    st.pv_good = pv
    st.stale_count = 0
    return 0


@inline
def _bridged_error(st, i):
    """What held scan i (1 to n) of the n bridged ones before this fresh scan was off [pv
    units]: their substitute continued the last slope, and this pv's departure from that
    (st.bridge_error) puts on scan i the share i (i+1) / ((n+1) (n+2)) that a constant
    curvature gives it (its error then falls from second to third order in the sample
    time)."""
    n = st.bridge_scans
    return st.bridge_error * i * (i + 1) / ((n + 1) * (n + 2))


@inline
def _correct_block_record(st, buf, info, count, decim, running_sum, running_n):
    """Correct the bridged scans before this fresh one in a record of block means (slots of
    ``info``): the newest are in the running block, the others in the closed blocks before
    it."""
    n = st.bridge_scans
    d = max(1, int(info[decim]))
    for back in range(n):
        c = _bridged_error(st, n - back)
        if back < info[running_n]:
            info[running_sum] += c
        else:
            block = int(info[count]) - 1 - (back - int(info[running_n])) // d
            if block >= 0:
                buf[block] += c / d


@inline
def _correct_bridged(st):
    """The first fresh scan after bridged ones corrects their substitutes in the whole-test
    record, the step record and the pretest's running steady-state window (held scans of a
    window already closed stay as they were fed): a noise-free pretest that extrapolates its
    final value needs its window means to about 1e-5 of the step, and the record fit that
    decides on the second experiment its blocks to 1e-4 of |K B|."""
    _correct_block_record(st, st.oe_y, st.oe_info, OE_COUNT, OE_DECIM, OE_YSUM, OE_N)
    _correct_block_record(st, st.record, st.record_info, REC_COUNT, REC_DECIM, REC_SUM, REC_N)
    if st.phase == Phase.GAIN_PRETEST:
        n = st.bridge_scans
        for i in range(max(1, n - int(st.steady[SS_N]) + 1), n + 1):
            st.steady[SS_SUM] += _bridged_error(st, i)


@inline
def _bridged_pv(st):
    """The substitute pv of a held scan [pv units]: the last fresh pv extrapolated."""
    return st.pv_good + st.pv_slope * st.stale_count


@inline
def _pv_band(st, tp):
    """Allowed |pv - y0| [pv units]: the parameter, else 4 |K B| (plus noise) once K is known."""
    if tp.pv_band > 0.0:
        return tp.pv_band
    if math.isfinite(st.K_pretest):
        return 4.0 * abs(st.K_pretest * tp.relay_amplitude) + 6.0 * st.noise_std
    return math.inf


@jit
def _first_scan(st, pp, ps, pv, sp, mode_request, manual_value, h):
    """First-scan initialisation: start from manual_value (bumpless into auto)."""
    st.initialized = 1
    st.mode = Mode.AUTO if mode_request == Mode.AUTO else Mode.MANUAL
    st.cv = clip(manual_value, pp.out_min, pp.out_max)
    st.phase = Phase.IDLE
    pid_track(pp, ps, sp, pv, h, st.cv)


@jit
def _control_scan(st, tp, pp, ps, pv, sp, mode_request, start_edge, manual_value, pv_fresh, h):
    """A scan outside a test: start one on the rising edge, else the PID in automatic or the
    manual value."""
    started = False
    if start_edge:
        _start_test(st, tp, pp, ps, mode_request, sp)
        if st.mode == Mode.TUNING:
            st.cv = clip(st.u0, pp.out_min, pp.out_max)
            started = True
    if not started:
        st.mode = Mode.AUTO if mode_request == Mode.AUTO else Mode.MANUAL
        if st.mode == Mode.AUTO:
            if pv_fresh and math.isfinite(pv) and math.isfinite(sp):
                st.cv = pid_step(pp, ps, sp, pv, h)
        else:
            st.cv = clip(manual_value, pp.out_min, pp.out_max)
            if math.isfinite(pv) and math.isfinite(sp):
                pid_track(pp, ps, sp, pv, h, st.cv)


@inline
def scan_step(
    state, tuner_params, pid_params, pid_state, pv, sp, mode_request, start, abort, manual_value,
    pv_fresh=True,
):
    """One scan of the function block; returns the output cv (always finite, within limits).

    ``pv_fresh`` false marks a scan without a new measurement (bus timeout): during a test
    the phase runs on the extrapolated last fresh pv (BRIDGE_SCANS), and too many in a row
    raise the stale-input fault. Inlined into the
    simulation loop, which compiles last, after every kernel it calls: only the edges and the
    phase dispatch are copied there. The fault checks, the rest of a tuning scan and the rare
    paths (first scan, outside a test, abort, finish) are kernels of their own, compiled
    before the loop (the loop's compile took 1.8-1.9 s instead of 2.4-2.7 s, and a plant-1
    experiment 0-3 % longer)."""
    st = state[0]
    tp = tuner_params[0]
    pp = pid_params[0]
    ps = pid_state[0]
    h = tp.sample_time
    start_edge = start and st.prev_start == 0
    abort_edge = abort and st.prev_abort == 0
    st.prev_start = 1 if start else 0
    st.prev_abort = 1 if abort else 0
    if st.initialized == 0:
        _first_scan(st, pp, ps, pv, sp, mode_request, manual_value, h)
    if st.mode == Mode.TUNING:
        fault = _supervise(st, tp, pv, sp, mode_request, abort_edge, pv_fresh)
        if fault > 0:
            _abort(st, pp, ps, pv, sp, h, fault)
        elif fault == 0:
            _tuning_scan(st, tp, pp, ps, pv, sp, h)
        elif fault == BRIDGED:
            _tuning_scan(st, tp, pp, ps, _bridged_pv(st), sp, h)
    else:
        _control_scan(st, tp, pp, ps, pv, sp, mode_request, start_edge, manual_value, pv_fresh, h)
    return st.cv
