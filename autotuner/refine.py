"""Refinement of the closed-form model by simulating it in the experiment's relay loops.

A relay cycle's period is biased against the true phase-crossover frequency (describing
function error). The identified model K e^{-theta s}/(a s^2 + b s + 1) is run, at the same
sample time, through the same relay loops (same slope, amplitude and detectors), and the
frequencies fed to the closed-form solution are corrected until the model's cycle periods
equal the measured ones (fixed-point iteration: w_eff += w_measured - w_model).

The same simulation gives the model's ideal-relay cycle amplitude, which the closed form
does not use: a process whose amplitude the model misses has lag the SOPDT form does not
hold (the phases then apply the paper's limit-cycle-delay rule and theta_c cap).
"""

import math

import numpy as np

from plant_sim.kernel import plant_advance, plant_output

from .detectors import (
    CY_AMPLITUDE,
    CY_CONVERGED,
    CY_N,
    CY_PERIOD,
    CYCLE_SLOTS,
    MA_MAX,
    MA_SLOTS,
    cycle_reset,
    cycle_update,
    moving_average,
)
from .jit import jit
from .relay import ideal_relay, saturation_relay

LOOP_RELAY = 0  # ideal relay on the error (first experiment, relay part)
LOOP_SATURATION = 1  # saturation relay on the error
LOOP_SATURATION_INTEGRAL = 2  # saturation relay on the integrated error (second experiment)


@jit
def _expm2(a, b, t, out):
    """out = e^{A t} for A = [[0, 1], [-1/a, -b/a]] (Putzer's formula, any damping)."""
    mu = -0.5 * b / a
    q = mu * mu - 1.0 / a
    if q > 0.0:
        r = math.sqrt(q)
        c = math.cosh(r * t)
        s = math.sinh(r * t) / r
    elif q < 0.0:
        r = math.sqrt(-q)
        c = math.cos(r * t)
        s = math.sin(r * t) / r
    else:
        c = 1.0
        s = t
    g = math.exp(mu * t)
    out[0, 0] = g * (c - mu * s)
    out[0, 1] = g * s
    out[1, 0] = g * (-s / a)
    out[1, 1] = g * (c + (-b / a - mu) * s)


@jit
def _input_weight(a, b, e, out):
    """out = int_0^t e^{As} ds B = A^-1 (e^{At} - I) B with B = [0, 1/a]; e = e^{At}."""
    v0 = e[0, 1] / a
    v1 = (e[1, 1] - 1.0) / a
    out[0] = -b * v0 - a * v1
    out[1] = v0


@jit
def discretize_sopdt(K, theta, a, b, h, ad, b_early, b_late, c):
    """Exact ZOH of K e^{-theta s}/(a s^2 + b s + 1) at period h, fractional delay kept.

    Fills the arrays in the layout of plant_sim (state x = [y/K, dy/dt / K]); returns the
    whole delay samples d and whether a fraction f = theta - d h > 0 remains."""
    d = int(math.floor(theta / h + 1e-9))
    f = theta - d * h
    if f < 1e-9 * h:
        f = 0.0
    e_late = np.empty((2, 2))
    _expm2(a, b, h, ad)
    _expm2(a, b, h - f, e_late)
    _input_weight(a, b, e_late, b_late)
    b_early[0] = 0.0
    b_early[1] = 0.0
    if f > 0.0:
        e_f = np.empty((2, 2))
        g_f = np.empty(2)
        _expm2(a, b, f, e_f)
        _input_weight(a, b, e_f, g_f)
        b_early[0] = e_late[0, 0] * g_f[0] + e_late[0, 1] * g_f[1]
        b_early[1] = e_late[1, 0] * g_f[0] + e_late[1, 1] * g_f[1]
    c[0] = K
    c[1] = 0.0
    return d, f > 0.0


@jit
def model_cycle(
    K, theta, a, b, h, loop, slope, amplitude, hysteresis, filter_scans, expected_period, tp
):
    """(period [s], amplitude) of the model in one of the experiment's loops (amplitude: first
    harmonic of the relay's input signal).

    The loop starts from rest; the saturation loops first run one ideal-relay cycle to reach
    the oscillation. The relays act on the moving average of ``filter_scans`` samples (the
    ideal one with the given hysteresis), as in the experiment; the detectors are the
    experiment's, with its tolerances. NaN where the loop does not converge within the cycle
    budget."""
    ad = np.empty((2, 2))
    b_early = np.empty(2)
    b_late = np.empty(2)
    c = np.empty(2)
    d, frac = discretize_sopdt(K, theta, a, b, h, ad, b_early, b_late, c)
    x = np.zeros(2)
    ring = np.zeros(d + 2)
    head = np.zeros(1, dtype=np.int64)
    cyc = np.zeros(CYCLE_SLOTS)
    cycle_reset(cyc)
    ma = np.zeros(MA_SLOTS)
    ma_ring = np.zeros(MA_MAX)
    sign = 1.0 if K > 0.0 else -1.0
    z = 0.0
    relay = 0.0
    saturating = False
    max_scans = int((tp.max_cycles + 3) * 2.0 * expected_period / h)
    for k in range(max_scans):
        y = plant_output(c, 0.0, d, frac, x, ring, head)
        s = -sign * y
        if loop == LOOP_SATURATION_INTEGRAL:
            z += s * h
            s = z
        s_f = moving_average(ma, ma_ring, s, filter_scans)
        if saturating:
            relay = saturation_relay(s_f, slope, amplitude)
        else:
            relay = ideal_relay(s_f, relay, amplitude, hysteresis)
        cycle_update(
            cyc, s, s_f, k * h, h, hysteresis, tp.min_cycles, tp.period_tol, tp.amplitude_tol,
            0.0, 0.0,
        )
        if loop != LOOP_RELAY and not saturating and cyc[CY_N] >= 1.0:
            saturating = True
            cycle_reset(cyc)
        elif cyc[CY_CONVERGED] == 1.0:
            return cyc[CY_PERIOD], cyc[CY_AMPLITUDE]
        elif cyc[CY_N] >= tp.max_cycles:
            break
        plant_advance(ad, b_early, b_late, d, x, ring, head, relay)
    return np.nan, np.nan
