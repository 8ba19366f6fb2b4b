"""The tuning phases, one function each, and the flat dispatcher.

A phase function takes the block state ``st`` and tuner parameters ``tp`` (record views),
the process value, the time since the test started ``t`` [s] and the scan period ``h`` [s].
It writes its own fields, sets ``st.relay_out`` (the relay's contribution to the output, so
``cv = u0 + relay_out``) and returns the next phase. A fault sets ``st.error_id`` and returns
``Phase.IDLE``; the block then aborts. Tests drive one transition at a time.
"""

import math

from .detectors import (
    CY_AMPLITUDE,
    CY_CONVERGED,
    CY_N,
    CY_PERIOD,
    SS_FINAL,
    SS_RATIO,
    cycle_reset,
    cycle_update,
    steady_reset,
    steady_update,
)
from .enums import ErrorId, ModelForm, Phase
from .identify import choose_dead_time, critically_damped, solve_ab, time_constants, ultimate_gain
from .jit import jit
from .refine import model_cycle_period
from .relay import ideal_relay, saturation_relay
from .tuning import tune

RESPONSE_EPS = 1e-9
"""Smallest pv change (relative to 1 + |y0|) that counts as a response in the pretest."""


@jit
def _fail(st, error_id):
    st.error_id = error_id
    return Phase.IDLE


@jit
def _error_signal(st, pv):
    """Control error around the operating point, signed so that positive asks for +B."""
    return st.plant_sign * (st.y0 - pv)


@jit
def _cycle_budget_exceeded(st, tp, t_phase):
    return st.cycle[CY_N] >= tp.max_cycles or t_phase > tp.cycle_timeout_factor * st.pretest_duration


@jit
def phase_freeze(st, tp, pv, t, h):
    """Hold u0 for freeze_time and average pv into y0; then step the relay to +-B."""
    st.y_sum += pv
    st.relay_out = 0.0
    if st.phase_scans * h < tp.freeze_time - 0.5 * h:
        return Phase.FREEZE
    st.y0 = st.y_sum / st.phase_scans
    st.relay_out = st.step_sign * tp.relay_amplitude
    steady_reset(st.steady)
    st.response_scans = 0
    return Phase.GAIN_PRETEST


@jit
def phase_gain_pretest(st, tp, pv, t, h):
    """Relay at +-B until pv is steady: K = dy/B. Then the relay steps back to 0."""
    t_phase = st.phase_scans * h
    if t_phase > tp.pretest_timeout:
        return _fail(st, ErrorId.NO_STEADY_STATE)
    if st.response_scans == 0:
        if abs(pv - st.y0) <= RESPONSE_EPS * (1.0 + abs(st.y0)):
            return Phase.GAIN_PRETEST
        st.response_scans = st.phase_scans
    window = max(tp.steady_window / h, float(st.response_scans))
    if steady_update(st.steady, pv, window, st.y0, tp.steady_tol) == 0:
        return Phase.GAIN_PRETEST
    dy = st.steady[SS_FINAL] - st.y0
    st.K = dy / (st.step_sign * tp.relay_amplitude)
    if not math.isfinite(st.K) or st.K == 0.0:
        return _fail(st, ErrorId.MEASUREMENTS_INCONSISTENT)
    st.plant_sign = 1.0 if st.K > 0.0 else -1.0
    st.pretest_duration = t_phase
    st.edge_y = pv
    st.edge_final = st.steady[SS_FINAL]
    r = st.steady[SS_RATIO]
    st.edge_rate = -math.log(r) / (window * h) if r > 0.0 else 0.0
    st.relay_out = 0.0
    return Phase.DEAD_TIME


@jit
def phase_dead_time(st, tp, pv, t, h):
    """Timer from the falling relay edge to the response: pv leaves the settling it was still
    doing at the edge (continued as the geometric decay the steady-state detector saw) by the
    threshold, in the expected direction. Sample j after the edge gives theta = (j-1)*h."""
    j = st.phase_scans
    timeout = tp.dead_time_timeout if tp.dead_time_timeout > 0.0 else st.pretest_duration
    if j * h > timeout:
        return _fail(st, ErrorId.NO_RESPONSE)
    trend = st.edge_y + (st.edge_final - st.edge_y) * (1.0 - math.exp(-st.edge_rate * j * h))
    deviation = (trend - pv) * st.step_sign * st.plant_sign
    if deviation <= tp.dead_time_threshold * abs(st.K * tp.relay_amplitude):
        st.relay_out = 0.0
        return Phase.DEAD_TIME
    st.dead_time = (j - 1) * h
    cycle_reset(st.cycle)
    st.relay_out = 0.0
    st.lc_pending = 0
    st.y_prev = pv
    return Phase.RELAY1


