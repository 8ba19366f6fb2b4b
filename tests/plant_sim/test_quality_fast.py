"""sopdt_index (one jitted loop) against the generic index path (ZOH model response array)."""

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from plant_sim.model import PlantError, PlantSpec
from plant_sim.quality import (
    INDEX_POINTS,
    index_of_responses,
    plant_reference,
    quality_index,
    sampled_step_response,
    sopdt,
    sopdt_index,
)
from scan_cycle.config import load_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
PLANTS = {n: load_config(CONFIGS / f"plant{n}.toml").plant for n in range(1, 6)}
POINTS = 20001  # the loops over many models; one test runs at INDEX_POINTS


def generic_index(reference, K, theta, a, b) -> float:
    s, t_end, y_plant = reference
    y_model = sampled_step_response(sopdt(K, theta, a=a, b=b), t_end, y_plant.shape[0])
    return index_of_responses(y_plant, y_model, t_end, s)


def assert_same(fast: float, slow: float) -> None:
    assert abs(fast - slow) <= max(1e-9 * abs(slow), 1e-12), (fast, slow)


@pytest.fixture(scope="module", params=sorted(PLANTS))
def plant_ref(request):
    plant = PLANTS[request.param]
    return plant, plant_reference(plant, POINTS)


def models(plant: PlantSpec, reference) -> list[tuple[str, tuple]]:
    """(label, (K, theta, a, b)) around the plant: every damping, dead times on and off the
    sample grid, at the ends of [0, Tend] and beyond."""
    s, t_end, y = reference
    h = t_end / (y.shape[0] - 1)
    K, theta = 1.03 * plant.gain, 1.07 * plant.delay
    T1, T2 = 0.7 * s, 0.25 * s
    od = (T1 * T2, T1 + T2)
    bc = 0.9 * s
    return [
        ("overdamped", (K, theta, *od)),
        ("critical", (K, theta, bc * bc / 4.0, bc)),
        ("critical exact", (0.9 * K, 0.5 * theta, 9.0, 6.0)),  # a = b^2/4 in binary too
        ("near critical", (K, theta, bc * bc / 4.0 * (1.0 - 1e-13), bc)),
        ("underdamped", (K, theta, (0.5 * s) ** 2, 0.3 * s)),
        ("oscillating", (K, theta, (0.4 * s) ** 2, 0.04 * s)),  # damping ratio 0.05
        ("stiff", (K, theta, T1 * 1e-7 * s, T1 + 1e-7 * s)),  # fast pole far below h
        ("first order", (K, theta, 0.0, T1)),
        ("negative gain", (-K, theta, *od)),
        ("theta on grid", (K, 137 * h, *od)),
        ("theta within 1e-9 samples of grid", (K, 137 * h * (1.0 + 1e-12), *od)),
        ("theta just off grid", (K, (137 + 1e-6) * h, *od)),
        ("theta just before a sample", (K, (138 - 1e-6) * h, *od)),
        ("theta 0", (K, 0.0, *od)),
        ("theta below one sample", (K, 0.3 * h, *od)),
        ("theta = Tend", (K, t_end, *od)),
        ("theta half a sample before Tend", (K, t_end - 0.5 * h, *od)),
        ("theta beyond Tend", (K, 1.5 * t_end, *od)),
    ]


def test_sopdt_index_equals_generic_path(plant_ref):
    plant, ref = plant_ref
    for label, m in models(plant, ref):
        fast = sopdt_index(ref, *m)
        assert math.isfinite(fast), label
        assert_same(fast, generic_index(ref, *m))


def test_sopdt_index_of_the_plant_itself_is_rounding_only():
    for n in (1, 2, 5):  # the SOPDT plants
        plant = PLANTS[n]
        ref = plant_reference(plant, POINTS)
        assert len(plant.num) == 1 and len(plant.den) == 3
        got = sopdt_index(ref, plant.num[0], plant.delay, plant.den[0], plant.den[1])
        assert 0.0 <= got <= 1e-12


def test_sopdt_index_at_index_points():
    plant = PLANTS[2]
    ref = plant_reference(plant)
    assert ref[2].shape == (INDEX_POINTS,)
    for K, theta, T1, T2 in [(0.996, 2.01, 0.992, 9.775), (0.853, 2.0, 1.15, 7.416)]:
        m = (K, theta, T1 * T2, T1 + T2)
        assert_same(sopdt_index(ref, *m), generic_index(ref, *m))
    assert_same(sopdt_index(ref, 1.0, 2.5, 25.0, 3.0), generic_index(ref, 1.0, 2.5, 25.0, 3.0))


def test_quality_index_takes_the_fast_path_for_sopdt_models():
    plant = PLANTS[1]
    ref = plant_reference(plant, POINTS)
    for m in [(1.99, 3.05, 21.0, 12.2), (1.99, 3.05, 0.0, 12.2)]:
        assert quality_index(plant, sopdt(*m[:2], a=m[2], b=m[3]), POINTS) == sopdt_index(ref, *m)
    assert quality_index(plant, plant, POINTS) == 0.0  # the generic path: identical responses
    other = PlantSpec.from_factored(2.0, (10.0, 2.0), (0.5,), delay=3.1)  # a lead: generic
    y = sampled_step_response(other, ref[1], POINTS)
    assert quality_index(plant, other, POINTS) == index_of_responses(ref[2], y, ref[1], ref[0])


def test_sopdt_index_is_nan_exactly_where_sopdt_raises():
    ref = plant_reference(PLANTS[1], 2001)
    values = [-1.0, -0.0, 0.0, 0.5, 3.0, math.inf, -math.inf, math.nan]
    for K, theta, a, b in itertools.product(values, repeat=4):
        try:
            sopdt(K, theta, a=a, b=b)
            valid = True
        except PlantError:
            valid = False
        got = sopdt_index(ref, K, theta, a, b)
        assert math.isnan(got) != valid, (K, theta, a, b, got)
        if valid:
            assert_same(got, generic_index(ref, K, theta, a, b))


def test_sopdt_index_takes_any_float_array_and_numbers():
    s, t_end, y = plant_reference(PLANTS[5], POINTS)
    want = sopdt_index((s, t_end, y), 2, 1, 50, 15)
    assert sopdt_index((s, t_end, np.asfortranarray(y)), 2.0, 1.0, 50.0, 15.0) == want
    assert sopdt_index((s, t_end, list(y)), np.float32(2), 1, 50, 15) == want


@pytest.mark.parametrize("points", [2, 3, 4, 5, 6, 7, 8, 9, 10, 13])
def test_sopdt_index_of_short_responses(points):
    # the loop steps four stretches of the samples side by side, the rest with the last:
    # every split of a short response, the dead time before, on and after each sample
    plant = PLANTS[1]
    ref = plant_reference(plant, points)
    s, t_end, y = ref
    h = t_end / (points - 1)
    for k in range(points + 1):
        for theta in (k * h, (k + 0.5) * h):
            for a, b in ((20.0, 12.0), (0.0, 12.0), (4.0, 1.0)):
                m = (2.0, theta, a, b)
                assert_same(sopdt_index(ref, *m), generic_index(ref, *m))
