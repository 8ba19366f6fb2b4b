"""Exact discretisation of the SOPDT model 1/(a s^2 + b s + 1) in the state [y, y'] (any
damping): used by the refinement's model loops and the pretest record fit."""

import math

from .jit import inline, jit


@jit  # a kernel of its own: inlined at 11 call sites it took 1.5 s more to compile
def expm2(a, b, t, out):
    """out = e^{A t} for A = [[0, 1], [-1/a, -b/a]], a > 0, b > 0, t >= 0 (any damping).

    Putzer's formula: e^{A t} = e^{mu t} (c I + s (A - mu I)), mu = -b / (2a). Complex or
    double poles: c = cos(r t), s = sin(r t) / r (c = 1, s = t). Real poles lam2 < lam1 < 0
    (r = (lam1 - lam2) / 2): e^{mu t} cosh(r t) and e^{mu t} sinh(r t) / r are formed as
    e^{lam1 t} times (1 +- e^{-2 r t}) / 2 with expm1, so a fast pole (r t beyond ~700) does not
    overflow cosh into inf * 0 = NaN and near critical damping (r -> 0) nothing cancels;
    lam1 = 1 / (a lam2) keeps the slow pole accurate when |lam1| << |lam2|."""
    mu = -0.5 * b / a
    disc = 1.0 - 4.0 * a / (b * b)  # the sign of mu^2 - 1/a
    if disc > 0.0:
        r = -mu * math.sqrt(disc)
        lam1 = 1.0 / (a * (mu - r))
        e1 = math.exp(lam1 * t)
        w = -math.expm1(-2.0 * r * t)  # 1 - e^{-2 r t}
        gc = e1 * (1.0 - 0.5 * w)
        gs = e1 * w / (2.0 * r)
    else:
        q = 1.0 / a - mu * mu
        if q > 0.0:
            r = math.sqrt(q)
            c = math.cos(r * t)
            s = math.sin(r * t) / r
        else:
            c = 1.0
            s = t
        g = math.exp(mu * t)
        gc = g * c
        gs = g * s
    out[0, 0] = gc - mu * gs
    out[0, 1] = gs
    out[1, 0] = -gs / a
    out[1, 1] = gc + (-b / a - mu) * gs


@inline
def input_weight(a, b, e, out):
    """out = int_0^t e^{As} ds B = A^-1 (e^{At} - I) B with B = [0, 1/a]; e = e^{At}."""
    v0 = e[0, 1] / a
    v1 = (e[1, 1] - 1.0) / a
    out[0] = -b * v0 - a * v1
    out[1] = v0


@jit
def step_weights(a, b, t, e, g):
    """e = e^{A t} (2x2) and g = A^-1 (e^{A t} - I) [0, 1/a]: the exact update of the state
    [y, y'] of 1/(a s^2 + b s + 1) over t under a constant unit input (ZOH)."""
    expm2(a, b, t, e)
    input_weight(a, b, e, g)
