"""Gain, operating point and dead time fitted to the recorded pretest, for a noisy process.

The pretest's threshold timer must clear the noise, so it ends late; a pretest that timed
out before its tail settled averaged too little for its gain. The block therefore records pv
from the start of the freeze to the end of the dead-time phase (block means, so nothing is
lost to decimation) and, once w1 and w2 are measured, fits the whole record: every
candidate theta fixes a and b through the closed form, and

    pv(t) = y0 + G (S(t - t_step - theta) - S(t - t_edge - theta)),   G = K B step_sign,

with S the unit step response of 1/(a s^2 + b s + 1), is linear in y0 and G. The residual is
minimised over theta by a grid search refined by parabolic steps (a golden section when a
step does not bracket the minimum). Times in s, frequencies in rad/s.
"""

import math

import numpy as np

from .identify import solve_ab
from .jit import inline, jit
from .sopdt_state import step_weights

GRID = 64
GOLDEN_STEPS = 40
REFIT_SPAN = 0.125
"""Half-width of the refit's bracket around the last theta, in full-search grid steps."""
REFIT_STEPS = 35
"""Golden-section steps of the refit: its final bracket is (2 REFIT_SPAN) (0.618^35) grid
steps, about the full search's 2 (0.618^40)."""
REFIT_PARABOLAS = 3
"""Parabolic steps of a refit (of the full search, after the grid's own) ..."""
REFIT_SHRINK = 16.0
"""... each this many times narrower than the one before."""

# recorder memory slots
REC_COUNT = 0  # blocks stored
REC_DECIM = 1  # scans per block
REC_SUM = 2  # sum and count of the running block
REC_N = 3
REC_SLOTS = 4
TAIL_NOISE_MIN = 16  # block differences the tail's noise estimate needs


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


@inline
def record_tail_change(buf, info, first_scan, windows):
    """The record from scan first_scan to its newest block in ``windows`` equal consecutive
    spans: (scans per span, largest change between neighbouring span means, newest span's
    mean); (0, NaN, NaN) when the record holds fewer than one block per span."""
    n = int(info[REC_COUNT])
    decim = info[REC_DECIM]
    first = min(n, int(math.ceil(first_scan / decim)))
    per = (n - first) // windows
    if per < 1:
        return 0.0, math.nan, math.nan
    change = 0.0
    last = math.nan
    for w in range(windows):
        s = 0.0
        for i in range(n - (windows - w) * per, n - (windows - w - 1) * per):
            s += buf[i]
        mean = s / per
        if w > 0:
            change = max(change, abs(mean - last))
        last = mean
    return per * decim, change, last


@inline
def record_tail_noise(buf, info, first_scan):
    """(pv noise variance per scan [pv^2], differences used) from the record's blocks from
    scan first_scan to its newest: the variance of neighbouring block means' differences
    about their mean (a slow linear change drops out) times the scans per block over 2;
    (NaN, 0) with fewer than TAIL_NOISE_MIN differences."""
    n = int(info[REC_COUNT])
    decim = info[REC_DECIM]
    first = min(n, int(math.ceil(first_scan / decim)))
    m = n - first - 1
    if m < TAIL_NOISE_MIN:
        return math.nan, 0.0
    s = s2 = 0.0
    for i in range(first + 1, n):
        d = buf[i] - buf[i - 1]
        s += d
        s2 += d * d
    mean = s / m
    return decim * max(s2 - m * mean * mean, 0.0) / (m - 1) / 2.0, float(m)


@inline
def _first_sample(tau0, dt, n):
    """Index of the first grid point tau0 + i dt > 0 (n if none)."""
    if tau0 > 0.0:
        return 0
    i = int(math.floor(-tau0 / dt)) + 1
    while i > 0 and tau0 + (i - 1) * dt > 0.0:
        i -= 1
    while i < n and not tau0 + i * dt > 0.0:
        i += 1
    return min(i, n)


