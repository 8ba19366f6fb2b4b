"""Output-error fit of the SOPDT model to the whole recorded test.

The block records the output it sent (cv - u0) and pv from the start of the freeze, as block
means (OE_BLOCKS blocks; a full record merges neighbouring blocks and doubles the block
length, so nothing is lost to decimation). The model, at rest at the start of the record, is
driven by the recorded input (held over each block) and compared with the recorded pv:

    pv_j = y0 + K x_j(theta, a, b) + r t_j + e_j

with x the response of e^{-theta s}/(a s^2 + b s + 1) at the centre t_j of block j. The fit is
linear in the offset y0, the gain K (unless it is held at a measured value) and the drift
rate r (only when drift is fitted): they are solved in closed form at every (theta, a, b)
(variable projection). theta, ln a and ln b
are found by Levenberg-Marquardt steps on a forward-difference Jacobian, one step per call,
so the work per scan is bounded (five simulations of the record). Any damping is allowed
(underdamped a > b^2/4 too). Times in s.

The gain model is the same model behind a lead-lag, e^{-theta s} (c s + 1) /
((a s^2 + b s + 1)(d s + 1)): two more parameters (ln d and c/d, seven simulations per step)
let it follow the slow tail or the early response of a process of higher order than the
SOPDT, whose static gain a SOPDT fit trades for the shape of the transients. Once fitted it
takes a further lag 1/(e s + 1) (ln e, eight simulations per step), refitted from there.
Its response is exact for the input held over each block too: its states, the lags'
included, advance by the matrix exponential (autotuner.zoh).
"""

import math

import numpy as np

from .jit import inline, jit
from .sopdt_state import step_weights
from .zoh import MAX_STATES, zoh_update

OE_BLOCKS = 16384
"""Blocks of the record (per channel)."""

# recorder slots
OE_COUNT = 0  # blocks stored
OE_DECIM = 1  # scans per block
OE_USUM = 2  # sums and count of the running block
OE_YSUM = 3
OE_N = 4
OE_LIMIT = 5  # blocks the fit uses while the record grows beyond them (0: all)
OE_AT_REST = 6  # 1: the record starts from rest at pv = 0 (no offset fitted, gain held)
OE_WEIGHTS = 7  # at rest: w > 0 when block j is weighted by ybuf[w + j] (the index norm)
OE_INFO_SLOTS = 8

# fit slots
FIT_THETA = 0  # dead time [s]
FIT_LNA = 1  # ln a [ln s^2]
FIT_LNB = 2  # ln b [ln s]
FIT_K = 3  # gain [pv per output unit]
FIT_Y0 = 4  # pv at rest [pv units]
FIT_RATE = 5  # drift [pv units per s]
FIT_SSE = 6  # residual sum of squares of the current parameters [pv^2]
FIT_SST = 7  # sum of squares of pv about its mean [pv^2]
FIT_LAMBDA = 8  # Levenberg-Marquardt damping
FIT_ITER = 9  # steps taken
FIT_DONE = 10  # 1 once converged or out of steps
FIT_THETA_MIN = 11  # lower bound of the dead time [s]
FIT_LND = 12  # ln d of the gain model's lead-lag (c s + 1)/(d s + 1) [ln s]
FIT_LEAD = 13  # its c/d
FIT_NP = 14  # parameters fitted: 3 (theta, ln a, ln b), or 5 with ln d and c/d (gain model),
# 6 with ln e too (the gain model's further lag)
FIT_SSE_TOL = 15  # residual decrease of an accepted step below which the fit has converged
FIT_LNE = 16  # ln e of the gain model's further lag 1/(e s + 1) [ln s]
FIT_SLOTS = 17
MAX_NP = 6

STEP_BLOCKS = 1024
"""Blocks of the gain model's step response that its SOPDT approximation is fitted to."""
STEP_HORIZON = 10.0
"""... over this many of the gain model's average residence times (the span of the index I)."""
STEP_L1_FLOOR = 1e-6
"""Reweighted fit of the step in the index's norm: residuals below this share of the step
weigh as much as one of it (the weights 1/|residual| bounded)."""

