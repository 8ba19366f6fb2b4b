"""Gain, operating point and dead time fitted to the recorded pretest, for a noisy process.

The pretest's own detectors (steady state, threshold timer) must clear the noise, so they
end late and average little. The block therefore records pv from the start of the freeze to
the end of the dead-time phase (block means, so nothing is lost to decimation) and, once w1
and w2 are measured, fits the whole record: every candidate theta fixes a and b through the
closed form, and

    pv(t) = y0 + G (S(t - t_step - theta) - S(t - t_edge - theta)),   G = K B step_sign,

with S the unit step response of 1/(a s^2 + b s + 1), is linear in y0 and G. The residual is
minimised over theta by a grid search refined by golden section. Times in s, frequencies in
rad/s.
"""

import math

from .identify import solve_ab
from .jit import inline, jit

GRID = 64
GOLDEN_STEPS = 40

# recorder memory slots
REC_COUNT = 0  # blocks stored
REC_DECIM = 1  # scans per block
REC_SUM = 2  # sum and count of the running block
REC_N = 3
REC_SLOTS = 4


@inline
def unit_step(tau, a, b):
    """Unit step response of 1/(a s^2 + b s + 1) at tau [s] (0 for tau <= 0), any damping."""
    if tau <= 0.0:
        return 0.0
    disc = b * b - 4.0 * a
    if disc > 1e-12 * b * b:
        r = math.sqrt(disc)
        t1 = 0.5 * (b + r)
        t2 = a / t1
        return 1.0 - (t1 * math.exp(-tau / t1) - t2 * math.exp(-tau / t2)) / (t1 - t2)
    if disc < -1e-12 * b * b:
        T = math.sqrt(a)
        xi = b / (2.0 * T)
        wd = math.sqrt(1.0 - xi * xi) / T
        return 1.0 - math.exp(-xi * tau / T) * (
            math.cos(wd * tau) + xi / math.sqrt(1.0 - xi * xi) * math.sin(wd * tau)
        )
    T = 0.5 * b
    return 1.0 - (1.0 + tau / T) * math.exp(-tau / T)


@inline
def record_reset(info):
    info[REC_COUNT] = 0.0
    info[REC_DECIM] = 1.0
    info[REC_SUM] = 0.0
    info[REC_N] = 0.0


@inline
def record_sample(buf, info, pv):
    """Append pv to the record as block means of REC_DECIM scans; a full buffer merges
    neighbouring blocks and doubles the block length."""
    info[REC_SUM] += pv
    info[REC_N] += 1.0
    if info[REC_N] < info[REC_DECIM]:
        return
    n = int(info[REC_COUNT])
    buf[n] = info[REC_SUM] / info[REC_N]
    info[REC_SUM] = 0.0
    info[REC_N] = 0.0
    n += 1
    if n == buf.shape[0]:
        half = n // 2
        for i in range(half):
            buf[i] = 0.5 * (buf[2 * i] + buf[2 * i + 1])
        n = half
        info[REC_DECIM] *= 2.0
    info[REC_COUNT] = n


@jit
def _fit_at(theta, buf, info, h, step_scan, edge_scan, w1, w2, lag1):
    """(residual sum of squares, y0, G) of the linear fit at theta; inf without a model."""
    a, b = solve_ab(theta, w1, w2, lag1)
    if not (a > 0.0 and b > 0.0):
        return math.inf, math.nan, math.nan
    n = int(info[REC_COUNT])
    decim = info[REC_DECIM]
    offset = buf[0]  # sums about the first sample: no cancellation for a large pv
    sx = sxx = sy = sxy = syy = 0.0
    for i in range(n):
        k = (i + 0.5) * decim - 0.5  # block centre, scans from the record start
        x = unit_step((k - step_scan) * h - theta, a, b)
        x -= unit_step((k - edge_scan) * h - theta, a, b)
        y = buf[i] - offset
        sx += x
        sxx += x * x
        sy += y
        sxy += x * y
        syy += y * y
    det = n * sxx - sx * sx
    if det <= 0.0:
        return math.inf, math.nan, math.nan
    g = (n * sxy - sx * sy) / det
    y0 = (sy - g * sx) / n
    sse = syy - y0 * sy - g * sxy
    return sse, y0 + offset, g


@jit
def fit_pretest(buf, info, h, step_scan, edge_scan, w1, w2, lag1, theta_max):
    """(theta [s], y0, G) minimising the residual over theta in (0, theta_max]; NaNs when
    the record is too short or no theta gives a model. ``lag1``: see identify.solve_ab."""
    if info[REC_COUNT] < 16 or not theta_max > 0.0:
        return math.nan, math.nan, math.nan
    best = 0.0
    best_sse = math.inf
    step = theta_max / GRID
    for k in range(1, GRID + 1):
        e, _, _ = _fit_at(k * step, buf, info, h, step_scan, edge_scan, w1, w2, lag1)
        if e < best_sse:
            best_sse = e
            best = k * step
    if best_sse == math.inf:
        return math.nan, math.nan, math.nan
    lo = max(0.0, best - step)
    hi = min(theta_max, best + step)
    g = 0.5 * (math.sqrt(5.0) - 1.0)
    x1 = hi - g * (hi - lo)
    x2 = lo + g * (hi - lo)
    f1, _, _ = _fit_at(x1, buf, info, h, step_scan, edge_scan, w1, w2, lag1)
    f2, _, _ = _fit_at(x2, buf, info, h, step_scan, edge_scan, w1, w2, lag1)
    for _ in range(GOLDEN_STEPS):
        if f1 < f2:
            hi = x2
            x2 = x1
            f2 = f1
            x1 = hi - g * (hi - lo)
            f1, _, _ = _fit_at(x1, buf, info, h, step_scan, edge_scan, w1, w2, lag1)
        else:
            lo = x1
            x1 = x2
            f1 = f2
            x2 = lo + g * (hi - lo)
            f2, _, _ = _fit_at(x2, buf, info, h, step_scan, edge_scan, w1, w2, lag1)
    theta = 0.5 * (lo + hi)
    _, y0, gain = _fit_at(theta, buf, info, h, step_scan, edge_scan, w1, w2, lag1)
    return theta, y0, gain
