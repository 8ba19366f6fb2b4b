"""Plant description (transfer function with dead time) and its exact ZOH discretisation.

Time is in seconds throughout. The dead time ``theta`` is split on the sample grid of step ``h``
as ``theta = d*h + f`` with ``0 <= f < h``; it is never rounded to the grid.

Scan order (one scan k of the loop):
  1. ``y[k] = plant_output(...)``: ``c x[k] + D u(kh - theta)``, using only inputs already in the
     ring (``u[k-1]`` and older) and the state.
  2. the loop computes ``u[k]``.
  3. ``plant_advance(..., u[k])``: pushes ``u[k]`` into the ring, then
     ``x[k+1] = ad x[k] + b_early u[k-d-1] + b_late u[k-d]``.

Ring indexing: the ring holds the past inputs in ``ring_size(d)`` slots (a power of two, at
least ``d + 2``, so that an index wraps with a mask instead of a branch); ``head[0]`` is the
index of the newest one. Between scans the newest is ``u[k-1]``, so ``u[k-1-j]`` is at
``(head - j) mod size`` for ``0 <= j <= d + 1``. The output needs ``u(kh - theta)``, which is
``u[k-d-1]`` (``j = d``) when ``f > 0`` and ``u[k-d]`` (``j = d - 1``) when ``f == 0``. For
``d == 0, f == 0`` that would be ``u[k]``, not yet known: ``discretize`` rejects it when
``D != 0`` (with ``D == 0`` the term vanishes and the kernel reads a harmless slot). In
``plant_advance``, after the push the newest is ``u[k]``, so ``u[k-d]`` is at ``head - d`` and
``u[k-d-1]`` at ``head - d - 1`` (mod size).

The state coordinates are the real Schur form of the controllable canonical realisation, so
``ad`` is upper (quasi-)triangular; the kernel relies on that (upper Hessenberg) to update
``x`` in place.
"""

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.linalg


class PlantError(ValueError):
    """A plant description a user gave is not usable; message is one line."""


def _coefficients(name: str, values) -> tuple[float, ...]:
    """Floats of a coefficient sequence with leading zeros stripped."""
    try:
        coeffs = [float(v) for v in values]
    except (TypeError, ValueError):
        raise PlantError(f"{name} must be a sequence of numbers, got {values!r}") from None
    if not all(math.isfinite(v) for v in coeffs):
        raise PlantError(f"{name} has a non-finite coefficient: {coeffs}")
    while coeffs and coeffs[0] == 0.0:
        coeffs.pop(0)
    return tuple(coeffs)


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def _poly_str(coeffs: tuple[float, ...]) -> str:
    """Polynomial in s, highest power first, e.g. "20 s^2 + 12 s + 1"."""
    terms = []
    n = len(coeffs) - 1
    for i, v in enumerate(coeffs):
        if v == 0.0:
            continue
        p = n - i
        power = "" if p == 0 else "s" if p == 1 else f"s^{p}"
        body = power if power and abs(v) == 1.0 else f"{_fmt(abs(v))} {power}".rstrip()
        if terms:
            terms.append(f"{'-' if v < 0 else '+'} {body}")
        else:
            terms.append(f"-{body}" if v < 0 else body)
    return " ".join(terms)