GAIN_MODEL_LAG = 0.5
"""The gain model's lead-lag starts with d = GAIN_MODEL_LAG b ..."""
GAIN_MODEL_LEAD = 0.7
"""... and c = GAIN_MODEL_LEAD d (at c = d it would vanish, and with it the slope in d, so
that a fit does not cross from a lag-lead to a lead). A second fit starts at
c = -GAIN_MODEL_LEAD d, a right-half-plane zero, with the dead time lowered by |c| (the
zero's own delay at low frequency): from the first start a zero the record fit took as dead
time is not reached. A third (autotuner.phases) starts at a lead: a zero beyond the lags,
whose lead the record fit took as a shorter lag. Noise-free it starts at d = b /
GAIN_MODEL_LAG and c = d / GAIN_MODEL_LEAD (the process's own lags slower than the fit's
b); with noise, its gain held, at c = d / GAIN_MODEL_LEAD with the dead time raised by c
(the zero's own advance)."""
ZERO_LAG_LEAD = 0
ZERO_RHP = 1
ZERO_LEAD = 2
ZERO_SLOW_LEAD = 3
"""The gain model's starts (oe_fit_start ``zero``): its lead-lag's zero below the lag, in
the right half plane, beyond the lag with the dead time raised, beyond a slower lag."""
GAIN_MODEL_EXTRA_LAG = 0.25
"""The further lag starts at e = GAIN_MODEL_EXTRA_LAG d, from the best of the fits."""

LM_LAMBDA0 = 1e-3
LM_UP = 4.0
LM_DOWN = 1.0 / 3.0
LM_LAMBDA_MAX = 1e8
"""Damping beyond which no step lowers the residual any more: the fit is done."""
REL_IMPROVEMENT = 1e-9
"""Relative residual decrease of an accepted step below which the fit has converged."""
FD_STEP = 1e-4
"""Forward-difference step of ln a and ln b; theta's is FD_STEP (theta + b), at least 1e-3
of a block."""
MIN_BLOCKS = 16


@inline
def oe_record_reset(info):
    info[OE_COUNT] = 0.0
    info[OE_DECIM] = 1.0
    info[OE_USUM] = 0.0
    info[OE_YSUM] = 0.0
    info[OE_N] = 0.0
    info[OE_LIMIT] = 0.0
    info[OE_AT_REST] = 0.0
    info[OE_WEIGHTS] = 0.0


@inline
def fit_blocks(info):
    """Blocks of the record the fit uses: all, or the first OE_LIMIT while the test records
    on beyond the data a decision is being fitted to."""
    n = int(info[OE_COUNT])
    if info[OE_LIMIT] > 0.0:
        return min(n, int(info[OE_LIMIT]))
    return n


@inline
def oe_record_sample(ubuf, ybuf, info, u, y):
    """Append the scan's pv y and output u (relative to u0; it acts until the next scan) as
    block means of OE_DECIM scans; a full record merges neighbouring blocks."""
    info[OE_USUM] += u
    info[OE_YSUM] += y
    info[OE_N] += 1.0
    if info[OE_N] < info[OE_DECIM]:
        return
    n = int(info[OE_COUNT])
    ubuf[n] = info[OE_USUM] / info[OE_N]
    ybuf[n] = info[OE_YSUM] / info[OE_N]
    info[OE_USUM] = 0.0
    info[OE_YSUM] = 0.0
    info[OE_N] = 0.0
    n += 1
    if n == ubuf.shape[0]:
        half = n // 2
        for i in range(half):
            ubuf[i] = 0.5 * (ubuf[2 * i] + ubuf[2 * i + 1])
            ybuf[i] = 0.5 * (ybuf[2 * i] + ybuf[2 * i + 1])
        n = half
        info[OE_DECIM] *= 2.0
        if info[OE_LIMIT] > 0.0:  # the same data, now in half as many blocks
            info[OE_LIMIT] = max(1.0, math.floor(0.5 * info[OE_LIMIT]))
    info[OE_COUNT] = n


@inline
def _delay_split(theta, centre, dt):
    """(D, f) with theta - centre = D dt + f, 0 <= f < dt [s]: the dead time on the block grid."""
    tau = theta - centre
    d = int(math.floor(tau / dt))
    f = tau - d * dt
    if f >= dt:  # rounding
        f -= dt
        d += 1
    return d, f


