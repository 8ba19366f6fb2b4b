"""The index I of an SOPDT model in one jitted loop, its step response built on the fly.

For K e^{-theta s} / (a s^2 + b s + 1) in the state z = [y - K, y'] (A = [[0, 1], [-1/a, -b/a]],
z(0) = [-K, 0] at the step), the unit-step response is y(tau) = K (1 - E00(tau)) with
E = e^{A tau} and tau = t - theta. The first column of E at the samples tau0 + j h follows
from E(tau0) (``expm2``) by j steps of e^{A h}, so no response array is
built. With a == 0 the model is K e^{-theta s} / (b s + 1): E00 = e^{-tau/b}.

The samples are split into four consecutive stretches, each started from its own E(tau)
and stepped side by side: a step of one recurrence waits for the one before (a multiply
and an add), so four independent ones run in about the time of one.
"""

import math

import numpy as np

from autotuner.jit import inline, jit
from autotuner.sopdt_state import expm2


@inline
def _column(a, b, tau, e):
    """First column (c0, c1) of e^{A tau}: the state z / -K of the step response at tau."""
    if a > 0.0:
        expm2(a, b, tau, e)
        return e[0, 0], e[1, 0]
    return math.exp(-tau / b), 0.0  # first order: the scalar e^{-tau/b}


@jit
def sopdt_abs_error_trapezoid(y_ref, K, a, b, h, k0, tau0):
    """Trapezoid sum (times h) of |y_ref[k] - y_k| over k = 0 .. n-1, n = len(y_ref) >= 2.

    y_k = 0 for k < k0 and K (1 - E00(tau0 + (k - k0) h)) from k0 on (0 <= k0 <= n), for the
    SOPDT model K / (a s^2 + b s + 1) (a > 0, b > 0) or K / (b s + 1) (a == 0, b > 0).
    """
    n = y_ref.shape[0]
    total = 0.0
    for k in range(k0):  # before the dead time the model is 0
        total += abs(y_ref[k])
    first = abs(y_ref[0])
    last = abs(y_ref[n - 1])
    if k0 < n:
        e = np.empty((2, 2))
        if a > 0.0:
            expm2(a, b, h, e)
            m00, m01, m10, m11 = e[0, 0], e[0, 1], e[1, 0], e[1, 1]
        else:
            m00, m01, m10, m11 = math.exp(-h / b), 0.0, 0.0, 0.0
        span = (n - k0) // 4  # samples of each stretch; the rest continues the last one
        p0, p1 = _column(a, b, tau0, e)
        q0, q1 = _column(a, b, tau0 + span * h, e)
        r0, r1 = _column(a, b, tau0 + 2 * span * h, e)
        s0, s1 = _column(a, b, tau0 + 3 * span * h, e)
        if k0 == 0:
            first = abs(y_ref[0] - K * (1.0 - p0))
        t_p = t_q = t_r = t_s = 0.0
        for i in range(k0, k0 + span):
            t_p += abs(y_ref[i] - K * (1.0 - p0))
            t_q += abs(y_ref[i + span] - K * (1.0 - q0))
            t_r += abs(y_ref[i + 2 * span] - K * (1.0 - r0))
            last = abs(y_ref[i + 3 * span] - K * (1.0 - s0))
            t_s += last
            p0, p1 = m00 * p0 + m01 * p1, m10 * p0 + m11 * p1
            q0, q1 = m00 * q0 + m01 * q1, m10 * q0 + m11 * q1
            r0, r1 = m00 * r0 + m01 * r1, m10 * r0 + m11 * r1
            s0, s1 = m00 * s0 + m01 * s1, m10 * s0 + m11 * s1
        for k in range(k0 + 4 * span, n):
            last = abs(y_ref[k] - K * (1.0 - s0))
            t_s += last
            s0, s1 = m00 * s0 + m01 * s1, m10 * s0 + m11 * s1
        total += (t_p + t_q) + (t_r + t_s)
    return h * (total - 0.5 * (first + last))
