"""PID tuning rules for the identified SOPDT model K exp(-theta s)/(a s^2 + b s + 1).

Every rule returns the ideal (ISA, "standard") form

    u = Kp * (e + (1/Ti) * integral(e dt) + Td * de/dt)

with Kp in output units per pv unit and Ti, Td in seconds. A negative K (reverse-acting plant)
gives a negative Kp with every rule (negative feedback either way); Ti and Td stay positive.
Invalid input gives (nan, nan, nan).
"""

import math

from autotuner.identify import time_constants
from autotuner.jit import inline, jit

RULE_SIMC = 0
RULE_ZN = 1
RULE_IMC = 2
RULE_AMIGO = 3
RULE_NAMES = ("simc", "zn", "imc", "amigo")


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
    """Ziegler-Nichols ultimate-cycle PID in its "no overshoot" form from the ultimate gain Ku
    (signed: the sign of the plant gain) and period Tu [s]:
    Kp = 0.2 Ku, Ti = Tu/2, Td = Tu/3. nan if Ku == 0 or Tu <= 0.

    The classic constants (0.6 Ku, Tu/2, Tu/8) put the loop at the ultimate frequency at
    L = -0.6 (1 + j (pi/4 - 1/pi)) on every plant, so Ms >= |S| there = 2.05 with an ideal
    derivative and 2.19 with the block's filter Td/10, whatever the plant (2.21-2.79 on the
    paper's five plants). The same rule detuned puts that point at -0.2 (1 + j (2 pi/3 -
    1/pi)), |S| = 1.14 (1.26 with the filter); see docs/method.md.
    """
    if not (math.isfinite(Ku) and math.isfinite(Tu)) or Ku == 0.0 or Tu <= 0.0:
        return math.nan, math.nan, math.nan
    return 0.2 * Ku, 0.5 * Tu, Tu / 3.0


@jit
def imc_pid(K, theta, a, b, lam):
    """IMC-PID for K exp(-theta s)/(a s^2 + b s + 1) (Lee, Park, Lee and Brosilow 1998,
    "PID controller tuning for desired closed-loop responses for SI/SO systems", AIChE J.
    44(1):106-115, SOPDT case), ideal form (Kp, Ti [s], Td [s]).

    The IMC controller q = (a s^2 + b s + 1)/(K (lam s + 1)^2) gives the ideal feedback
    controller c(s) = (a s^2 + b s + 1)/(K ((lam s + 1)^2 - exp(-theta s))) = f(s)/s; the PID
    is the Maclaurin series of f: Kp = f'(0), Kp/Ti = f(0), Kp Td = f''(0)/2. With
    d = 2 lam + theta:

        Ti = b - (2 lam^2 - theta^2) / (2 d)
        Kp = Ti / (K d)
        Td = Ti - b + (a - theta^3 / (6 d)) / Ti

    lam [s] is the closed-loop time constant; lam <= 0 selects lam = theta. Valid for
    overdamped and underdamped models alike (it uses a, b directly). A negative Td (large lam)
    is set to 0 (PI); Ti <= 0 or d <= 0 gives nan.
    """
    if not (math.isfinite(K) and math.isfinite(theta) and math.isfinite(a)):
        return math.nan, math.nan, math.nan
    if not (math.isfinite(b) and math.isfinite(lam)):
        return math.nan, math.nan, math.nan
    if K == 0.0 or theta < 0.0 or a <= 0.0 or b <= 0.0:
        return math.nan, math.nan, math.nan
    lam = lam if lam > 0.0 else theta
    d = 2.0 * lam + theta
    if d <= 0.0:
        return math.nan, math.nan, math.nan
    ti = b - (2.0 * lam * lam - theta * theta) / (2.0 * d)
    if ti <= 0.0:
        return math.nan, math.nan, math.nan
    td = ti - b + (a - theta * theta * theta / (6.0 * d)) / ti
    return ti / (K * d), ti, max(td, 0.0)


@inline
def fopdt_half_rule(theta, a, b):
    """FOPDT (T [s], L [s]) approximating exp(-theta s)/(a s^2 + b s + 1) by Skogestad's half
    rule (Skogestad 2003): with T1 >= T2, T = T1 + T2/2, L = theta + T2/2. An underdamped
    model (no real T1, T2) is treated as critically damped with T1 = T2 = b/2, which keeps
    the same average residence time T + L = b + theta."""
    t1, t2 = time_constants(a, b)
    if math.isnan(t1):
        t1 = t2 = 0.5 * b
    return t1 + 0.5 * t2, theta + 0.5 * t2


@jit
def amigo_pid(K, theta, a, b):
    """AMIGO PID (Astrom and Hagglund, "Advanced PID Control", ISA 2006, section 7.6; also
    "Revisiting the Ziegler-Nichols step response method", J. Process Control 14 (2004)
    635-650) for the FOPDT K exp(-L s)/(T s + 1) that approximates the SOPDT model by the half
    rule (``fopdt_half_rule``), ideal form:

        Kp = (0.2 + 0.45 T/L) / K
        Ti = L (0.4 L + 0.8 T) / (L + 0.1 T)
        Td = 0.5 L T / (0.3 L + T)

    nan when L <= 0 (the rule needs a dead time) or the model is invalid.
    """
    if not (math.isfinite(K) and math.isfinite(theta) and math.isfinite(a) and math.isfinite(b)):
        return math.nan, math.nan, math.nan
    if K == 0.0 or theta < 0.0 or a <= 0.0 or b <= 0.0:
        return math.nan, math.nan, math.nan
    T, L = fopdt_half_rule(theta, a, b)
    if not L > 0.0:
        return math.nan, math.nan, math.nan
    kp = (0.2 + 0.45 * T / L) / K
    ti = L * (0.4 * L + 0.8 * T) / (L + 0.1 * T)
    td = 0.5 * L * T / (0.3 * L + T)
    return kp, ti, td


TD_ROUNDING = 1e-9
"""A derivative time below this share of Ti is rounding (the lag of a first-order model
fitted as a second-order one, held at 1e-20 s, say): Td is 0, a PI."""


@inline
def _rule(rule, K, theta, a, b, tau_c, Ku, Tu):
    if rule == RULE_SIMC:
        return simc_pid(K, theta, a, b, tau_c)
    if rule == RULE_ZN:
        if not (math.isfinite(K) and K != 0.0):
            return math.nan, math.nan, math.nan
        return ziegler_nichols_pid(math.copysign(Ku, K), Tu)
    if rule == RULE_IMC:
        return imc_pid(K, theta, a, b, tau_c)
    if rule == RULE_AMIGO:
        return amigo_pid(K, theta, a, b)
    return math.nan, math.nan, math.nan


@jit
def tune(rule, K, theta, a, b, tau_c, Ku, Tu):
    """(Kp, Ti [s], Td [s]) by rule RULE_SIMC or RULE_IMC (use K, theta, a, b, tau_c),
    RULE_AMIGO (K, theta, a, b) or RULE_ZN (Ku, Tu and the sign of K: the relay measures
    Ku = 4B/(pi A) > 0 whatever the plant's direction); nan for an unknown rule. Td below
    TD_ROUNDING Ti is 0."""
    kp, ti, td = _rule(rule, K, theta, a, b, tau_c, Ku, Tu)
    if td < TD_ROUNDING * ti:
        td = 0.0
    return kp, ti, td
