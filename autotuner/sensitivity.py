"""The block's check of its own loop: the sensitivity peak Ms on the identified model (and
|S| at the points the relays measured), and the rule's settings detuned until it is small
enough.

The loop is L = G C with the model and the block's PID (autotuner/pid.py)

    G(s) = K exp(-s (theta + h/2)) / (a s^2 + b s + 1)
    C(s) = Kp (1 + 1/(Ti s) + Td s / (Td/N s + 1))

h/2 [s] is the delay of the scan's sample-and-hold; the derivative acts on the measurement,
which leaves the loop transfer unchanged. Ms = max over w of |1 / (1 + L(jw))|.
"""

import cmath
import math

from .jit import inline, jit
from .tuning import RULE_IMC, RULE_SIMC, tune

POINTS_PER_DECADE = 100
LOW_FACTOR = 1e-3  # the grid starts this far below the lowest corner (and the integrator's)
HIGH_FACTOR = 10.0  # and ends beyond this many times the highest corner, once |L| is small
GAIN_END = 0.05  # |L| below which the grid may end
GAIN_BIG = 0.5  # |L| above which the delay's phase step per point is bounded
PHASE_STEP = 0.2  # that bound [rad]
ARG_STEP = 0.5  # a larger step of arg(1 + L) between points is halved [rad]
MAX_POINTS = 400000  # more points than this: the loop is not judged (Ms inf)
GOLDEN_STEPS = 40  # golden-section steps refining the peak between grid points
DETUNE_STEP = 1.25  # factor of one detuning step
DETUNE_STEPS = 80  # most detuning steps (a factor 1.25^80 = 5.6e7)
BAND_MARGIN = 1.0 / (2.0 - math.pi ** 2 / 8.0)
"""band_gain takes the process's gain at w1 as this many (1.305) times the 1/Ku the relay
measured there: a margin. (It is the most a wave's first harmonic, its odd harmonics k at
most 1/k^2 of it, exceeds its peak, first taken for a Ku from the peak; the block's Ku is
the first harmonic's, measured_gain_scale. Without it an undeclared 5 cv/s slew before
2(4s+1)/(10s+1)^2 with 0.2 s of dead time, tools/actuator_grid.py, has Ms 2.32 on the
process.)"""
BAND_POINTS = 200  # log grid of band_gain from the relay's frequency to the scan's Nyquist
BAND_GAIN_MAX = 1.0  # band_gain below this: the loop crosses over nowhere above w1


@inline
def _pid_shape(ti, td, nf, s):
    """C(s) / Kp of the block's PID at s = jw (ti <= 0: no integral); nf = max(N, 1)."""
    c = 1.0 + 0.0j
    if ti > 0.0:
        c += 1.0 / (ti * s)
    if td > 0.0:
        c += td * s / (td / nf * s + 1.0)
    return c


@inline
def loop_at(K, delay, a, b, kp, ti, td, nf, w):
    """L(jw) (complex) of the model and the PID at w [rad/s]; nf = max(N, 1)."""
    s = 1j * w
    c = _pid_shape(ti, td, nf, s)
    return kp * c * K * cmath.exp(-s * delay) / (a * s * s + b * s + 1.0)


@inline
def _sens(K, delay, a, b, kp, ti, td, nf, w):
    return 1.0 / abs(1.0 + loop_at(K, delay, a, b, kp, ti, td, nf, w))


@inline
def _corner(lo, hi, t):
    """(lo, hi) [rad/s] widened to the corner 1/t of a time constant t [s] > 0."""
    if t > 0.0:
        return min(lo, 1.0 / t), max(hi, 1.0 / t)
    return lo, hi


