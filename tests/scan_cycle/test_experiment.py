"""run_experiment's setup: the discretised plant is kept for the next experiment on it."""

from dataclasses import replace
from pathlib import Path

from plant_sim.model import PlantSpec
from scan_cycle.config import load_config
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