@dataclass(frozen=True)
class PlantSpec:
    """Proper plant ``num(s)/den(s) * exp(-delay s)``; coefficients highest power first. Its
    poles are stable, but for at most one at 0 (an integrating plant: den ends in 0)."""

    num: tuple[float, ...] = field(metadata={
        "unit": "", "doc": "numerator coefficients in s, highest power first (with den)"})
    den: tuple[float, ...] = field(metadata={
        "unit": "", "doc": "denominator coefficients in s, highest power first; stable"})
    delay: float = field(metadata={  # dead time, s
        "unit": "s", "doc": "dead time (required; 0 for none)", "bounds": {"minval": 0.0}})

    @classmethod
    def from_factored(cls, gain, lags=(), leads=(), delay=0.0,
                      integrating=False) -> "PlantSpec":
        """``gain * prod(lead*s+1) / prod(lag*s+1) * exp(-delay s)``, divided by s when
        ``integrating`` (gain then in pv units per s per output unit); time constants in s."""
        num = np.array([float(gain)])
        for lead in leads:
            num = np.polymul(num, [float(lead), 1.0])
        den = np.array([1.0])
        for lag in lags:
            den = np.polymul(den, [float(lag), 1.0])
        if integrating:
            den = np.polymul(den, [1.0, 0.0])
        return cls(tuple(num), tuple(den), delay)

    def __post_init__(self):
        num = _coefficients("numerator", self.num)
        den = _coefficients("denominator", self.den)
        try:
            delay = float(self.delay)
        except (TypeError, ValueError):
            raise PlantError(f"delay must be a number, got {self.delay!r}") from None
        if not den:
            raise PlantError("denominator is empty or all zero")
        if not num:
            raise PlantError("numerator is empty or all zero: zero static gain")
        if len(den) < 2:
            raise PlantError("denominator must have degree >= 1 (a pure gain is not a plant)")
        if len(num) > len(den):
            raise PlantError(
                f"improper plant: numerator degree {len(num) - 1} > "
                f"denominator degree {len(den) - 1}"
            )
        lagging = den[:-1] if den[-1] == 0.0 else den  # one pole at 0 is an integrator
        if lagging[-1] == 0.0:
            raise PlantError("more than one pole at 0: only a single integrator is allowed")
        for pole in np.roots(lagging):
            if pole.real >= 0.0:
                raise PlantError(f"unstable plant: pole at {pole:.6g}")
        if not math.isfinite(delay) or delay < 0.0:
            raise PlantError(f"delay must be finite and >= 0 s, got {delay}")
        gain = num[-1] / lagging[-1]  # the static (or, integrating, the velocity) gain
        if not math.isfinite(gain) or gain == 0.0:
            raise PlantError(f"static gain must be finite and non-zero, got {gain}")
        if len(num) == len(den) and delay == 0.0:
            raise PlantError("biproper plant (deg num == deg den) needs a dead time > 0")
        object.__setattr__(self, "num", num)
        object.__setattr__(self, "den", den)
        object.__setattr__(self, "delay", delay)

    @property
    def integrating(self) -> bool:
        """True for a plant with a pole at 0."""
        return self.den[-1] == 0.0

    @property
    def gain(self) -> float:
        """Static gain G(0); of an integrating plant the velocity gain (s G(s) at 0)."""
        return self.num[-1] / (self.den[-2] if self.integrating else self.den[-1])

    def describe(self) -> str:
        """Human-readable transfer function, e.g. "2 e^-3s / (20 s^2 + 12 s + 1)"."""
        num = _poly_str(self.num)
        if sum(v != 0.0 for v in self.num) > 1:
            num = f"({num})"
        delay = f" e^-{_fmt(self.delay)}s" if self.delay > 0.0 else ""
        return f"{num}{delay} / ({_poly_str(self.den)})"


def time_scale(spec: PlantSpec) -> float:
    """c [s] for state_space: the power of two nearest to (den[0] / den[-1])^(1/n), the
    geometric mean of the lag time constants, when den[0] / den[-1] is outside 2^-8 .. 2^8;
    else 1 (so plants of ordinary time scales, the paper's among them, keep their realisation
    bit for bit). A power of two scales the coefficients without rounding."""
    den = spec.den[:-1] if spec.integrating else spec.den  # an integrator has no time scale
    n = len(den) - 1
    if n == 0:
        return 1.0
    spread = math.log2(abs(den[0] / den[-1]))
    return 2.0 ** round(spread / n) if abs(spread) > 8.0 else 1.0