@jit
def oe_response(theta, a, b, dt, centre, ubuf, n, x):
    """x[j] = response of e^{-theta s}/(a s^2 + b s + 1), at rest at t = 0, to the input
    ubuf held over [i dt, (i+1) dt), at t_j = j dt + centre.

    With tau = theta - centre = D dt + f (0 <= f < dt), x[j] is the undelayed state k = j-D-1
    advanced by dt - f under input k (0 before the record)."""
    d, f = _delay_split(theta, centre, dt)
    phi = np.zeros((MAX_STATES, MAX_STATES))
    gam = np.zeros(MAX_STATES)
    e = np.empty((2, 2))
    g = np.empty(2)
    step_weights(a, b, dt, e, g)
    phi[:2, :2] = e
    gam[:2] = g
    step_weights(a, b, dt - f, e, g)
    row = np.zeros(MAX_STATES)
    row[0], row[1] = e[0, 0], e[0, 1]
    _held_response(phi, gam, row, g[0], d + 1, ubuf, n, x)


@inline
def _held_response(phi, gam, row, row_g, first, ubuf, n, x):
    """x[j] = row s + row_g u at the block centres, s the state k = j - first, u the input k
    (0 before the record; x at rest for j < first): the state advances by phi and gam
    (MAX_STATES, the states a model lacks at rest: zero rows and columns) under each block's
    input. The system is lower triangular past the SOPDT's 2x2 block (each lag driven by the
    states before it), and so is phi."""
    for j in range(min(max(first, 0), n)):
        x[j] = 0.0
    p00, p01, p10, p11 = phi[0, 0], phi[0, 1], phi[1, 0], phi[1, 1]
    p20, p21, p22 = phi[2, 0], phi[2, 1], phi[2, 2]
    p30, p31, p32, p33 = phi[3, 0], phi[3, 1], phi[3, 2], phi[3, 3]
    g0, g1, g2, g3 = gam[0], gam[1], gam[2], gam[3]
    r0, r1, r2, r3 = row[0], row[1], row[2], row[3]
    s0 = s1 = s2 = s3 = 0.0
    for k in range(n):
        j = k + first
        if j >= n:
            break
        u = ubuf[k]
        if j >= 0:
            x[j] = r0 * s0 + r1 * s1 + r2 * s2 + r3 * s3 + row_g * u
        s0, s1, s2, s3 = (p00 * s0 + p01 * s1 + g0 * u,
                          p10 * s0 + p11 * s1 + g1 * u,
                          p20 * s0 + p21 * s1 + p22 * s2 + g2 * u,
                          p30 * s0 + p31 * s1 + p32 * s2 + p33 * s3 + g3 * u)


@inline
def _gain_model_system(a, b, c, d, e, a_mat, b_vec, c_vec):
    """The state space (A, B, C in a_mat, b_vec, c_vec) of the gain model without its dead
    time, (c s + 1) / ((a s^2 + b s + 1)(d s + 1)(e s + 1)), the lead-lag only when d > 0
    and the further lag only when e > 0; returns the number of states. They are y and y' of
    1/(a s^2 + b s + 1); w = y - y / (d s + 1), of the order of d y' as d -> 0, so that the
    output y + (c / d - 1) w does not cancel; v, the further lag's output. The arrays come
    in zeroed (MAX_STATES)."""
    a_mat[0, 1] = 1.0
    a_mat[1, 0] = -1.0 / a
    a_mat[1, 1] = -b / a
    b_vec[1] = 1.0 / a
    c_vec[0] = 1.0  # the output before the further lag
    n = 2
    if d > 0.0:
        a_mat[2, 1] = 1.0
        a_mat[2, 2] = -1.0 / d
        c_vec[2] = c / d - 1.0
        n = 3
    if e > 0.0:
        for j in range(n):
            a_mat[n, j] = c_vec[j] / e
            c_vec[j] = 0.0
        a_mat[n, n] = -1.0 / e
        c_vec[n] = 1.0
        n += 1
    return n