@jit
def _fit_at(theta, buf, info, h, step_scan, edge_scan, w1, w2, lags):
    """(residual sum of squares, y0, G) of the linear fit at theta; inf without a model.

    The block centres are a uniform grid, so the two step responses are advanced sample to
    sample by the exact 2x2 update (started at each step's first sample from the closed-form
    response), not evaluated in closed form at every sample."""
    a, b = solve_ab(theta, w1, w2, lags[0], lags[1])
    if not (a > 0.0 and b > 0.0):
        return math.inf, math.nan, math.nan
    n = int(info[REC_COUNT])
    decim = info[REC_DECIM]
    dt = decim * h
    k0 = 0.5 * decim - 0.5  # centre of the first block, scans from the record start
    tau_step = (k0 - step_scan) * h - theta
    tau_edge = (k0 - edge_scan) * h - theta
    i_step = _first_sample(tau_step, dt, n)
    i_edge = _first_sample(tau_edge, dt, n)
    phi = np.empty((2, 2))
    gam = np.empty(2)
    step_weights(a, b, dt, phi, gam)
    p00, p01, p10, p11 = phi[0, 0], phi[0, 1], phi[1, 0], phi[1, 1]
    g0, g1 = gam[0], gam[1]
    # the responses at their first samples (state [S, S'] of the unit step at tau > 0)
    s0 = s1 = e0 = e1 = 0.0
    if i_step < n:
        step_weights(a, b, tau_step + i_step * dt, phi, gam)
        s0, s1 = gam[0], gam[1]
    if i_edge < n:
        step_weights(a, b, tau_edge + i_edge * dt, phi, gam)
        e0, e1 = gam[0], gam[1]
    offset = buf[0]  # sums about the first sample: no cancellation for a large pv
    sx = sxx = sy = sxy = syy = 0.0
    for i in range(n):
        y = buf[i] - offset
        sy += y
        syy += y * y
        if i < i_step:
            continue
        x = s0
        s0, s1 = p00 * s0 + p01 * s1 + g0, p10 * s0 + p11 * s1 + g1
        if i >= i_edge:
            x -= e0
            e0, e1 = p00 * e0 + p01 * e1 + g0, p10 * e0 + p11 * e1 + g1
        sx += x
        sxx += x * x
        sxy += x * y
    det = n * sxx - sx * sx
    if det <= 0.0:
        return math.inf, math.nan, math.nan
    g = (n * sxy - sx * sy) / det
    y0 = (sy - g * sx) / n
    sse = syy - y0 * sy - g * sxy
    return sse, y0 + offset, g


@inline
def _golden(lo, hi, steps, buf, info, h, step_scan, edge_scan, w1, w2, lags):
    """(lo, hi) bracketing the residual's minimum after ``steps`` golden-section steps."""
    g = 0.5 * (math.sqrt(5.0) - 1.0)
    x1 = hi - g * (hi - lo)
    x2 = lo + g * (hi - lo)
    f1, _, _ = _fit_at(x1, buf, info, h, step_scan, edge_scan, w1, w2, lags)
    f2, _, _ = _fit_at(x2, buf, info, h, step_scan, edge_scan, w1, w2, lags)
    for _ in range(steps):
        if f1 < f2:
            hi = x2
            x2 = x1
            f2 = f1
            x1 = hi - g * (hi - lo)
            f1, _, _ = _fit_at(x1, buf, info, h, step_scan, edge_scan, w1, w2, lags)
        else:
            lo = x1
            x1 = x2
            f1 = f2
            x2 = lo + g * (hi - lo)
            f2, _, _ = _fit_at(x2, buf, info, h, step_scan, edge_scan, w1, w2, lags)
    return lo, hi


@inline
def _parabola(x0, d, buf, info, h, step_scan, edge_scan, w1, w2, lags):
    """Vertex of the parabola through the residual at x0 - d, x0, x0 + d; NaN unless the
    residual at x0 is below both (the minimum bracketed)."""
    fm, _, _ = _fit_at(x0 - d, buf, info, h, step_scan, edge_scan, w1, w2, lags)
    f0, _, _ = _fit_at(x0, buf, info, h, step_scan, edge_scan, w1, w2, lags)
    fp, _, _ = _fit_at(x0 + d, buf, info, h, step_scan, edge_scan, w1, w2, lags)
    if not (f0 < fm and f0 < fp):
        return math.nan
    return x0 + 0.5 * d * (fm - fp) / (fm - 2.0 * f0 + fp)


