"""run_experiment's setup: the discretised plant is kept for the next experiment on it; the
trace grows with the scans that run."""

import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from plant_sim.model import PlantSpec
from scan_cycle import experiment
from scan_cycle.config import load_config, parse_config
from scan_cycle.experiment import _discrete_plant, run_experiment

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_experiments_on_one_plant_share_its_discretisation_and_not_its_state():
    cfg = load_config(CONFIGS / "plant1.toml")
    cfg = replace(cfg, process=replace(cfg.process, noise_std=0.002, seed=7))
    h = cfg.scan.sample_time
    _discrete_plant.cache_clear()
    first = run_experiment(cfg, quality=False, trace=False)
    same_plant = PlantSpec(tuple(cfg.plant.num), tuple(cfg.plant.den), cfg.plant.delay)
    kept = _discrete_plant(same_plant, h)
    assert _discrete_plant.cache_info().hits == 1
    assert kept.sample_time == h
    other = _discrete_plant(cfg.plant, 2 * h)
    assert other is not kept and other.sample_time == 2 * h
    again = run_experiment(cfg, quality=False, trace=False)  # on the kept plant
    assert _discrete_plant(cfg.plant, h) is kept
    assert again.result.to_dict() == first.result.to_dict()
    assert again.scans == first.scans


NOISY_LOAD_POST = """
[scan]
sample_time = 0.01
post_time = 30.0
[plant]
num = [2.0]
den = [20.0, 12.0, 1.0]
delay = 3.0
noise_std = 0.002
seed = 5
load_step = 0.01
load_time = 300.0
[autotune]
relay_amplitude = 0.1
"""


@pytest.mark.slow
def test_a_trace_grown_in_small_chunks_gives_the_same_run(monkeypatch):
    """The loop resumes where the full trace stopped it: plant, block, noise generator and the
    stop scan (set in one chunk, reached 3000 scans later) carry over, bit for bit."""
    cfg = parse_config(NOISY_LOAD_POST)
    whole = run_experiment(cfg, quality=False)
    monkeypatch.setattr(experiment, "TRACE_SCANS", 500)
    chunked = run_experiment(cfg, quality=False)
    assert chunked.scans == whole.scans > 500 * 32  # the trace doubled 5 times or more
    for name in ("pv", "cv", "phase"):
        assert np.array_equal(getattr(chunked.trace, name), getattr(whole.trace, name))
    assert chunked.result.to_dict() == whole.result.to_dict()
    assert run_experiment(cfg, quality=False, trace=False).result.to_dict() == \
        whole.result.to_dict()


@pytest.mark.slow
def test_the_trace_is_sized_by_the_scans_run_not_by_max_duration():
    """[scan] max_duration = 200,000 s is 2e7 scans (340 MB of trace preallocated before);
    the test ends after about 1e5 of them, and the run allocates a few MB."""
    cfg = load_config(CONFIGS / "plant1.toml")
    cfg = replace(cfg, scan=replace(cfg.scan, max_duration=200_000.0))
    run_experiment(cfg, quality=False)  # compiled or loaded outside the measurement
    tracemalloc.start()
    try:
        x = run_experiment(cfg, quality=False)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert x.result.status == "done" and len(x.trace) == x.scans < 200_000
    assert peak < 16 << 20


@pytest.mark.parametrize("gain", [1e-9, 1e-6, 2.0, 1e4])
def test_the_model_is_the_same_in_any_unit_of_pv(gain):
    # plant 1 with pv in another unit (m^3/s to Pa): every threshold is relative to pv's
    # own scale, so the model is plant 1's (before, 1e-6 gave theta +2.6 %, 1e-9 no_response)
    cfg = parse_config(f"[plant]\nnum = [{gain!r}]\nden = [20.0, 12.0, 1.0]\ndelay = 3.0\n"
                       f"[autotune]\nrelay_amplitude = 0.1\n[pid]\nkp = {0.5 / gain!r}\n"
                       "ti = 10.0\n")
    r = run_experiment(cfg).result
    assert r.status == "done", r.error
    m = r.model
    assert m.K == pytest.approx(gain, rel=1e-8)
    assert m.theta == pytest.approx(3.0, abs=1e-4)
    assert m.T1 == pytest.approx(10.0, rel=1e-5) and m.T2 == pytest.approx(2.0, rel=1e-5)