@jit
def _track_limit_cycle_delay(st, pv, previous_relay, h):
    """Time from a relay switch to the reversal of dy/dt (the limit-cycle delay)."""
    dy = pv - st.y_prev
    if previous_relay != 0.0 and st.relay_out != previous_relay:
        st.lc_switch_scan = st.tune_scans
        st.lc_rising = 1 if dy > 0.0 else -1
        st.lc_pending = 1
    elif st.lc_pending == 1 and dy * st.lc_rising < 0.0:
        st.limit_cycle_delay = (st.tune_scans - 1 - st.lc_switch_scan) * h
        st.lc_pending = 0
    st.y_prev = pv


@jit
def phase_relay1(st, tp, pv, t, h):
    """Ideal relay around u0: Ku1 = 4B/(pi A), the relay period, the limit-cycle delay."""
    s = _error_signal(st, pv)
    previous = st.relay_out
    st.relay_out = ideal_relay(s, previous, tp.relay_amplitude, tp.relay_hysteresis)
    _track_limit_cycle_delay(st, pv, previous, h)
    cycle_update(
        st.cycle, s, t, h, tp.relay_hysteresis, tp.min_cycles, tp.period_tol, tp.amplitude_tol
    )
    if st.cycle[CY_CONVERGED] == 1.0:
        st.amplitude1 = st.cycle[CY_AMPLITUDE]
        st.Ku1 = ultimate_gain(tp.relay_amplitude, st.amplitude1)
        st.period1_relay = st.cycle[CY_PERIOD]
        st.slope1 = tp.sat_slope_factor * st.Ku1
        cycle_reset(st.cycle)
        return Phase.SAT_RELAY1
    if _cycle_budget_exceeded(st, tp, st.phase_scans * h):
        return _fail(st, ErrorId.NO_OSCILLATION)
    return Phase.RELAY1


@jit
def phase_sat_relay1(st, tp, pv, t, h):
    """Saturation relay of slope 1.15*Ku1: the accurate phase-crossover frequency w1."""
    s = _error_signal(st, pv)
    st.relay_out = saturation_relay(s, st.slope1, tp.relay_amplitude)
    cycle_update(
        st.cycle, s, t, h, tp.relay_hysteresis, tp.min_cycles, tp.period_tol, tp.amplitude_tol
    )
    if st.cycle[CY_CONVERGED] == 1.0:
        st.period1 = st.cycle[CY_PERIOD]
        st.omega1 = 2.0 * math.pi / st.period1
        cycle_reset(st.cycle)
        st.integrator = 0.0
        return Phase.RELAY2
    if _cycle_budget_exceeded(st, tp, st.phase_scans * h):
        return _fail(st, ErrorId.NO_OSCILLATION)
    return Phase.SAT_RELAY1


@jit
def _integrated_error(st, pv, h):
    st.integrator += _error_signal(st, pv) * h
    return st.integrator


@jit
def phase_relay2(st, tp, pv, t, h):
    """Ideal relay on the integrated error (loop phase -90 deg lower): Ku2 of G/s."""
    z = _integrated_error(st, pv, h)
    st.relay_out = ideal_relay(z, st.relay_out, tp.relay_amplitude, 0.0)
    cycle_update(st.cycle, z, t, h, 0.0, tp.min_cycles, tp.period_tol, tp.amplitude_tol)
    if st.cycle[CY_CONVERGED] == 1.0:
        st.amplitude2 = st.cycle[CY_AMPLITUDE]
        st.Ku2 = ultimate_gain(tp.relay_amplitude, st.amplitude2)
        st.period2_relay = st.cycle[CY_PERIOD]
        st.slope2 = tp.sat_slope_factor * st.Ku2
        cycle_reset(st.cycle)
        return Phase.SAT_RELAY2
    if _cycle_budget_exceeded(st, tp, st.phase_scans * h):
        return _fail(st, ErrorId.NO_OSCILLATION)
    return Phase.RELAY2