@jit
def _parabolas(theta, d, lo, hi, buf, info, h, step_scan, edge_scan, w1, w2, lags):
    """Up to REFIT_PARABOLAS parabolic steps from theta, the first d wide, each REFIT_SHRINK
    times narrower; stops once theta leaves (lo, hi) (a step that did not bracket the
    minimum gives NaN, which is outside too)."""
    for _ in range(REFIT_PARABOLAS):
        if not (lo < theta < hi):
            break
        theta = _parabola(theta, d, buf, info, h, step_scan, edge_scan, w1, w2, lags)
        d /= REFIT_SHRINK
    return theta


@jit
def fit_pretest(buf, info, h, step_scan, edge_scan, w1, w2, lags, theta_max):
    """(theta [s], y0, G) minimising the residual over theta in (0, theta_max]; NaNs when
    the record is too short or no theta gives a model. ``lags``: (lag1, lag2) of
    identify.solve_ab [s]."""
    if info[REC_COUNT] < 16 or not theta_max > 0.0:
        return math.nan, math.nan, math.nan
    best = 0.0
    best_sse = math.inf
    f_below = f_above = math.inf  # the residual at the grid neighbours of the best
    f_last = math.inf
    step = theta_max / GRID
    for k in range(1, GRID + 1):
        e, _, _ = _fit_at(k * step, buf, info, h, step_scan, edge_scan, w1, w2, lags)
        if e < best_sse:
            best_sse = e
            best = k * step
            f_below = f_last
            f_above = math.inf
        elif k * step - best < 1.5 * step:
            f_above = e
        f_last = e
    if best_sse == math.inf:
        return math.nan, math.nan, math.nan
    lo = max(0.0, best - step)
    hi = min(theta_max, best + step)
    # the grid's parabola, then narrower ones; the golden section if one does not bracket
    theta = math.nan
    if best_sse < f_below and best_sse < f_above and f_above < math.inf:
        theta = best + 0.5 * step * (f_below - f_above) / (f_below - 2.0 * best_sse + f_above)
        # the grid's parabola is coarse: the next one a quarter step wide
        theta = _parabolas(theta, 0.25 * step, lo, hi, buf, info, h, step_scan, edge_scan,
                           w1, w2, lags)
    if not (lo < theta < hi):
        lo, hi = _golden(lo, hi, GOLDEN_STEPS, buf, info, h, step_scan, edge_scan, w1, w2,
                         lags)
        theta = 0.5 * (lo + hi)
    _, y0, gain = _fit_at(theta, buf, info, h, step_scan, edge_scan, w1, w2, lags)
    return theta, y0, gain


@jit
def refit_pretest(buf, info, h, step_scan, edge_scan, w1, w2, lags, theta_max, theta_last):
    """fit_pretest again after a small change of w1, w2: the minimum moves little from
    theta_last, where the residual is smooth and nearly quadratic in theta, so a few
    parabolic steps of shrinking width (REFIT_SPAN grid steps of the full search, then
    REFIT_SHRINK times less each) find it. A golden section on theta_last +- REFIT_SPAN when
    a step does not bracket the minimum, the full search when that does not either (or
    there is no last theta)."""
    if info[REC_COUNT] < 16 or not theta_max > 0.0:
        return math.nan, math.nan, math.nan
    span = REFIT_SPAN * theta_max / GRID
    lo = theta_last - span
    hi = theta_last + span
    if not (lo > 0.0 and hi < theta_max):
        return fit_pretest(buf, info, h, step_scan, edge_scan, w1, w2, lags, theta_max)
    theta = _parabolas(theta_last, span, lo, hi, buf, info, h, step_scan, edge_scan, w1, w2,
                       lags)
    if not (lo < theta < hi):
        lo, hi = _golden(lo, hi, REFIT_STEPS, buf, info, h, step_scan, edge_scan, w1, w2,
                         lags)
        width = hi - lo
        if lo - (theta_last - span) < 2.0 * width or (theta_last + span) - hi < 2.0 * width:
            return fit_pretest(buf, info, h, step_scan, edge_scan, w1, w2, lags, theta_max)
        theta = 0.5 * (lo + hi)
    _, y0, gain = _fit_at(theta, buf, info, h, step_scan, edge_scan, w1, w2, lags)
    return theta, y0, gain
