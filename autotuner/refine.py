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
from typing import NamedTuple

import numpy as np

from .detectors import (
    CY_AMPLITUDE,
    CY_CONVERGED,
    CY_N,
    CY_PERIOD,
    cycle_reset,
    cycle_update,
    delayed,
    moving_average,
    moving_average_reset,
)
from .jit import jit
from .relay import ideal_relay, saturation_relay
from .sopdt_state import expm2, step_weights


class _Loop(NamedTuple):
    RELAY: int = 0  # ideal relay on the error (first experiment, relay part)
    SATURATION: int = 1  # saturation relay on the error
    SATURATION_INTEGRAL: int = 2  # saturation relay on the integrated error (second experiment)
    RELAY_INTEGRAL: int = 3  # ideal relay on the integrated error (second experiment)


Loop = _Loop()
"""The experiment's loops; constants of a NamedTuple are plain int64 in jitted code, so one
compiled model_cycle serves all four (a literal int would compile one per value)."""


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
    expm2(a, b, h, ad)
    step_weights(a, b, h - f, e_late, b_late)
    b_early[0] = 0.0
    b_early[1] = 0.0
    if f > 0.0:
        e_f = np.empty((2, 2))
        g_f = np.empty(2)
        step_weights(a, b, f, e_f, g_f)
        b_early[0] = e_late[0, 0] * g_f[0] + e_late[0, 1] * g_f[1]
        b_early[1] = e_late[1, 0] * g_f[0] + e_late[1, 1] * g_f[1]
    c[0] = K
    c[1] = 0.0
    return d, f > 0.0


@jit
def model_cycle(
    K, theta, a, b, h, loop, slope, amplitude, hysteresis, filter_scans, expected_period, tp,
    work,
):
    """(period [s], amplitude) of the model in one of the experiment's loops (amplitude: first
    harmonic of the relay's input signal).

    The loop starts from rest; the saturation loops first run one ideal-relay cycle to reach
    the oscillation. The relays of the first experiment's loops act on the moving average of
    ``filter_scans`` samples (the ideal one with the given hysteresis), delayed by
    ``work.relay_delay`` scans, as in the experiment (the integrated error of the second is
    not averaged, and delayed by ``work.relay2_delay``); the detectors are the
    experiment's, with its tolerances. NaN where the loop does not converge within the cycle
    budget. ``work``: the block state record, whose model_* fields hold the detectors' memory
    (record fields carry no reference count, which arrays inlined into the loop would)."""
    ad = np.empty((2, 2))
    b_early = np.empty(2)
    b_late = np.empty(2)
    c = np.empty(2)
    d, _ = discretize_sopdt(K, theta, a, b, h, ad, b_early, b_late, c)
    # the two states and the weights as scalars: plant_sim's kernel for n = 2 (same operations,
    # same order), without its loops over n
    a00, a01, a10, a11 = ad[0, 0], ad[0, 1], ad[1, 0], ad[1, 1]
    be0, be1, bl0, bl1 = b_early[0], b_early[1], b_late[0], b_late[1]
    c0 = c[0]
    x0 = 0.0
    x1 = 0.0
    # past inputs, newest at head, in plant_sim.model's ring layout (a power of two >= d + 2)
    size = 2
    while size < d + 2:
        size *= 2
    ring = np.zeros(size)
    mask = size - 1
    head = 0
    cyc = work.model_cycle
    cycle_reset(cyc)
    ma = work.model_ma
    moving_average_reset(ma)
    ma_ring = work.model_ma_ring
    sign = 1.0 if K > 0.0 else -1.0
    integral = loop == Loop.SATURATION_INTEGRAL or loop == Loop.RELAY_INTEGRAL
    saturation = loop == Loop.SATURATION or loop == Loop.SATURATION_INTEGRAL
    delay = work.relay_delay  # the relays' input delays (autotuner.phases._delay_the_relay)
    if integral:
        filter_scans = 1
        delay = work.relay2_delay
    delay_ring = work.model_delay_ring
    delay_ring[:] = 0.0
    z = 0.0
    relay = 0.0
    saturating = False
    period = np.nan
    cycle_amplitude = np.nan
    max_scans = int((tp.max_cycles + 3) * 2.0 * expected_period / h)
    for k in range(max_scans):
        y = c0 * x0  # c = [K, 0], no feedthrough
        s = -sign * y
        if integral:
            z += s * h
            s = z
        s_f = moving_average(ma, ma_ring, s, filter_scans)
        s_r = delayed(delay_ring, s_f, delay, k)
        if saturating:
            relay = saturation_relay(s_r, slope, amplitude)
        else:
            relay = ideal_relay(s_r, relay, amplitude, hysteresis)
        ended = cycle_update(
            cyc, s, s_f, k * h, h, hysteresis, tp.min_cycles, tp.period_tol, tp.amplitude_tol,
            0.0, 0.0,
        )
        if ended == 1:  # the cycle count and the convergence change only here
            if saturation and not saturating:
                saturating = True
                cycle_reset(cyc)
            elif cyc[CY_CONVERGED] == 1.0:
                period = cyc[CY_PERIOD]
                cycle_amplitude = cyc[CY_AMPLITUDE]
                break
            elif cyc[CY_N] >= tp.max_cycles:
                break
        # plant_advance: push u[k], x[k+1] = ad x[k] + b_early u[k-d-1] + b_late u[k-d]
        head = (head + 1) & mask
        # unsigned indices (the masked values are >= 0): numba checks a signed index for
        # wraparound on every access
        ring[np.uint64(head)] = relay
        u_late = ring[np.uint64((head - d) & mask)]
        u_early = ring[np.uint64((head - d - 1) & mask)]
        x0_next = be0 * u_early + bl0 * u_late + a00 * x0 + a01 * x1
        x1 = be1 * u_early + bl1 * u_late + a10 * x0 + a11 * x1
        x0 = x0_next
    return period, cycle_amplitude