@jit
def gain_model_response(theta, a, b, c, d, e, dt, centre, ubuf, n, x):
    """oe_response of the gain model e^{-theta s} (c s + 1) / ((a s^2 + b s + 1)(d s + 1)
    (e s + 1)) (no lead-lag when d = 0, no further lag when e = 0), exact for the input
    held over each block: the lags act on the response between samples too."""
    k_d, f = _delay_split(theta, centre, dt)
    a_mat = np.zeros((MAX_STATES, MAX_STATES))
    b_vec = np.zeros(MAX_STATES)
    c_vec = np.zeros(MAX_STATES)
    m = _gain_model_system(a, b, c, d, e, a_mat, b_vec, c_vec)
    phi = np.zeros((MAX_STATES, MAX_STATES))  # (states beyond m stay at rest)
    gam = np.zeros(MAX_STATES)
    part = np.zeros((MAX_STATES, MAX_STATES))
    part_g = np.zeros(MAX_STATES)
    zoh_update(a_mat, b_vec, m, dt, phi, gam)
    zoh_update(a_mat, b_vec, m, dt - f, part, part_g)
    # the output row advanced by dt - f: x[j] = (c part) s + (c part_g) u
    row = np.zeros(MAX_STATES)
    row_g = 0.0
    for j in range(m):
        for i in range(m):
            row[j] += c_vec[i] * part[i, j]
        row_g += c_vec[j] * part_g[j]
    _held_response(phi, gam, row, row_g, k_d + 1, ubuf, n, x)


@jit
def oe_project(x, ybuf, n, dt, drift, gain, r):
    """Least squares of ybuf[:n] on [1, x, t (with drift)], or with a finite ``gain`` of
    ybuf - gain x on [1, t]; writes the residual to r and returns (sse, K, y0, rate). NaNs
    when the columns are degenerate."""
    off = ybuf[0]  # sums about the first sample: no cancellation for a large pv
    tm = 0.5 * (n - 1) * dt  # times about the middle
    if math.isfinite(gain):
        return _project_fixed_gain(x, ybuf, n, dt, drift, gain, r, off, tm)
    s_x = s_xx = s_t = s_tt = s_xt = s_y = s_xy = s_ty = 0.0
    for j in range(n):
        t = j * dt - tm
        y = ybuf[j] - off
        xj = x[j]
        s_x += xj
        s_xx += xj * xj
        s_y += y
        s_xy += xj * y
        if drift:
            s_t += t
            s_tt += t * t
            s_xt += xj * t
            s_ty += t * y
    # normal equations in (c, K, rate): [[n, s_x, s_t], [s_x, s_xx, s_xt], [s_t, s_xt, s_tt]]
    if drift:
        m00, m01, m02, m11, m12, m22 = float(n), s_x, s_t, s_xx, s_xt, s_tt
    else:
        m00, m01, m02, m11, m12, m22 = float(n), s_x, 0.0, s_xx, 0.0, 1.0
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    if not abs(det) > 1e-12 * abs(m00 * m11 * m22):
        return math.nan, math.nan, math.nan, math.nan
    v0, v1, v2 = s_y, s_xy, s_ty
    c = (c00 * v0 + c01 * v1 + c02 * v2) / det
    K = (c01 * v0 + c11 * v1 + c12 * v2) / det
    rate = (c02 * v0 + c12 * v1 + c22 * v2) / det if drift else 0.0
    sse = 0.0
    for j in range(n):
        rj = ybuf[j] - off - c - K * x[j] - rate * (j * dt - tm)
        r[j] = rj
        sse += rj * rj
    return sse, K, c + off - rate * tm, rate


@inline
def _project_at_rest(x, ybuf, n, gain, r, weights):
    """(sse, K, 0, 0) of ybuf[:n] = K x: a record from rest at 0 (the gain model's step), K
    the finite ``gain`` held or, with the blocks weighted by ybuf[weights + j] (weights >
    0), fitted by weighted least squares; residual in r, scaled by the weights' roots."""
    K = gain
    if weights > 0 and not math.isfinite(gain):
        s_xy = s_xx = 0.0
        for j in range(n):
            w = ybuf[weights + j]
            s_xy += w * x[j] * ybuf[j]
            s_xx += w * x[j] * x[j]
        if not s_xx > 0.0:
            return math.nan, math.nan, math.nan, math.nan
        K = s_xy / s_xx
    sse = 0.0
    for j in range(n):
        rj = ybuf[j] - K * x[j]
        if weights > 0:
            rj *= math.sqrt(ybuf[weights + j])
        r[j] = rj
        sse += rj * rj
    return sse, K, 0.0, 0.0


