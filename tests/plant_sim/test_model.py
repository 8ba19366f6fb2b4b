"""PlantSpec validation and description, the dead-time split of discretize, noise."""

import dataclasses
import math

import numpy as np
import pytest

from plant_sim.model import (
    PlantError,
    PlantSpec,
    PlantState,
    discretize,
    measurement_noise,
    ring_size,
)

PLANT1 = PlantSpec((2.0,), (20.0, 12.0, 1.0), 3.0)


@pytest.mark.parametrize(
    "num, den, delay, message",
    [
        ((1.0,), (1.0, -1.0), 0.0, r"unstable plant: pole at 1"),
        ((1.0,), (1.0, 0.0, 0.0), 1.0, r"more than one pole at 0"),
        ((1.0,), (1.0, 0.0, 1.0), 1.0, r"unstable plant: pole at"),
        ((1.0, 1.0, 1.0), (1.0, 1.0), 1.0, r"improper plant: numerator degree 2 > denominator"),
        ((1.0,), (1.0, 1.0), -0.5, r"delay must be finite and >= 0 s, got -0.5"),
        ((1.0,), (1.0, 1.0), math.inf, r"delay must be finite"),
        ((math.nan,), (1.0, 1.0), 1.0, r"numerator has a non-finite coefficient"),
        ((1.0,), (1.0, math.nan), 1.0, r"denominator has a non-finite coefficient"),
        ((1.0, 0.0), (1.0, 1.0), 1.0, r"static gain must be finite and non-zero, got 0"),
        ((0.0,), (1.0, 1.0), 1.0, r"numerator is empty or all zero"),
        ((1.0,), (), 1.0, r"denominator is empty or all zero"),
        ((1.0,), (0.0, 0.0), 1.0, r"denominator is empty or all zero"),
        ((1.0,), (2.0,), 1.0, r"denominator must have degree >= 1"),
        ((2.0, 1.0), (1.0, 1.0), 0.0, r"biproper plant .* needs a dead time > 0"),
        (("x",), (1.0, 1.0), 1.0, r"numerator must be a sequence of numbers"),
        ((1.0,), (1.0, 1.0), "soon", r"delay must be a number"),
    ],
)
def test_bad_plants_raise_one_line_plant_error(num, den, delay, message):
    with pytest.raises(PlantError, match=message) as info:
        PlantSpec(num, den, delay)
    assert "\n" not in str(info.value)
    assert isinstance(info.value, ValueError)


def test_coefficients_are_stripped_floats():
    spec = PlantSpec([0, 0, 2], [0, 20, 12, 1], 3)
    assert spec == PLANT1
    assert all(type(v) is float for v in spec.num + spec.den)
    assert type(spec.delay) is float
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.delay = 1.0


def test_from_factored_round_trip():
    assert PlantSpec.from_factored(2, (10, 2), delay=3) == PLANT1
    plant4 = PlantSpec.from_factored(1.5, (10, 8, 2.5, 3, 0.1), (1.5,), 3.0)
    assert plant4.gain == pytest.approx(1.5, rel=1e-15)
    assert plant4.num == (2.25, 1.5)
    np.testing.assert_allclose(
        np.sort(np.roots(plant4.den).real), np.sort(-1.0 / np.array([10, 8, 2.5, 3, 0.1]))
    )
    assert PlantSpec.from_factored(3, (4,)) == PlantSpec((3.0,), (4.0, 1.0), 0.0)


def test_gain_and_describe():
    assert PLANT1.gain == 2.0
    assert PLANT1.describe() == "2 e^-3s / (20 s^2 + 12 s + 1)"
    plant4 = PlantSpec((4.5, 3.0), (120.0, 1315.0, 1187.3, 377.7, 47.2, 2.0), 3.0)
    assert plant4.gain == 1.5
    assert plant4.describe() == (
        "(4.5 s + 3) e^-3s / (120 s^5 + 1315 s^4 + 1187.3 s^3 + 377.7 s^2 + 47.2 s + 2)"
    )
    assert PlantSpec((1.0,), (1.0, 1.0), 0.0).describe() == "1 / (s + 1)"
    assert PlantSpec((-1.0, 1.0), (1.0, 2.0, 1.0), 2.0137).describe() == (
        "(-s + 1) e^-2.0137s / (s^2 + 2 s + 1)"
    )
    assert PlantSpec((-0.5,), (3.0, 1.0), 0.0).describe() == "-0.5 / (3 s + 1)"


