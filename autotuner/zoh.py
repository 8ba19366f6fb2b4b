"""Exact zero-order-hold update of a small linear system: the matrix exponential of the
system augmented by its input, by scaling and squaring a Taylor series. Used for the gain
model of the record fit (autotuner.oe_fit), whose lead-lag and further lag must act on the
model's response between samples as well as at them. Times in s."""

import numpy as np

from .jit import inline, jit

MAX_STATES = 4
TAYLOR_TERMS = 16
"""Terms of the series after scaling to a norm of at most SCALED_NORM: the remainder is
below 0.5^17 / 17!, far under the rounding of a double."""
SCALED_NORM = 0.5


@inline
def _matmul(p, q, out, m):
    """out[:m, :m] = p[:m, :m] q[:m, :m] (out distinct from p and q)."""
    for i in range(m):
        for j in range(m):
            s = 0.0
            for k in range(m):
                s += p[i, k] * q[k, j]
            out[i, j] = s


@jit
def zoh_update(a_mat, b_vec, n, t, phi, gam):
    """phi = e^{A t} and gam = int_0^t e^{A s} ds B for the first n states of a_mat and
    b_vec (n <= MAX_STATES): the exact update of x' = A x + B u over t >= 0 under a constant
    u. From the exponential of [[A, B], [0, 0]] t."""
    m = n + 1
    big = np.zeros((m, m))
    for i in range(n):
        for j in range(n):
            big[i, j] = a_mat[i, j] * t
        big[i, n] = b_vec[i] * t
    norm = 0.0  # the largest column sum of |.|
    for j in range(m):
        s = 0.0
        for i in range(m):
            s += abs(big[i, j])
        norm = max(norm, s)
    squarings = 0
    while norm > SCALED_NORM:
        norm *= 0.5
        squarings += 1
    scale = 0.5 ** squarings
    for i in range(m):
        for j in range(m):
            big[i, j] *= scale
    total = np.eye(m)
    term = np.eye(m)
    work = np.empty((m, m))
    for k in range(1, TAYLOR_TERMS + 1):
        _matmul(term, big, work, m)
        for i in range(m):
            for j in range(m):
                term[i, j] = work[i, j] / k
                total[i, j] += term[i, j]
    for _ in range(squarings):
        _matmul(total, total, work, m)
        total[:, :] = work
    for i in range(n):
        for j in range(n):
            phi[i, j] = total[i, j]
        gam[i] = total[i, n]
