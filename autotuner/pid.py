"""Discrete PLC-style PID in the ideal (ISA) form.

    u = Kp * (e + (1/Ti) * integral(e dt) + Td * de/dt),   e = sp - pv

- derivative on the measurement, first-order filtered with time constant Td/N;
- output clipped to [out_min, out_max]; back-calculation anti-windup with tracking time Tt;
- tracking mode (manual, tuning) seeds the integral so that switching to auto is bumpless.
Kp in output units per pv unit, Ti, Td, Tt in seconds; Ti = 0 disables the integral.
"""

import math

from .jit import inline


@inline
def clip(u, lo, hi):
    """u limited to [lo, hi]; NaN becomes lo (a safe, finite output)."""
    if not (u >= lo):
        return lo
    if u > hi:
        return hi
    return u


@inline
def _tracking_time(p):
    if p.tt > 0.0:
        return p.tt
    if p.ti > 0.0 and p.td > 0.0:
        return math.sqrt(p.ti * p.td)
    if p.ti > 0.0:
        return p.ti
    return 1.0


@inline
def _derivative(p, s, pv, h):
    """Filtered derivative term for this scan (does not store it)."""
    if p.td <= 0.0:
        return 0.0
    tf = p.td / max(p.deriv_filter, 1.0)
    return (tf * s.dterm - p.kp * p.td * (pv - s.pv_prev)) / (tf + h)


@inline
def pid_step(params, state, sp, pv, h):
    """One automatic scan; returns the limited output. ``params``/``state`` are record views."""
    if state.initialized == 0:
        state.pv_prev = pv
        state.dterm = 0.0
        state.initialized = 1
    e = sp - pv
    p_term = params.kp * e
    d_term = _derivative(params, state, pv, h)
    v = p_term + state.integral + d_term
    u = clip(v, params.out_min, params.out_max)
    state.limited = 1 if u != v else 0
    if params.ti > 0.0:
        state.integral += params.kp * h / params.ti * e + h / _tracking_time(params) * (u - v)
    state.dterm = d_term
    state.pv_prev = pv
    return u


@inline
def pid_track(params, state, sp, pv, h, u):
    """A scan in which someone else owns the output ``u``: seed the integral for a bumpless
    return to automatic (the next automatic scan starts from ``u``). A non-finite pv or sp
    seeds the integral with ``u`` alone and keeps the last good pv."""
    if not (math.isfinite(pv) and math.isfinite(sp)):
        state.integral = u - state.dterm
        state.limited = 0
        return
    if state.initialized == 0:
        state.pv_prev = pv
        state.dterm = 0.0
        state.initialized = 1
    d_term = _derivative(params, state, pv, h)
    state.integral = u - params.kp * (sp - pv) - d_term
    state.dterm = d_term
    state.pv_prev = pv
    state.limited = 0