def state_space(spec: PlantSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Delay-free realisation (A, B, C, D), B and C 1-D, in real Schur coordinates.

    Realised in the time t/c (c = time_scale(spec)), where the coefficients of a plant of
    any time scale are of order one (in seconds those of (T s + 1)^n span T^n), then
    A = A'/c, B = B'/c: unscaled, a high-order plant at a long or short time scale lost the
    accuracy of its step response (8 equal lags at Tar = 1000 s: 2e-2 of K, 9 lags diverged;
    scaled, 20 equal lags at Tar = 0.01 .. 1000 s are within 1e-10 of K)."""
    scale = time_scale(spec)
    n = len(spec.den) - 1
    den = np.asarray(spec.den) * scale ** -np.arange(n, -1.0, -1.0)
    m = len(spec.num) - 1
    num_c = np.asarray(spec.num) * scale ** -np.arange(m, -1.0, -1.0)
    den, num_c = den / den[0], num_c / den[0]
    num = np.zeros(den.shape[0])
    num[den.shape[0] - len(spec.num) :] = num_c
    d = num[0]
    a = np.zeros((n, n))  # controllable canonical form (as scipy.signal.tf2ss)
    a[0, :] = -den[1:]
    a[1:, :-1] = np.eye(n - 1)
    b = np.zeros(n)
    b[0] = 1.0
    c = num[1:] - d * den[1:]
    t, z = scipy.linalg.schur(a, output="real")
    return t / scale, (z.T @ b) / scale, c @ z, float(d)


KERNEL_TUPLE_ORDER = 8
"""Largest plant order whose weights the kernels take as tuples (see DiscretePlant.weights)."""


def ring_size(delay_samples: int) -> int:
    """Slots of the input ring for d whole delay samples: the smallest power of two >= d + 2."""
    return 1 << (delay_samples + 1).bit_length()


@dataclass
class PlantState:
    """Mutable plant state for the kernels (see the module docstring for the ring layout)."""

    x: np.ndarray  # (n,) float64
    ring: np.ndarray  # (ring_size(d),) float64, past inputs
    head: np.ndarray  # (1,) int64, index in ring of the newest input


@dataclass(frozen=True, eq=False)
class DiscretePlant:
    """Exact ZOH discretisation at sample_time h, with the dead time theta = d*h + f, 0 <= f < h."""

    sample_time: float  # h, s
    ad: np.ndarray  # (n, n) e^{A h}, upper quasi-triangular
    b_early: np.ndarray  # (n,) weight of u[k-d-1]: e^{A(h-f)} int_0^f e^{As} ds B
    b_late: np.ndarray  # (n,) weight of u[k-d]: int_0^{h-f} e^{As} ds B
    c: np.ndarray  # (n,)
    d: float  # feedthrough D
    delay_samples: int  # d
    delay_fraction: float  # f, s

    @property
    def has_fraction(self) -> bool:
        """True when the dead time is not a whole number of samples (f > 0)."""
        return self.delay_fraction > 0.0

    @cached_property
    def weights(self) -> tuple:
        """(ad, b_early, b_late, c) in the form the kernels take: up to KERNEL_TUPLE_ORDER
        states as tuples of floats (ad by rows), so that the order is part of the compiled
        type and the kernels' loops over the states unroll (a 2-state step 2.3 times faster,
        6 states 1.3 times); the arrays for a larger plant, where unrolling gains nothing."""
        if self.ad.shape[0] > KERNEL_TUPLE_ORDER:
            return self.ad, self.b_early, self.b_late, self.c
        return (tuple(tuple(float(v) for v in row) for row in self.ad),
                tuple(float(v) for v in self.b_early), tuple(float(v) for v in self.b_late),
                tuple(float(v) for v in self.c))

    def kernel_args(self, state: "PlantState") -> tuple:
        """The arguments the kernels and loops take, in order: ad, b_early, b_late, c (see
        weights), d, delay_samples, has_fraction, x, ring, head."""
        return (*self.weights, self.d, self.delay_samples, self.has_fraction, state.x,
                state.ring, state.head)

    def new_state(self, u_init: float) -> PlantState:
        """Steady state for the constant input u_init held forever (at rest for u_init 0, the
        only steady state of an integrating plant)."""
        n = self.ad.shape[0]
        if u_init == 0.0:
            x = np.zeros(n)
        else:
            x = np.linalg.solve(np.eye(n) - self.ad, self.b_early + self.b_late) * float(u_init)
        ring = np.full(ring_size(self.delay_samples), float(u_init))
        return PlantState(x=x, ring=ring, head=np.zeros(1, dtype=np.int64))


def _zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{A dt}, int_0^dt e^{As} ds B) for 1-D B."""
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))  # e^{[[A, B], [0, 0]] dt} = [[Ad, Bd], [0, 1]]
    m[:n, :n] = a * dt
    m[:n, n] = b * dt
    e = scipy.linalg.expm(m)
    return e[:n, :n], e[:n, n]


