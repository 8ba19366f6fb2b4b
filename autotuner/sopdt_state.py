"""Exact discretisation of the SOPDT model 1/(a s^2 + b s + 1) in the state [y, y'] (any
damping): used by the refinement's model loops and the pretest record fit."""

import math

from .jit import inline


@inline
def expm2(a, b, t, out):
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


@inline
def input_weight(a, b, e, out):
    """out = int_0^t e^{As} ds B = A^-1 (e^{At} - I) B with B = [0, 1/a]; e = e^{At}."""
    v0 = e[0, 1] / a
    v1 = (e[1, 1] - 1.0) / a
    out[0] = -b * v0 - a * v1
    out[1] = v0