@inline
def _peak(K, delay, a, b, kp, ti, td, nf, lo, hi):
    """The largest |S| on [lo, hi] [rad/s] by golden-section search in log w."""
    g = 0.5 * (math.sqrt(5.0) - 1.0)
    x0, x3 = math.log(lo), math.log(hi)
    x1, x2 = x3 - g * (x3 - x0), x0 + g * (x3 - x0)
    f1 = _sens(K, delay, a, b, kp, ti, td, nf, math.exp(x1))
    f2 = _sens(K, delay, a, b, kp, ti, td, nf, math.exp(x2))
    for _ in range(GOLDEN_STEPS):
        if f1 > f2:
            x3, x2, f2 = x2, x1, f1
            x1 = x3 - g * (x3 - x0)
            f1 = _sens(K, delay, a, b, kp, ti, td, nf, math.exp(x1))
        else:
            x0, x1, f1 = x1, x2, f2
            x2 = x0 + g * (x3 - x0)
            f2 = _sens(K, delay, a, b, kp, ti, td, nf, math.exp(x2))
    return max(f1, f2)


@jit
def model_ms(K, theta, a, b, kp, ti, td, n_filter, h):
    """Ms of the block's PID (kp, ti [s], td [s], filter Td/n_filter) on the model K
    exp(-s (theta + h/2)) / (a s^2 + b s + 1) (theta, h [s]); inf when the closed loop is
    unstable, nan for invalid input. The model must be stable (a >= 0, b > 0; a = 0 is the
    FOPDT form) and the PID have its integral (ti > 0; ti <= 0 gives nan).

    Stability by the Nyquist argument: the model is stable and L has the integrator's pole,
    so the closed loop is stable iff arg(1 + L) rises by exactly pi/2 (from -pi/2 where
    |L| >> 1, to 0 where |L| << 1) over w in (0, inf); each encirclement of -1 takes 2 pi
    off. The log grid (POINTS_PER_DECADE) is refined where |L| > GAIN_BIG so that the delay
    turns the phase by at most PHASE_STEP per point, and it ends beyond every corner once
    |L| < GAIN_END (1 + L stays in the right half-plane from there on)."""
    args = K + theta + a + b + kp + ti + td + n_filter + h
    if not math.isfinite(args) or theta < 0.0 or a < 0.0 or not b > 0.0 or h < 0.0:
        return math.nan
    if K == 0.0 or kp == 0.0 or not ti > 0.0 or td < 0.0:
        return math.nan
    if K * kp < 0.0:  # positive feedback with an integrator: a real unstable pole
        return math.inf
    # Python floats: in the plain-Python loop the state's numpy scalars would run numpy's
    # complex arithmetic, which rounds differently from numba's (and the jitted loop's
    # result must be the plain one's bit for bit)
    K, theta, a, b = float(K), float(theta), float(a), float(b)
    kp, ti, td = float(kp), float(ti), float(td)
    nf = max(float(n_filter), 1.0)
    delay = theta + 0.5 * float(h)
    gain = K * kp / ti  # L ~ gain / s at low frequency
    lo, hi = min(1.0 / ti, gain), 1.0 / ti
    lo, hi = _corner(lo, hi, b)
    lo, hi = _corner(lo, hi, math.sqrt(a))
    lo, hi = _corner(lo, hi, delay)
    lo, hi = _corner(lo, hi, td)
    lo, hi = _corner(lo, hi, td / nf)
    w = LOW_FACTOR * lo
    w_end = HIGH_FACTOR * hi
    ratio = 10.0 ** (1.0 / POINTS_PER_DECADE)
    z = 1.0 + loop_at(K, delay, a, b, kp, ti, td, nf, w)
    arg = cmath.phase(z)
    ms = 1.0 / abs(z)
    w_ms = w_prev = w
    w_next = w * ratio
    for _ in range(MAX_POINTS):
        if abs(z - 1.0) > GAIN_BIG and delay > 0.0:
            w_next = min(w_next, w + PHASE_STEP / delay)
        z_next = 1.0 + loop_at(K, delay, a, b, kp, ti, td, nf, w_next)
        step = cmath.phase(z_next / z)
        if abs(step) > ARG_STEP and w_next - w > 1e-9 * w:
            w_next = 0.5 * (w + w_next)  # a resonance or a pass near -1: a finer step
            continue
        arg += step
        s = 1.0 / abs(z_next)
        if s > ms:
            ms, w_ms, w_prev = s, w_next, w
        z, w = z_next, w_next
        w_next = w * ratio
        if w > w_end and abs(z - 1.0) < GAIN_END:
            if abs(arg) > math.pi:  # arg near -2 pi k: k encirclements of -1
                return math.inf
            return max(ms, _peak(K, delay, a, b, kp, ti, td, nf, w_prev, w_ms * ratio))
    return math.inf