@pytest.mark.parametrize(
    "delay, h, samples, fraction",
    [
        (3.0, 0.01, 300, 0.0),
        (3.004, 0.01, 300, 0.004),
        (2.0137, 0.01, 201, 0.0037),
        (2.0137, 0.1, 20, 0.0137),
        (0.3, 0.1, 3, 0.0),  # 0.3 / 0.1 = 2.9999999999999996
        (0.005, 0.01, 0, 0.005),
        (0.0, 0.01, 0, 0.0),
    ],
)
def test_delay_split(delay, h, samples, fraction):
    dplant = discretize(PlantSpec((2.0,), (20.0, 12.0, 1.0), delay), h)
    assert dplant.delay_samples == samples
    assert type(dplant.delay_samples) is int
    assert dplant.delay_fraction == pytest.approx(fraction, abs=1e-12)
    assert dplant.has_fraction == (fraction > 0.0)
    assert dplant.sample_time == h
    if fraction == 0.0:
        assert dplant.delay_fraction == 0.0
        assert not dplant.b_early.any()
    else:
        assert dplant.b_early.any()
    # b_early + b_late is the one-period input weight whatever the split.
    whole = discretize(PlantSpec((2.0,), (20.0, 12.0, 1.0), 0.0), h)
    np.testing.assert_allclose(dplant.ad, whole.ad, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dplant.b_early + dplant.b_late, whole.b_late, rtol=0, atol=1e-15)


def test_discrete_plant_shapes_and_hessenberg():
    plant4 = PlantSpec((4.5, 3.0), (120.0, 1315.0, 1187.3, 377.7, 47.2, 2.0), 3.0137)
    dplant = discretize(plant4, 0.01)
    for name in ("ad", "b_early", "b_late", "c"):
        arr = getattr(dplant, name)
        assert arr.dtype == np.float64 and arr.flags.c_contiguous, name
    assert dplant.ad.shape == (5, 5)
    assert dplant.b_early.shape == dplant.b_late.shape == dplant.c.shape == (5,)
    assert not np.tril(dplant.ad, -2).any()  # the in-place kernel needs upper Hessenberg
    assert type(dplant.d) is float and dplant.d == 0.0
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvals(dplant.ad).real),
        np.sort(np.exp(0.01 * np.roots(plant4.den).real)),
        rtol=1e-12,
    )


def test_biproper_feedthrough():
    dplant = discretize(PlantSpec((2.0, 1.0), (1.0, 1.0), 0.5), 0.01)
    assert dplant.d == pytest.approx(2.0, rel=1e-15)
    assert dplant.delay_samples == 50 and dplant.delay_fraction == 0.0


@pytest.mark.parametrize("d, size", [(0, 2), (1, 4), (2, 4), (3, 8), (6, 8), (7, 16),
                                     (510, 512), (511, 1024)])
def test_ring_size_is_the_smallest_power_of_two_holding_d_plus_2(d, size):
    assert ring_size(d) == size


def test_new_state_layout():
    dplant = discretize(PlantSpec((2.0,), (20.0, 12.0, 1.0), 2.0137), 0.01)
    state = dplant.new_state(1.5)
    assert isinstance(state, PlantState)
    assert dplant.delay_samples == 201
    assert state.ring.shape == (256,) and np.all(state.ring == 1.5)  # a power of two >= d + 2
    assert state.head.shape == (1,) and state.head.dtype == np.int64
    # steady state: x is a fixed point of the update and the output is K * u
    x_next = dplant.ad @ state.x + (dplant.b_early + dplant.b_late) * 1.5
    np.testing.assert_allclose(x_next, state.x, rtol=0, atol=1e-13)
    assert dplant.c @ state.x == pytest.approx(3.0, abs=1e-12)


@pytest.mark.parametrize("h", [0.0, -0.01, math.nan, math.inf])
def test_bad_sample_time(h):
    with pytest.raises(PlantError, match="sample time must be finite and > 0 s"):
        discretize(PLANT1, h)


def test_biproper_delay_below_grid_resolution_is_rejected():
    spec = PlantSpec((2.0, 1.0), (1.0, 1.0), 1e-13)
    with pytest.raises(PlantError, match="biproper plant needs a dead time of at least one"):
        discretize(spec, 0.01)


def test_measurement_noise():
    assert measurement_noise(0.0, 1, 100).shape == (0,)
    noise = measurement_noise(0.02, 7, 50_000)
    np.testing.assert_array_equal(noise, np.random.default_rng(7).normal(0.0, 0.02, 50_000))
    np.testing.assert_array_equal(noise, measurement_noise(0.02, 7, 50_000))
    assert not np.array_equal(noise, measurement_noise(0.02, 8, 50_000))
    assert noise.std() == pytest.approx(0.02, rel=0.02)
    assert abs(noise.mean()) < 0.001
