"""PID tuning rules for the identified SOPDT model K exp(-theta s)/(a s^2 + b s + 1).

Every rule returns the ideal (ISA, "standard") form

    u = Kp * (e + (1/Ti) * integral(e dt) + Td * de/dt)

with Kp in output units per pv unit and Ti, Td in seconds. A negative K (reverse-acting plant)
gives a negative Kp; Ti and Td stay positive. Invalid input gives (nan, nan, nan).
"""

import math

from autotuner.identify import time_constants
from autotuner.jit import jit

RULE_SIMC = 0
RULE_ZN = 1
RULE_NAMES = ("simc", "zn")


@jit
def simc_pid(K, theta, a, b, tau_c):
    """SIMC (Skogestad 2003) PID (Kp, Ti [s], Td [s]) for K exp(-theta s)/(a s^2 + b s + 1).

    tau_c [s] is the closed-loop time constant; tau_c <= 0 selects the default tau_c = theta.
    With L = tau_c + theta:
    - overdamped/critical (b^2 >= 4a), T1 >= T2: series PID Kc = T1/(K L),
      tauI = min(T1, 4 L), tauD = T2, converted to the ideal form
      Kp = Kc (1 + tauD/tauI), Ti = tauI + tauD, Td = tauI tauD/(tauI + tauD);
    - underdamped (b^2 < 4a), no real T1, T2: the ideal PID cancels the whole denominator,
      Kp = b/(K L), Td = a/b, and only the integral time is clamped, Ti = min(b, 4 L).
    Unclamped, both cases give Kp = b/(K L), Ti = b, Td = a/b, i.e. loop exp(-theta s)/(L s).
    """
    if not (math.isfinite(K) and math.isfinite(theta) and math.isfinite(a)):
        return math.nan, math.nan, math.nan
    if not (math.isfinite(b) and math.isfinite(tau_c)):
        return math.nan, math.nan, math.nan
    if K == 0.0 or theta < 0.0 or a <= 0.0 or b <= 0.0:
        return math.nan, math.nan, math.nan
    lam = (tau_c if tau_c > 0.0 else theta) + theta
    if lam <= 0.0:
        return math.nan, math.nan, math.nan
    t1, t2 = time_constants(a, b)
    if math.isnan(t1):
        return b / (K * lam), min(b, 4.0 * lam), a / b
    kc = t1 / (K * lam)
    tau_i = min(t1, 4.0 * lam)
    return kc * (1.0 + t2 / tau_i), tau_i + t2, tau_i * t2 / (tau_i + t2)


@jit
def ziegler_nichols_pid(Ku, Tu):
    """Classic Ziegler-Nichols PID from the ultimate gain Ku and period Tu [s]:
    Kp = 0.6 Ku, Ti = Tu/2, Td = Tu/8. nan if Ku == 0 or Tu <= 0."""
    if not (math.isfinite(Ku) and math.isfinite(Tu)) or Ku == 0.0 or Tu <= 0.0:
        return math.nan, math.nan, math.nan
    return 0.6 * Ku, 0.5 * Tu, 0.125 * Tu


@jit
def tune(rule, K, theta, a, b, tau_c, Ku, Tu):
    """(Kp, Ti [s], Td [s]) by rule RULE_SIMC (uses K, theta, a, b, tau_c) or RULE_ZN (uses Ku,
    Tu); nan for an unknown rule."""
    if rule == RULE_SIMC:
        return simc_pid(K, theta, a, b, tau_c)
    if rule == RULE_ZN:
        return ziegler_nichols_pid(Ku, Tu)
    return math.nan, math.nan, math.nan
