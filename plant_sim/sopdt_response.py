"""The index I of an SOPDT model in one jitted loop, its step response built on the fly.

For K e^{-theta s} / (a s^2 + b s + 1) in the state z = [y - K, y'] (A = [[0, 1], [-1/a, -b/a]],
z(0) = [-K, 0] at the step), the unit-step response is y(tau) = K (1 - E00(tau)) with
E = e^{A tau} and tau = t - theta. The first column of E at the samples tau0 + j h follows
from E(tau0) (``expm2``) by j steps of e^{A h}, so no response array is
built. With a == 0 the model is K e^{-theta s} / (b s + 1): E00 = e^{-tau/b}.
"""

import math

import numpy as np

from autotuner.jit import jit
from autotuner.sopdt_state import expm2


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
        if a > 0.0:
            e = np.empty((2, 2))
            expm2(a, b, tau0, e)
            c0 = e[0, 0]
            c1 = e[1, 0]
            expm2(a, b, h, e)
            m00 = e[0, 0]
            m01 = e[0, 1]
            m10 = e[1, 0]
            m11 = e[1, 1]
        else:  # first order: the scalar e^{-tau/b} in c0; c1 stays 0
            c0 = math.exp(-tau0 / b)
            c1 = 0.0
            m00 = math.exp(-h / b)
            m01 = 0.0
            m10 = 0.0
            m11 = 0.0
        if k0 == 0:
            first = abs(y_ref[0] - K * (1.0 - c0))
        for k in range(k0, n):
            last = abs(y_ref[k] - K * (1.0 - c0))
            total += last
            c0, c1 = m00 * c0 + m01 * c1, m10 * c0 + m11 * c1
    return h * (total - 0.5 * (first + last))
