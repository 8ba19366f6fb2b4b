"""The jitted loop draws its measurement noise scan by scan from default_rng(seed): the same
samples as measurement_noise (which the stepped loop and the CAN emulator use), so both loops
give the same test."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from plant_sim.model import measurement_noise
from scan_cycle import experiment
from scan_cycle.config import load_config

SLOW_SCAN = Path(__file__).resolve().parents[2] / "configs" / "plant1_slow_scan.toml"

pytestmark = pytest.mark.slow
CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.fixture(scope="module")
def noisy():
    cfg = load_config(SLOW_SCAN)
    return dataclasses.replace(cfg, process=dataclasses.replace(cfg.process, noise_std=0.002,
                                                                seed=4))


def test_jitted_loop_draws_the_noise_of_measurement_noise(noisy):
    fast = experiment.run_experiment(noisy, quality=False)
    assert fast.result.status == "done"
    clean = experiment.run_experiment(
        dataclasses.replace(noisy, process=dataclasses.replace(noisy.process, noise_std=0.0)),
        quality=False,
    )
    n = 15  # within the 3 s dead time (15 scans) the noise has not reached the plant's y yet
    noise = measurement_noise(noisy.process.noise_std, noisy.process.seed, fast.scans)
    np.testing.assert_array_equal(fast.trace.pv[:n], clean.trace.pv[:n] + noise[:n])


def test_jitted_loop_equals_the_stepped_loop_with_the_same_noise(noisy):
    fast = experiment.run_experiment(noisy, quality=False)
    stepped = experiment.run_experiment(noisy, stepped=True, quality=False)
    assert fast.result.model == stepped.result.model
    np.testing.assert_array_equal(fast.trace.pv, stepped.trace.pv)
    np.testing.assert_array_equal(fast.trace.cv, stepped.trace.cv)


def test_without_a_trace_the_result_is_the_same(noisy):
    with_trace = experiment.run_experiment(noisy, quality=False)
    bare = experiment.run_experiment(noisy, quality=False, trace=False)
    assert bare.trace is None
    assert bare.scans == with_trace.scans == len(with_trace.trace)
    assert bare.result.model == with_trace.result.model


def test_the_summary_names_an_unsettled_pretest_and_the_timeout_to_set():
    # plant 1 at 1 % noise settles its tail at about 140 s: a pretest_timeout of 80 s ends
    # the pretest unsettled; the summary says so and what pretest_timeout to give instead
    from scan_cycle.config import parse_config
    from scan_cycle.report.result import summary

    cfg = parse_config((CONFIGS / "plant1.toml").read_text().replace(
        "delay = 3.0", "delay = 3.0\nnoise_std = 0.002\nseed = 3") + "pretest_timeout = 80.0\n")
    text = summary(experiment.run_experiment(cfg))
    assert "Status: done" in text
    assert "Warning 128 pretest_unsettled" in text
    assert "  recommended pretest_timeout: 160 s" in text