@jit
def step_index_reweight(theta, a, b, K, ubuf, ybuf, info, dt):
    """Sum of |ybuf[j] - K x_j| [pv] over the record from rest (the gain model's step, block
    length dt [s]) of the model K e^{-theta s}/(a s^2 + b s + 1), the L1 norm of the index I;
    writes the weights 1 / max(|residual|, STEP_L1_FLOOR max |ybuf|) behind the record
    (info[OE_WEIGHTS]) for the next round of the reweighted fit that minimises it. inf
    without a usable model."""
    n = fit_blocks(info)
    if n < MIN_BLOCKS or not (theta >= 0.0 and a > 0.0 and b > 0.0 and math.isfinite(K)):
        return math.inf
    x = np.empty(n)
    oe_response(theta, a, b, dt, 0.0, ubuf, n, x)
    top = 0.0
    for j in range(n):
        top = max(top, abs(ybuf[j]))
    floor = STEP_L1_FLOOR * top
    info[OE_WEIGHTS] = n
    total = 0.0
    for j in range(n):
        rj = abs(ybuf[j] - K * x[j])
        total += rj
        ybuf[n + j] = 1.0 / max(rj, floor)
    return total


@inline
def _project_fixed_gain(x, ybuf, n, dt, drift, gain, r, off, tm):
    s_z = s_tz = s_tt = 0.0
    for j in range(n):
        t = j * dt - tm
        z = ybuf[j] - off - gain * x[j]
        s_z += z
        s_tz += t * z
        s_tt += t * t
    c = s_z / n
    rate = s_tz / s_tt if drift and s_tt > 0.0 else 0.0
    sse = 0.0
    for j in range(n):
        rj = ybuf[j] - off - gain * x[j] - c - rate * (j * dt - tm)
        r[j] = rj
        sse += rj * rj
    return sse, gain, c + off - rate * tm, rate


@jit
def oe_residual(theta, a, b, ubuf, ybuf, info, h, drift, gain, x, r, d, lead, e=0.0):
    """(sse, K, y0, rate) of the model (theta, a, b), behind the lead-lag (lead d s + 1) /
    (d s + 1) when d > 0 and the lag 1/(e s + 1) when e > 0, on the record, its gain fitted
    or the given finite ``gain``; residual in r[:n]."""
    n = fit_blocks(info)
    decim = info[OE_DECIM]
    if d > 0.0 or e > 0.0:
        gain_model_response(theta, a, b, lead * d, d, e, decim * h, 0.5 * (decim - 1.0) * h,
                            ubuf, n, x)
    else:
        oe_response(theta, a, b, decim * h, 0.5 * (decim - 1.0) * h, ubuf, n, x)
    if info[OE_AT_REST] == 1.0:
        return _project_at_rest(x, ybuf, n, gain, r, int(info[OE_WEIGHTS]))
    return oe_project(x, ybuf, n, decim * h, drift, gain, r)


@inline
def _residual_of(p, npar, ubuf, ybuf, info, h, drift, gain, x, r):
    """oe_residual of the parameter vector p (theta, ln a, ln b[, ln d, c/d[, ln e]])."""
    d = math.exp(p[3]) if npar >= 5 else 0.0
    lead = p[4] if npar >= 5 else 1.0
    e = math.exp(p[5]) if npar == 6 else 0.0
    return oe_residual(p[0], math.exp(p[1]), math.exp(p[2]), ubuf, ybuf, info, h, drift,
                       gain, x, r, d, lead, e)


@jit
def oe_sst(ybuf, info):
    """Sum of squares of the recorded pv about its mean [pv^2]."""
    n = fit_blocks(info)
    if n == 0:
        return math.nan
    m = 0.0
    for j in range(n):
        m += ybuf[j]
    m /= n
    s = 0.0
    for j in range(n):
        s += (ybuf[j] - m) ** 2
    return s


