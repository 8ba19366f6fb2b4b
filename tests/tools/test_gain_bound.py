"""tools/gain_bound.py: the Cramer-Rao bound of the gain from a noisy step."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("gain_bound", ROOT / "tools" / "gain_bound.py")
gb = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gb)


def test_a_settled_step_with_an_orthogonal_time_scale_averages_the_noise():
    # s = 1 and ds alternating +-1: the information is diagonal, sd(K) = noise / sqrt(n)
    n = 400
    sd = gb.gain_sd(np.ones(n), np.where(np.arange(n) % 2 == 0, 1.0, -1.0), 0.01)
    assert sd[-1] == pytest.approx(0.01 / np.sqrt(n), rel=1e-12)
    assert sd[0] == np.inf  # one scan does not tell two unknowns apart


def test_an_unknown_time_scale_costs_gain_accuracy_until_the_step_settles():
    t = np.arange(1, 6001) * 0.01  # 60 time constants of a first-order lag
    s, ds = 1.0 - np.exp(-t), -t * np.exp(-t)
    sd = gb.gain_sd(s, ds, 0.01)
    known_scale = 0.01 / np.sqrt(np.cumsum(s * s))
    assert np.all(sd[5:] > known_scale[5:])
    assert np.all(np.diff(sd[5:]) <= 0.0)  # each scan adds information
    assert sd[-1] == pytest.approx(known_scale[-1], rel=0.05)  # settled: the mean decides


def test_a_lag_dominant_plant_needs_a_longer_test_than_a_delay_dominant_one():
    from plant_sim.family import plant_family

    plants = {p.name: p for p in plant_family(seed=1, families=("fopdt",))}
    lag, _ = gb.plant_bound(plants["fopdt-18"], 0.01, 2.0)  # Tar / Tu about 9
    delay, _ = gb.plant_bound(plants["fopdt-40"], 0.01, 2.0)  # Tar / Tu about 0.5
    assert lag > 30.0 > 5.0 > delay
