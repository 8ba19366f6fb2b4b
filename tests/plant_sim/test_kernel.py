"""The discrete plant against independent continuous-time references, and the scan order."""

import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from plant_sim.kernel import advance, output, plant_advance, plant_output, simulate
from plant_sim.model import KERNEL_TUPLE_ORDER, PlantSpec, discretize, ring_size
from plant_sim.quality import step_response

PLANT4_NUM = (4.5, 3.0)  # 3 (1.5 s + 1)
PLANT4_DEN = tuple(
    np.polymul(np.polymul(np.polymul(np.polymul([10, 1], [8, 1]), [5, 2]), [3, 1]), [0.1, 1])
)


def plant1_step(t, delay, K=2.0, T1=10.0, T2=2.0):
    """Analytic unit-step response of K e^{-delay s} / ((T1 s + 1)(T2 s + 1))."""
    tau = np.asarray(t) - delay
    tp = np.maximum(tau, 0.0)
    y = K * (1.0 - (T1 * np.exp(-tp / T1) - T2 * np.exp(-tp / T2)) / (T1 - T2))
    return np.where(tau >= 0.0, y, 0.0)


def residue_step(num, den, delay, t):
    """Unit-step response by partial fractions (distinct poles only), independent of any
    state-space realisation: y = K + sum_i N(p_i) / (p_i D'(p_i)) e^{p_i tau}."""
    poles = np.roots(den)
    res = np.polyval(num, poles) / (poles * np.polyval(np.polyder(den), poles))
    tau = np.asarray(t) - delay
    tp = np.maximum(tau, 0.0)
    y = num[-1] / den[-1] + (res[None, :] * np.exp(np.outer(tp, poles))).sum(axis=1).real
    return np.where(tau >= 0.0, y, 0.0)


def sample_times(h, n):
    return np.arange(n) * h


@pytest.mark.parametrize(
    "delay, h", [(3.0, 0.01), (3.004, 0.01), (2.0137, 0.01), (2.0137, 0.1), (0.0, 0.01)]
)
def test_plant1_step_matches_analytic(delay, h):
    spec = PlantSpec.from_factored(2.0, (10.0, 2.0), delay=delay)
    n = round(120.0 / h)
    y = simulate(discretize(spec, h), np.ones(n))
    ref = plant1_step(sample_times(h, n), delay)
    assert np.max(np.abs(y - ref)) <= 1e-9 * 2.0
    assert y[-1] == pytest.approx(2.0, abs=1e-3)  # sanity: it did settle near K


@pytest.mark.parametrize("delay, h", [(3.0, 0.01), (3.0137, 0.01), (3.0137, 0.1)])
def test_plant4_step_matches_partial_fractions(delay, h):
    spec = PlantSpec(PLANT4_NUM, PLANT4_DEN, delay)
    n = round(300.0 / h)
    y = simulate(discretize(spec, h), np.ones(n))
    ref = residue_step(PLANT4_NUM, PLANT4_DEN, delay, sample_times(h, n))
    assert np.max(np.abs(y - ref)) <= 1e-9 * 1.5
    assert y[-1] == pytest.approx(1.5, abs=1e-3)


@pytest.mark.parametrize("delay", [0.5, 0.5037, 0.004])
def test_biproper_step(delay):
    """(2s + 1)/(s + 1): y = 1 + e^{-tau}, jumping to 2 at the dead time."""
    h = 0.01
    n = 1000
    y = simulate(discretize(PlantSpec((2.0, 1.0), (1.0, 1.0), delay), h), np.ones(n))
    k = np.arange(n)
    tau = k * h - delay
    ref = np.where(tau >= 0, 1.0 + np.exp(-np.maximum(tau, 0.0)), 0.0)
    if delay == 0.5:  # t = 0.5 exactly: the sample at the jump sees the new input
        ref[50] = 2.0
    assert np.max(np.abs(y - ref)) <= 1e-9