@jit
def oe_fit_start(fit, theta, a, b, ubuf, ybuf, info, h, drift, gain, theta_min=0.0,
                 gain_model=False, sse_tol=0.0, zero=ZERO_LAG_LEAD):
    """Start a fit from (theta, a, b), the gain fitted too or held at a finite ``gain``, the
    dead time kept at theta_min [s] or above; ``gain_model`` fits the gain model (the
    lead-lag starting at GAIN_MODEL_LAG and GAIN_MODEL_LEAD, its zero placed by ``zero``:
    ZERO_LAG_LEAD, ZERO_RHP, ZERO_LEAD or ZERO_SLOW_LEAD). The fit has converged when a
    step lowers the residual by at most REL_IMPROVEMENT of it or sse_tol [pv^2]. Returns 0
    when the record or the start is unusable (the fit is then marked done with an infinite
    residual)."""
    n = fit_blocks(info)
    fit[FIT_ITER] = 0.0
    fit[FIT_LAMBDA] = LM_LAMBDA0
    fit[FIT_SST] = oe_sst(ybuf, info)
    fit[FIT_SSE] = math.inf
    fit[FIT_DONE] = 1.0
    fit[FIT_THETA_MIN] = max(0.0, theta_min)
    fit[FIT_NP] = 5.0 if gain_model else 3.0
    fit[FIT_SSE_TOL] = sse_tol
    if n < MIN_BLOCKS or not (theta >= 0.0 and a > 0.0 and b > 0.0):
        return 0
    p = np.empty(MAX_NP)
    p[0] = max(theta, fit[FIT_THETA_MIN])
    p[1] = math.log(a)
    p[2] = math.log(b)
    p[3] = math.log(GAIN_MODEL_LAG * b)
    p[4] = GAIN_MODEL_LEAD
    p[5] = 0.0
    if gain_model and zero == ZERO_RHP:
        p[4] = -GAIN_MODEL_LEAD
        p[0] = max(theta - GAIN_MODEL_LEAD * GAIN_MODEL_LAG * b, fit[FIT_THETA_MIN])
    elif gain_model and zero == ZERO_LEAD:
        p[4] = 1.0 / GAIN_MODEL_LEAD
        p[0] += GAIN_MODEL_LAG * b / GAIN_MODEL_LEAD
    elif gain_model and zero == ZERO_SLOW_LEAD:
        p[3] = math.log(b / GAIN_MODEL_LAG)
        p[4] = 1.0 / GAIN_MODEL_LEAD
    x = np.empty(n)
    r = np.empty(n)
    sse, K, y0, rate = _residual_of(p, int(fit[FIT_NP]), ubuf, ybuf, info, h, drift, gain, x,
                                    r)
    if not math.isfinite(sse):
        return 0
    _store(fit, p, sse, K, y0, rate)
    fit[FIT_DONE] = 0.0
    return 1


@jit
def oe_fit_add_lag(fit, ubuf, ybuf, info, h, drift, gain):
    """Restart a fitted gain model in ``fit`` with its further lag, e = GAIN_MODEL_EXTRA_LAG d
    (6 parameters, the other settings kept); returns 0 when that start is unusable (the fit
    then stays done, as it was)."""
    if fit[FIT_NP] != 5.0:
        return 0
    n = fit_blocks(info)
    p = _params(fit)
    p[5] = fit[FIT_LND] + math.log(GAIN_MODEL_EXTRA_LAG)
    x = np.empty(n)
    r = np.empty(n)
    sse, K, y0, rate = _residual_of(p, 6, ubuf, ybuf, info, h, drift, gain, x, r)
    if not math.isfinite(sse):
        return 0
    _store(fit, p, sse, K, y0, rate)
    fit[FIT_NP] = 6.0
    fit[FIT_ITER] = 0.0
    fit[FIT_LAMBDA] = LM_LAMBDA0
    fit[FIT_DONE] = 0.0
    return 1


@inline
def _params(fit):
    """The parameter vector (theta, ln a, ln b, ln d, c/d, ln e) stored in ``fit``."""
    p = np.empty(MAX_NP)
    p[0] = fit[FIT_THETA]
    p[1] = fit[FIT_LNA]
    p[2] = fit[FIT_LNB]
    p[3] = fit[FIT_LND]
    p[4] = fit[FIT_LEAD]
    p[5] = fit[FIT_LNE]
    return p


@inline
def _store(fit, p, sse, K, y0, rate):
    fit[FIT_THETA] = p[0]
    fit[FIT_LNA] = p[1]
    fit[FIT_LNB] = p[2]
    fit[FIT_LND] = p[3]
    fit[FIT_LEAD] = p[4]
    fit[FIT_LNE] = p[5]
    fit[FIT_SSE], fit[FIT_K], fit[FIT_Y0], fit[FIT_RATE] = sse, K, y0, rate


