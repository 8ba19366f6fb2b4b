"""Jitted plant step kernels (allocation-free); ring layout and scan order in plant_sim.model.

``ad`` must be upper Hessenberg (``discretize`` gives upper quasi-triangular), so ``x`` can be
updated in place with one saved scalar. The weights ``ad`` (indexed by rows), ``b_early``,
``b_late`` and ``c`` come as ``DiscretePlant.weights`` gives them: tuples up to
KERNEL_TUPLE_ORDER states (the loops over the states then unroll at compile time), arrays
beyond. Both kernels are inlined into the loops that call them (no call, no reference
counting of the arrays per scan). Keep them free of branches around the arrays' uses (one
exit, no ``if n == 2`` fast path): numba then keeps its reference counting of the inlined
arguments inside the caller's loop (measured: a plant-1 experiment four times slower with
such a branch). ``output`` and ``advance`` call them from Python.
"""

import numpy as np

from autotuner.jit import inline, jit
from plant_sim.model import DiscretePlant, PlantState


@inline
def plant_output(c, d, delay_samples, has_fraction, x, ring, head):
    """y[k] = c x[k] + D u(kh - theta), read before u[k] is pushed."""
    y = 0.0
    for i in range(len(c)):
        y += c[i] * x[i]
    # u[k-1-j] is at head - j: j = d for u[k-d-1] (f > 0), j = d - 1 for u[k-d] (f == 0).
    # j = -1 only occurs with D == 0 (see model). The ring's size is a power of two. The
    # masked index is >= 0 and made unsigned: numba checks a signed index for wraparound.
    mask = ring.shape[0] - 1
    return y + d * ring[np.uint64((head[0] - delay_samples + (0 if has_fraction else 1)) & mask)]


@inline
def plant_advance(ad, b_early, b_late, delay_samples, x, ring, head, u):
    """Push u[k] into the ring and step x[k] -> x[k+1] in place."""
    mask = ring.shape[0] - 1  # the ring's size is a power of two; unsigned indices as above
    newest = (head[0] + 1) & mask
    ring[np.uint64(newest)] = u
    head[0] = newest
    u_late = ring[np.uint64((newest - delay_samples) & mask)]
    u_early = ring[np.uint64((newest - delay_samples - 1) & mask)]
    # Row i of an upper Hessenberg ad uses x[i-1] (saved in prev before it was overwritten)
    # and x[i:], which are still old.
    n = len(b_early)
    prev = 0.0
    for i in range(n):
        row = ad[i]
        s = b_early[i] * u_early + b_late[i] * u_late
        if i > 0:
            s += row[i - 1] * prev
        for j in range(i, n):
            s += row[j] * x[j]
        prev = x[i]
        x[i] = s


@jit
def _simulate(ad, b_early, b_late, c, d, delay_samples, has_fraction, x, ring, head, u, y):
    for k in range(u.shape[0]):
        y[k] = plant_output(c, d, delay_samples, has_fraction, x, ring, head)
        plant_advance(ad, b_early, b_late, delay_samples, x, ring, head, u[k])


def simulate(dplant: DiscretePlant, u: np.ndarray, u_init: float = 0.0) -> np.ndarray:
    """Output samples y[k] for inputs u[k], from the steady state at u_init (scan order)."""
    u = np.ascontiguousarray(u, dtype=np.float64)
    y = np.empty_like(u)
    _simulate(*dplant.kernel_args(dplant.new_state(u_init)), u, y)
    return y


def output(dplant: DiscretePlant, state: PlantState) -> float:
    """plant_output from Python: y[k] of the plant in ``state``."""
    _, _, _, c = dplant.weights
    return plant_output(c, dplant.d, dplant.delay_samples, dplant.has_fraction, state.x,
                        state.ring, state.head)


def advance(dplant: DiscretePlant, state: PlantState, u: float) -> None:
    """plant_advance from Python: push u[k] and step ``state`` to k + 1."""
    ad, b_early, b_late, _ = dplant.weights
    plant_advance(ad, b_early, b_late, dplant.delay_samples, state.x, state.ring, state.head,
                  u)