GRID_TOLERANCE = 1e-9
"""A dead time within this many samples of the sample grid is taken as on it."""


def split_delay(delay: float, h: float) -> tuple[int, float]:
    """(d, f) with delay = d h + f, 0 <= f < h [s]; f = 0 within GRID_TOLERANCE samples."""
    ratio = delay / h
    if abs(ratio - round(ratio)) <= GRID_TOLERANCE:
        return round(ratio), 0.0
    d = math.floor(ratio)
    return d, delay - d * h


SLOWEST_POLE_SCANS = 1e12
"""A pole at most 1 / (this many sample times) from 0 is 1 to double precision once sampled:
the sampled plant has no steady state (and a step response that never ends at any budget)."""


def check_sample_time(spec: PlantSpec, sample_time: float) -> None:
    """PlantError when a time constant of spec (an integrating plant's integrator aside) is
    more than SLOWEST_POLE_SCANS sample times long."""
    den = spec.den[:-1] if spec.integrating else spec.den
    poles = np.roots(den) if len(den) > 1 else np.zeros(0)
    if poles.size and np.min(np.abs(poles)) * sample_time * SLOWEST_POLE_SCANS < 1.0:
        raise PlantError(f"a time constant of {1.0 / np.min(np.abs(poles)):.3g} s is more than "
                         f"{SLOWEST_POLE_SCANS:g} sample times of {sample_time:g} s: sampled, "
                         f"the plant has no steady state")


def discretize(spec: PlantSpec, sample_time: float) -> DiscretePlant:
    """Exact ZOH discretisation of spec at sample_time (s); the dead time is not rounded."""
    h = float(sample_time)
    if not math.isfinite(h) or h <= 0.0:
        raise PlantError(f"sample time must be finite and > 0 s, got {sample_time}")
    delay_samples, f = split_delay(spec.delay, h)
    a, b, c, d = state_space(spec)
    if d != 0.0 and delay_samples == 0 and f == 0.0:
        raise PlantError(
            f"biproper plant needs a dead time of at least one sample: {spec.delay} s at h = {h} s"
        )
    if f == 0.0:
        ad, b_late = _zoh(a, b, h)
        b_early = np.zeros_like(b_late)
    else:
        ad, _ = _zoh(a, b, h)
        ad_late, b_late = _zoh(a, b, h - f)
        _, b_f = _zoh(a, b, f)
        b_early = ad_late @ b_f
    return DiscretePlant(
        sample_time=h,
        ad=np.ascontiguousarray(np.triu(ad, -1)),
        b_early=np.ascontiguousarray(b_early),
        b_late=np.ascontiguousarray(b_late),
        c=np.ascontiguousarray(c),
        d=d,
        delay_samples=int(delay_samples),
        delay_fraction=float(f),
    )


def measurement_noise(std: float, seed: int, n: int) -> np.ndarray:
    """n samples of N(0, std^2) noise from default_rng(seed); std == 0 gives an empty array."""
    if std == 0.0:
        return np.zeros(0)
    return np.random.default_rng(seed).normal(0.0, std, n)