@jit
def phase_sat_relay2(st, tp, pv, t, h):
    """Saturation relay of slope 1.15*Ku2 on the integrated error: the -90 deg frequency w2."""
    z = _integrated_error(st, pv, h)
    st.relay_out = saturation_relay(z, st.slope2, tp.relay_amplitude)
    cycle_update(st.cycle, z, t, h, 0.0, tp.min_cycles, tp.period_tol, tp.amplitude_tol)
    if st.cycle[CY_CONVERGED] == 1.0:
        st.period2 = st.cycle[CY_PERIOD]
        st.omega2 = 2.0 * math.pi / st.period2
        st.relay_out = 0.0
        return Phase.COMPUTE
    if _cycle_budget_exceeded(st, tp, st.phase_scans * h):
        return _fail(st, ErrorId.NO_OSCILLATION)
    return Phase.SAT_RELAY2


@jit
def model_form(a, b):
    """Overdamped, critically damped or underdamped, from the discriminant b^2 - 4a."""
    disc = b * b - 4.0 * a
    if abs(disc) <= 1e-9 * b * b:
        return ModelForm.CRITICAL
    return ModelForm.OVERDAMPED if disc > 0.0 else ModelForm.UNDERDAMPED


@jit
def phase_compute(st, tp, pv, t, h):
    """Closed form: dead-time rules, a and b, T1 and T2, the critically damped model."""
    st.relay_out = 0.0
    st.Tm, st.theta_c = critically_damped(st.K, st.Ku1, st.omega1)
    st.theta, st.theta_source = choose_dead_time(
        st.dead_time, st.limit_cycle_delay, st.theta_c, tp.lc_delay_ratio
    )
    st.a, st.b = solve_ab(st.theta, st.omega1, st.omega2)
    if not (st.a > 0.0 and st.b > 0.0):
        return _fail(st, ErrorId.MEASUREMENTS_INCONSISTENT)
    st.form = model_form(st.a, st.b)
    st.T1, st.T2 = time_constants(st.a, st.b)
    st.omega1_eff = st.omega1
    st.omega2_eff = st.omega2
    st.refine_iter = 0
    st.refined = 0
    return Phase.REFINE if tp.refine == 1 else Phase.TUNE


@jit
def phase_refine(st, tp, pv, t, h):
    """One refinement iteration per scan: simulate the model in both saturation-relay loops
    and shift the effective frequencies by the period mismatch."""
    st.relay_out = 0.0
    a, b = solve_ab(st.theta, st.omega1_eff, st.omega2_eff)
    if not (a > 0.0 and b > 0.0):
        return Phase.TUNE
    p1 = model_cycle_period(
        st.K, st.theta, a, b, h, st.slope1, tp.relay_amplitude, False, st.period1, tp
    )
    p2 = model_cycle_period(
        st.K, st.theta, a, b, h, st.slope2, tp.relay_amplitude, True, st.period2, tp
    )
    if not (p1 > 0.0 and p2 > 0.0):
        return Phase.TUNE
    w1_model = 2.0 * math.pi / p1
    w2_model = 2.0 * math.pi / p2
    st.refine_iter += 1
    mismatch = max(abs(w1_model / st.omega1 - 1.0), abs(w2_model / st.omega2 - 1.0))
    if mismatch <= tp.refine_tol:
        st.refined = 1
        st.ra = a
        st.rb = b
        st.rform = model_form(a, b)
        st.rT1, st.rT2 = time_constants(a, b)
        return Phase.TUNE
    if st.refine_iter >= tp.refine_max_iter:
        return Phase.TUNE
    st.omega1_eff += st.omega1 - w1_model
    st.omega2_eff += st.omega2 - w2_model
    return Phase.REFINE


@jit
def phase_tune(st, tp, pv, t, h):
    """PID settings from the refined model (when converged and chosen) or the closed form."""
    st.relay_out = 0.0
    a, b = st.a, st.b
    if st.refined == 1 and tp.tune_from_refined == 1:
        a, b = st.ra, st.rb
    Tu = 2.0 * math.pi / st.omega1
    st.new_kp, st.new_ti, st.new_td = tune(tp.rule, st.K, st.theta, a, b, tp.tau_c, st.Ku1, Tu)
    if not (math.isfinite(st.new_kp) and math.isfinite(st.new_ti) and math.isfinite(st.new_td)):
        return _fail(st, ErrorId.MEASUREMENTS_INCONSISTENT)
    return Phase.IDLE


@jit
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
    if ph == Phase.TUNE:
        return phase_tune(st, tp, pv, t, h)
    return _fail(st, ErrorId.PARAMETER_INVALID)
