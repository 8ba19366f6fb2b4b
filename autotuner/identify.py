"""Closed-form SOPDT identification from relay experiments (Kula 2023; docs/method.md 4.3).

Model: G(s) = K exp(-theta s) / (a s^2 + b s + 1), a = T1*T2 [s^2], b = T1 + T2 [s].
Frequencies are in rad/s, times in s. Every kernel is jitted, never raises, and returns NaN
(or a status integer) on bad input.
"""

import math

from autotuner.jit import inline, jit

THETA_PRETEST = 0
"""Dead time taken from the gain pretest (falling edge of the relay to the response)."""
THETA_LIMIT_CYCLE = 1
"""Dead time taken from the limit cycle (relay switch to the sign change of dy/dt)."""
THETA_CRITICAL_CAP = 2
"""Limit-cycle dead time exceeded theta_c of the critically damped model, theta_c used."""
THETA_STEP_FIT = 3
"""Dead time fitted to the recorded falling-edge response (noisy process)."""

_SINGULAR_TOL = 1e-12


@jit
def solve_ab(theta, w1, w2, lag1=0.0, lag2=0.0):
    """Solve for (a [s^2], b [s]) from the -180 deg frequency w1 and the -90 deg frequency w2.

    Equations tan(phi_i)*(a*w_i^2 - 1) = b*w_i with phi1 = (theta + lag1)*w1,
    phi2 = (theta + lag2)*w2 + pi/2, multiplied by cos(phi_i) so no tangent can overflow.
    ``lag1`` / ``lag2`` [s] are pure delays the first / second loop adds to the plant's (a
    linear-phase filter or a delay on the relay's input). (nan, nan) if theta, w1, w2 are not
    finite and positive or the system is singular; a and b are returned unchecked otherwise.
    """
    if not (math.isfinite(theta) and math.isfinite(w1) and math.isfinite(w2)):
        return math.nan, math.nan
    if theta <= 0.0 or w1 <= 0.0 or w2 <= 0.0:
        return math.nan, math.nan
    phi1 = (theta + lag1) * w1
    phi2 = (theta + lag2) * w2 + 0.5 * math.pi
    s1, c1 = math.sin(phi1), math.cos(phi1)
    s2, c2 = math.sin(phi2), math.cos(phi2)
    # [s1 w1^2, -c1 w1] [a]   [s1]
    # [s2 w2^2, -c2 w2] [b] = [s2]
    m11, m12 = s1 * w1 * w1, -c1 * w1
    m21, m22 = s2 * w2 * w2, -c2 * w2
    det = m11 * m22 - m12 * m21
    rows = math.hypot(m11, m12) * math.hypot(m21, m22)
    if not abs(det) > _SINGULAR_TOL * rows:
        return math.nan, math.nan
    a = (s1 * m22 - m12 * s2) / det
    b = (m11 * s2 - m21 * s1) / det
    return a, b


@jit
def solve_ab_ultimate(K, theta, w1, Ku1, lag1=0.0):
    """Solve for (a [s^2], b [s]) from the static gain and the -180 deg point alone:
    G(j w1) = -1/Ku1 with G = K exp(-theta s)/(a s^2 + b s + 1) gives
    1 - a w1^2 = -|K| Ku1 cos(phi), b w1 = |K| Ku1 sin(phi), phi = (theta + lag1) w1.
    ``lag1`` [s] as in solve_ab. (nan, nan) on non-finite or non-positive input; a and b are
    returned unchecked otherwise."""
    if not (math.isfinite(K) and math.isfinite(theta) and math.isfinite(w1)):
        return math.nan, math.nan
    if not (math.isfinite(Ku1) and Ku1 > 0.0 and w1 > 0.0 and theta >= 0.0 and K != 0.0):
        return math.nan, math.nan
    g = abs(K) * Ku1
    phi = (theta + lag1) * w1
    return (1.0 + g * math.cos(phi)) / (w1 * w1), g * math.sin(phi) / w1


@inline
def time_constants(a, b):
    """(T1, T2) [s], T1 >= T2, roots of a s^2 + b s + 1; (nan, nan) if underdamped or a, b <= 0."""
    if not (math.isfinite(a) and math.isfinite(b)) or a <= 0.0 or b <= 0.0:
        return math.nan, math.nan
    disc = b * b - 4.0 * a
    if disc < 0.0:
        return math.nan, math.nan
    t1 = 0.5 * (b + math.sqrt(disc))
    return t1, a / t1


@inline
def critically_damped(K, Ku1, w1):
    """(Tm [s], theta_c [s]) of K exp(-theta_c s)/(Tm s + 1)^2 through the point (Ku1, w1).

    The model has gain 1/Ku1 and phase -pi at w1 [rad/s]. nan if K*Ku1 <= 1 or w1 <= 0
    (for a reverse-acting plant pass |K| and |Ku1|).
    """
    x = K * Ku1 - 1.0
    if not (math.isfinite(x) and math.isfinite(w1)) or x <= 0.0 or w1 <= 0.0:
        return math.nan, math.nan
    r = math.sqrt(x)
    return r / w1, (math.pi - 2.0 * math.atan(r)) / w1


@inline
def ultimate_gain(B, A):
    """Describing-function gain 4B/(pi A) of an ideal relay of amplitude B; A = half peak-to-peak
    output amplitude (pv units). nan if A is not finite and positive."""
    if not (math.isfinite(A) and math.isfinite(B)) or A <= 0.0:
        return math.nan
    return 4.0 * B / (math.pi * A)