def test_piecewise_constant_input_by_superposition():
    """Random held input on plant 1 with a fractional dead time, against a sum of analytic
    step responses (one per change of the input)."""
    h, n, delay = 0.01, 3000, 2.0137
    rng = np.random.default_rng(3)
    u = np.repeat(rng.normal(size=n // 50), 50) + 0.3 * (rng.random(n) < 0.02)
    u_init = 0.4
    y = simulate(discretize(PlantSpec.from_factored(2.0, (10.0, 2.0), delay=delay), h), u, u_init)
    du = np.diff(u, prepend=u_init)
    lags = np.subtract.outer(np.arange(n), np.arange(n)) * h  # t_k - t_j
    ref = 2.0 * u_init + plant1_step(lags, delay) @ du
    assert np.max(np.abs(y - ref)) <= 1e-9 * 2.0


def test_random_input_against_lsim_on_fine_grid():
    """Plant 4 with a dead time of 30137 fine steps; lsim with a held input on a grid 100x finer."""
    h, n, delay = 0.01, 4000, 3.0137
    fine = 100
    rng = np.random.default_rng(11)
    u = np.repeat(rng.normal(size=n // 400), 400) + 0.1 * rng.normal(size=n)
    y = simulate(discretize(PlantSpec(PLANT4_NUM, PLANT4_DEN, delay), h), u)
    shift = round(delay / (h / fine))
    u_fine = np.concatenate([np.zeros(shift), np.repeat(u, fine)])[: n * fine]
    t_fine = np.arange(n * fine) * (h / fine)
    _, y_fine, _ = scipy.signal.lsim((PLANT4_NUM, PLANT4_DEN), u_fine, t_fine, interp=False)
    assert np.max(np.abs(y - y_fine[::fine])) <= 1e-9 * 1.5
    assert np.max(np.abs(y)) > 0.1  # the comparison is not trivially between zeros


@pytest.mark.parametrize(
    "spec",
    [
        PlantSpec.from_factored(2.0, (10.0, 2.0), delay=2.0137),
        PlantSpec(PLANT4_NUM, PLANT4_DEN, 3.0),
        PlantSpec((2.0, 1.0), (1.0, 1.0), 0.5037),
        PlantSpec((2.0, 1.0), (1.0, 1.0), 0.5),
    ],
)
def test_new_state_is_steady(spec):
    u_init = 1.7
    y = simulate(discretize(spec, 0.01), np.full(5000, u_init), u_init)
    assert np.max(np.abs(y - spec.gain * u_init)) <= 1e-12


@pytest.mark.parametrize("delay", [0.03, 0.0337, 0.0])
def test_scan_order_output_does_not_see_current_input(delay):
    """An impulse at scan 0 reaches y first at scan d + 1 (strictly proper plant)."""
    dplant = discretize(PlantSpec.from_factored(2.0, (10.0, 2.0), delay=delay), 0.01)
    u = np.zeros(20)
    u[0] = 1.0
    y = simulate(dplant, u)
    d = dplant.delay_samples
    assert np.all(y[: d + 1] == 0.0)
    assert y[d + 1] > 0.0


@pytest.mark.parametrize("delay, first", [(0.03, 3), (0.0337, 4)])
def test_scan_order_biproper_feedthrough(delay, first):
    """(2s + 1)/(s + 1), impulse at scan 0: y jumps by D = 2 at the first scan whose instant is
    past the delayed edge, u(kh - theta) = u[k-d] (f == 0) or u[k-d-1] (f > 0)."""
    dplant = discretize(PlantSpec((2.0, 1.0), (1.0, 1.0), delay), 0.01)
    u = np.zeros(10)
    u[0] = 1.0
    y = simulate(dplant, u)
    assert np.all(y[:first] == 0.0)
    # the continuous part is 1 - e^{-(t - theta)} for the pulse's first h seconds, times -1
    tau = first * 0.01 - delay
    assert y[first] == pytest.approx(2.0 - (1.0 - np.exp(-tau)), abs=1e-12)


@pytest.mark.parametrize("form", ["tuples", "arrays"])
def test_kernels_step_by_step_match_simulate(form):
    """Driving the two kernels by hand in scan order gives simulate's output; the ring wraps.
    The weights as DiscretePlant.weights gives them (tuples for these 5 states) and as the
    arrays (the form of a plant above KERNEL_TUPLE_ORDER) give the same samples."""
    dplant = discretize(PlantSpec(PLANT4_NUM, PLANT4_DEN, 0.0537), 0.01)
    assert dplant.ad.shape == (5, 5) and 5 <= KERNEL_TUPLE_ORDER
    ad, b_early, b_late, c = dplant.weights
    assert isinstance(ad, tuple) and len(ad) == 5 and isinstance(c, tuple)
    if form == "arrays":
        ad, b_early, b_late, c = dplant.ad, dplant.b_early, dplant.b_late, dplant.c
    u = np.random.default_rng(5).normal(size=200)
    state = dplant.new_state(0.25)
    y = np.empty_like(u)
    heads = set()
    for k, uk in enumerate(u):
        y[k] = plant_output(c, dplant.d, dplant.delay_samples, dplant.has_fraction, state.x,
                            state.ring, state.head)
        plant_advance(ad, b_early, b_late, dplant.delay_samples, state.x, state.ring,
                      state.head, uk)
        assert state.ring[state.head[0]] == uk
        heads.add(int(state.head[0]))
    assert heads == set(range(ring_size(dplant.delay_samples)))
    np.testing.assert_array_equal(y, simulate(dplant, u, 0.25))


def test_a_plant_above_the_tuple_order_runs_on_its_arrays():
    lags = tuple(1.0 + 0.5 * i for i in range(KERNEL_TUPLE_ORDER + 1))
    spec = PlantSpec.from_factored(1.5, lags, delay=0.2)
    dplant = discretize(spec, 0.05)
    assert dplant.weights[0] is dplant.ad
    state = dplant.new_state(0.0)
    y = [output(dplant, state)]
    for _ in range(1999):
        advance(dplant, state, 1.0)
        y.append(output(dplant, state))
    np.testing.assert_array_equal(y, simulate(dplant, np.ones(2000)))
    ref = step_response(spec, sample_times(0.05, 2000))  # exact, by expm
    assert np.max(np.abs(np.asarray(y) - ref)) <= 1e-9 * 1.5



_RING_CASES = (  # (num, den, delay): no delay, a fraction of a scan, biproper whole and fraction
    ((2.0,), (20.0, 12.0, 1.0), 0.0), ((2.0,), (20.0, 12.0, 1.0), 0.055),
    ((1.0, 2.0), (1.0, 1.0), 0.03), ((1.0, 2.0), (1.0, 1.0), 0.035),
)
_PLAIN_PYTHON = """
import ast
import sys
import numpy as np
from plant_sim.kernel import simulate
from plant_sim.model import PlantSpec, discretize
u = np.random.default_rng(3).normal(size=300)
for num, den, delay in ast.literal_eval(sys.argv[1]):
    np.save(sys.stdout.buffer, simulate(discretize(PlantSpec(num, den, delay), 0.01), u, 0.5))
"""


def test_plain_python_kernels_give_the_jitted_samples_without_warnings():
    """With numba's JIT disabled (the benchmark's plain-Python reference) the kernels run as
    numpy code: the unsigned ring indices raise no warning (warnings are errors here) and
    every sample equals the jitted one, with and without dead time and feedthrough."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-W", "error", "-c", _PLAIN_PYTHON, repr(_RING_CASES)],
                         cwd=Path(__file__).resolve().parents[2], env=env,
                         capture_output=True, timeout=120)
    assert out.returncode == 0, out.stderr.decode()
    buf = io.BytesIO(out.stdout)
    u = np.random.default_rng(3).normal(size=300)
    for num, den, delay in _RING_CASES:
        jitted = simulate(discretize(PlantSpec(num, den, delay), 0.01), u, 0.5)
        np.testing.assert_array_equal(np.load(buf), jitted)