@inline
def _solve(m, g, out, first, k):
    """out[first:k] = the solution of m[first:k, first:k] out = g[first:k] (Gaussian
    elimination with partial pivoting, k <= MAX_NP); False if singular."""
    a = np.empty((MAX_NP, MAX_NP + 1))
    size = k - first
    for i in range(size):
        for j in range(size):
            a[i, j] = m[first + i, first + j]
        a[i, size] = g[first + i]
    for c in range(size):
        piv = c
        for i in range(c + 1, size):
            if abs(a[i, c]) > abs(a[piv, c]):
                piv = i
        if not abs(a[piv, c]) > 0.0 or not math.isfinite(a[piv, c]):
            return False
        if piv != c:
            for j in range(size + 1):
                a[c, j], a[piv, j] = a[piv, j], a[c, j]
        for i in range(c + 1, size):
            f = a[i, c] / a[c, c]
            for j in range(c, size + 1):
                a[i, j] -= f * a[c, j]
    for i in range(size - 1, -1, -1):
        s = a[i, size]
        for j in range(i + 1, size):
            s -= a[i, j] * out[first + j]
        out[first + i] = s / a[i, i]
    return True


@jit
def oe_fit_step(fit, ubuf, ybuf, info, h, drift, gain, max_iter):
    """One Levenberg-Marquardt step of the fit; returns 1 once it is done (converged, no
    step lowers the residual, or max_iter steps)."""
    if fit[FIT_DONE] == 1.0:
        return 1
    n = fit_blocks(info)
    npar = int(fit[FIT_NP])
    x = np.empty(n)
    r0 = np.empty(n)
    jac = np.empty((MAX_NP, n))
    p = _params(fit)
    sse0, _, _, _ = _residual_of(p, npar, ubuf, ybuf, info, h, drift, gain, x, r0)
    dt = info[OE_DECIM] * h
    steps = np.full(MAX_NP, FD_STEP)
    steps[0] = max(FD_STEP * (p[0] + math.exp(p[2])), 1e-3 * dt)
    q = np.empty(MAX_NP)
    for i in range(npar):
        q[:] = p
        q[i] += steps[i]
        rj = jac[i]
        _residual_of(q, npar, ubuf, ybuf, info, h, drift, gain, x, rj)
        for j in range(n):
            rj[j] = (rj[j] - r0[j]) / steps[i]
    m = np.zeros((MAX_NP, MAX_NP))
    g = np.zeros(MAX_NP)
    for i in range(npar):
        gi = 0.0
        for j in range(n):
            gi += jac[i, j] * r0[j]
        g[i] = -gi
        for k in range(i, npar):
            s = 0.0
            for j in range(n):
                s += jac[i, j] * jac[k, j]
            m[i, k] = s
            m[k, i] = s
    lam = fit[FIT_LAMBDA]
    for i in range(npar):
        m[i, i] *= 1.0 + lam
    dp = np.zeros(MAX_NP)
    fit[FIT_ITER] += 1.0
    if not _solve(m, g, dp, 0, npar):
        fit[FIT_DONE] = 1.0
        return 1
    q[:] = p
    q[0] = p[0] + dp[0]
    if q[0] < fit[FIT_THETA_MIN]:  # on the bound: the step of the others with theta there
        _solve(m, g, dp, 1, npar)  # (dp unchanged if singular)
        q[0] = fit[FIT_THETA_MIN]
    for i in range(1, npar):  # at most a factor e^2 per step of a logarithm (and of c/d)
        q[i] = p[i] + max(-2.0, min(2.0, dp[i]))
    sse, K, y0, rate = _residual_of(q, npar, ubuf, ybuf, info, h, drift, gain, x, r0)
    if sse < sse0 and math.isfinite(sse):
        _store(fit, q, sse, K, y0, rate)
        fit[FIT_LAMBDA] = max(lam * LM_DOWN, 1e-12)
        if sse0 - sse <= max(REL_IMPROVEMENT * sse0, fit[FIT_SSE_TOL]):
            fit[FIT_DONE] = 1.0
    else:
        fit[FIT_LAMBDA] = lam * LM_UP
        if fit[FIT_LAMBDA] > LM_LAMBDA_MAX:
            fit[FIT_DONE] = 1.0
    if fit[FIT_ITER] >= max_iter:
        fit[FIT_DONE] = 1.0
    return 1 if fit[FIT_DONE] == 1.0 else 0