@jit
def measured_gain_scale(K, a, b, Ku, w):
    """Factor >= 1 that raises the model's gain |K / (a (jw)^2 + b jw + 1)| at the relay's
    oscillation w [rad/s] to the gain the relay measured there, 1 / Ku = |G(j w)|: Ku =
    4B/(pi A) is the relay output's first harmonic 4B/pi over the error's, A (docs/method.md
    3.3). 1 when the model reaches it (or Ku is not a number)."""
    s = 1j * w
    gain = abs(K / (a * s * s + b * s + 1.0))
    least = 1.0 / abs(Ku)
    if gain > 0.0 and least > gain:
        return least / gain
    return 1.0


@jit
def band_gain(kp, ti, td, n_filter, Ku, w1, h):
    """The largest loop gain |L| the settings (kp, ti [s], td [s], filter Td/n_filter) can
    reach above the relay's frequency w1 [rad/s], up to the scan's Nyquist frequency pi/h,
    on a process whose gain falls off at least as 1/w above w1 from BAND_MARGIN times the gain
    the relay measured there, |G(j w1)| = 1/Ku (measured_gain_scale). Below 1 the loop
    crosses over nowhere above w1, whatever the process's phase there: the test measured the
    process up to w1 only, and a model's faster fall above it (a second lag where the process
    has a lead) is no measurement. 0 when Ku or w1 is not a number."""
    if not (math.isfinite(Ku) and Ku != 0.0 and w1 > 0.0 and math.isfinite(w1)):
        return 0.0
    nf = max(n_filter, 1.0)
    w_hi = max(math.pi / h, w1)
    ratio = (w_hi / w1) ** (1.0 / (BAND_POINTS - 1))
    peak = 0.0
    w = w1
    for _ in range(BAND_POINTS):
        c = _pid_shape(ti, td, nf, 1j * w)
        peak = max(peak, abs(kp * c) * BAND_MARGIN / abs(Ku) * w1 / w)
        w *= ratio
    return peak


@jit
def relay_point(Ku, w, delay, eps, A, plant_sign, integrated):
    """(w, Re G, Im G): the process's frequency response at a relay's oscillation w
    [rad/s], as the relay measured it: Ku = 4B/(pi A) of its input's first harmonic A, its
    hysteresis eps (a lag of asin(eps/A)) and a known delay [s] in its loop (a filter, a
    delayed input) taken out. The relay's input is the error (G at -180 deg) or, with
    ``integrated``, its integral (G at -90 deg, |G| = w/Ku). w NaN when not measured."""
    if not (math.isfinite(Ku) and Ku != 0.0 and w > 0.0 and math.isfinite(w) and A > 0.0):
        return math.nan, 0.0, 0.0
    g = -plant_sign / abs(Ku) * cmath.exp(1j * (math.asin(min(eps / A, 1.0)) + w * delay))
    if integrated:
        g *= 1j * w
    return w, g.real, g.imag


