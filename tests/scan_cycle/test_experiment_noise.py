"""The jitted loop draws noise for a first block of scans and reruns with all of it only
when the test outlives the block: the result must not depend on the block size."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from scan_cycle import experiment
from scan_cycle.config import load_config

SLOW_SCAN = Path(__file__).resolve().parents[2] / "configs" / "plant1_slow_scan.toml"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def noisy():
    cfg = load_config(SLOW_SCAN)
    return dataclasses.replace(cfg, process=dataclasses.replace(cfg.process, noise_std=0.002,
                                                                seed=4))


def test_a_test_longer_than_the_noise_block_reruns_with_the_same_noise(noisy, monkeypatch):
    whole = experiment.run_experiment(noisy, quality=False)
    assert len(whole.trace) < experiment.NOISE_BLOCK_SCANS
    monkeypatch.setattr(experiment, "NOISE_BLOCK_SCANS", 1000)
    rerun = experiment.run_experiment(noisy, quality=False)
    assert rerun.result.status == whole.result.status == "done"
    assert rerun.result.model == whole.result.model
    np.testing.assert_array_equal(rerun.trace.pv, whole.trace.pv)
    np.testing.assert_array_equal(rerun.trace.cv, whole.trace.cv)


def test_jitted_loop_with_a_noise_block_equals_the_stepped_loop_with_all_noise(noisy):
    fast = experiment.run_experiment(noisy, quality=False)
    stepped = experiment.run_experiment(noisy, stepped=True, quality=False)
    assert fast.result.model == stepped.result.model
    np.testing.assert_array_equal(fast.trace.pv, stepped.trace.pv)