@jit
def oe_model_sse(K, theta, a, b, ubuf, ybuf, info, h, drift):
    """Residual sum of squares of a model with its own gain K on the record, the offset (and
    the drift rate, when asked) fitted [pv^2]; inf without a usable model or record."""
    if not math.isfinite(K):
        return math.inf
    return _shape_sse(K, theta, a, b, ubuf, ybuf, info, h, drift)


@jit
def oe_free_gain_sse(theta, a, b, ubuf, ybuf, info, h, drift):
    """Residual sum of squares of the model shape (theta, a, b) on the record with its gain
    and offset (and the drift rate, when asked) fitted [pv^2]; inf without a usable model or
    record."""
    return _shape_sse(math.nan, theta, a, b, ubuf, ybuf, info, h, drift)


@inline
def _shape_sse(gain, theta, a, b, ubuf, ybuf, info, h, drift):
    """oe_residual's sse of (theta, a, b), the gain held or (NaN) fitted; inf without a
    usable model or record."""
    n = fit_blocks(info)
    if n < MIN_BLOCKS or not (theta >= 0.0 and a > 0.0 and b > 0.0):
        return math.inf
    x = np.empty(n)
    r = np.empty(n)
    sse, _, _, _ = oe_residual(theta, a, b, ubuf, ybuf, info, h, drift, gain, x, r, 0.0, 1.0)
    return sse


@inline
def gain_model_lead_lag(fit):
    """(c, d) [s] of the gain model's lead-lag (c s + 1)/(d s + 1) in ``fit``."""
    d = math.exp(fit[FIT_LND])
    return fit[FIT_LEAD] * d, d


@inline
def gain_model_further_lag(fit):
    """e [s] of the gain model's further lag 1/(e s + 1) in ``fit`` (0 without one)."""
    return math.exp(fit[FIT_LNE]) if fit[FIT_NP] == 6.0 else 0.0


@jit
def gain_model_step(fit, ubuf, ybuf, info):
    """Write the unit step response of the gain model in ``fit`` (its gain aside) over
    STEP_HORIZON of its average residence times Tar = theta + b + d + e - c as a record of
    STEP_BLOCKS blocks (input 1 throughout, from rest), for the SOPDT fit that approximates
    it; returns the block length [s], 0 when the model has no positive Tar."""
    theta, a, b = fit[FIT_THETA], math.exp(fit[FIT_LNA]), math.exp(fit[FIT_LNB])
    c, d = gain_model_lead_lag(fit)
    e = gain_model_further_lag(fit)
    tar = theta + b + d + e - c
    if not (tar > 0.0 and math.isfinite(tar)):
        return 0.0
    dt = STEP_HORIZON * tar / STEP_BLOCKS
    oe_record_reset(info)
    for j in range(STEP_BLOCKS):
        ubuf[j] = 1.0
    gain_model_response(theta, a, b, c, d, e, dt, 0.0, ubuf, STEP_BLOCKS, ybuf)
    info[OE_COUNT] = STEP_BLOCKS
    info[OE_AT_REST] = 1.0
    return dt


@jit
def oe_segment_sse(K, y0, theta, a, b, ubuf, ybuf, info, h, end_scan):
    """Residual sum of squares [pv^2] of the model with gain K and rest value y0 over the
    record's blocks before scan end_scan (counted from the record's start); inf without
    one."""
    n = fit_blocks(info)
    decim = info[OE_DECIM]
    m = min(n, int(end_scan / decim))
    if m < 1 or not (math.isfinite(K) and theta >= 0.0 and a > 0.0 and b > 0.0):
        return math.inf
    x = np.empty(n)
    oe_response(theta, a, b, decim * h, 0.5 * (decim - 1.0) * h, ubuf, n, x)
    s = 0.0
    for j in range(m):
        r = ybuf[j] - y0 - K * x[j]
        s += r * r
    return s


@inline
def fit_percent(sse, sst):
    """100 (1 - ||e|| / ||y - mean y||) [%]: 100 is a perfect fit, 0 no better than the mean."""
    if not (sst > 0.0 and sse >= 0.0):
        return math.nan
    return 100.0 * (1.0 - math.sqrt(sse / sst))