@jit
def measured_ms(kp, ti, td, n_filter, points):
    """The largest |S| = 1 / |1 + C(jw) G| of the settings (kp, ti [s], td [s], filter
    Td/n_filter) at the measured points, rows (w [rad/s], Re G, Im G) of relay_point; rows
    with w not a number are skipped, 0 without one. No model enters: the peak on the process
    is at least this (to the describing function's accuracy)."""
    nf = max(n_filter, 1.0)
    worst = 0.0
    for i in range(points.shape[0]):
        w = points[i, 0]
        if not (w > 0.0 and math.isfinite(w)):
            continue
        z = abs(1.0 + kp * _pid_shape(ti, td, nf, 1j * w) * complex(points[i, 1], points[i, 2]))
        worst = max(worst, 1.0 / z if z > 0.0 else math.inf)
    return worst


@inline
def _held_ms(K, theta, a, b, gain_scale, kp, ti, td, n_filter, h):
    """model_ms of the settings on the model, and when gain_scale > 1 the larger of it and
    the Ms on the model with its gain raised by that factor."""
    ms = model_ms(K, theta, a, b, kp, ti, td, n_filter, h)
    if gain_scale > 1.0:
        ms = max(ms, model_ms(K * gain_scale, theta, a, b, kp, ti, td, n_filter, h))
    return ms


@jit
def robust_tune(rule, K, theta, a, b, tau_c, Ku, Tu, n_filter, h, ms_max, theta_alt=math.nan,
                a_alt=math.nan, b_alt=math.nan, gain_scale=1.0, gain_scale_alt=1.0,
                band=False, points=None):
    """(Kp, Ti [s], Td [s], Ms, detune): the rule's settings (autotuner.tuning.tune), detuned
    until model_ms <= ms_max, on the model, when theta_alt is finite also on the alternative
    (K, theta_alt, a_alt, b_alt) the record does not tell apart from it, and when gain_scale
    (gain_scale_alt) > 1 also on the model (the alternative) with its gain raised by that
    factor (measured_gain_scale); Ms is the largest of them. simc and imc raise the
    closed-loop time constant from tau_c (theta when tau_c <= 0, at least one scan h: the
    loop cannot close faster than it samples, and a dead time rounded to 1e-17 s would start
    it at no speed), zn and amigo divide Kp and multiply Ti by the same factor; detune is
    that factor (1.0: the rule's own settings), in steps of DETUNE_STEP. After DETUNE_STEPS
    steps without meeting ms_max: the last (most detuned) settings and their Ms. With
    ``band``, the settings are detuned further until band_gain at the relay's point (Ku, Tu
    [s]) is below BAND_GAIN_MAX: they cross over nowhere above the frequency the test
    measured; with ``points`` (rows of relay_point), until measured_ms <= ms_max there too.
    Non-finite settings from the rule: nan."""
    lam = rule == RULE_SIMC or rule == RULE_IMC
    tc0 = tau_c if tau_c > 0.0 else max(theta, h)
    kp0, ti0, td0 = tune(rule, K, theta, a, b, tau_c, Ku, Tu)
    kp = ti = td = ms = math.nan
    factor = 1.0
    for k in range(DETUNE_STEPS + 1):
        factor = DETUNE_STEP ** k
        if lam:
            kp, ti, td = tune(rule, K, theta, a, b, tc0 * factor, Ku, Tu)
        else:
            kp, ti, td = kp0 / factor, ti0 * factor, td0
        if not (math.isfinite(kp) and math.isfinite(ti) and math.isfinite(td)):
            return math.nan, math.nan, math.nan, math.nan, factor
        ms = _held_ms(K, theta, a, b, gain_scale, kp, ti, td, n_filter, h)
        if math.isfinite(theta_alt):
            ms = max(ms, _held_ms(K, theta_alt, a_alt, b_alt, gain_scale_alt, kp, ti, td,
                                  n_filter, h))
        measured = 0.0
        if points is not None:
            measured = measured_ms(kp, ti, td, n_filter, points)
        if ms <= ms_max and measured <= ms_max and (
                not band or band_gain(kp, ti, td, n_filter, Ku, 2.0 * math.pi / Tu,
                                      h) < BAND_GAIN_MAX):
            break
    return kp, ti, td, ms, factor
