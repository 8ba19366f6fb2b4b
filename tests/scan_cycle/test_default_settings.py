"""The whole autotune at the tuner's default settings ([autotune] gives the relay amplitude
only) on processes without dead time at time scales from 10 s to 1000 s: the plant family
scales freeze_time, steady_window and pretest_timeout with each plant's residence time, as a
user who knows the process would; these runs keep the defaults, as a user who does not."""

import importlib.util
from pathlib import Path

import pytest

from plant_sim.reference import ar_index, ar_reference, best_sopdt
from plant_sim.robustness import loop_robustness
from scan_cycle.experiment import run_experiment

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("default_settings",
                                               ROOT / "tools" / "default_settings.py")
_tool = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_tool)
default_config = _tool.config  # the tool's grid and these runs: one config


def index_within(cfg, model, slack):
    """Whether I_ar of the model is at most 2 I_best + slack on the configured plant."""
    reference = ar_reference(cfg.plant)
    best = best_sopdt(cfg.plant, reference)
    return ar_index(reference, model.K, model.theta, model.a, model.b) <= (
        2.0 * best["I"] + slack)


@pytest.mark.parametrize("lags, h", [([10.0, 10.0], 0.1), ([100.0, 100.0], 4.0 / 3.0),
                                     ([100.0, 100.0, 100.0], 2.0), ([1000.0, 200.0], 8.0)])
def test_a_lag_process_at_the_default_settings_is_done_within_the_index_target(lags, h):
    # each an S-shaped step without dead time, whose onset accelerates for more than the
    # 10 windows of the default 1 s (or one-scan) window: it was taken for a ramp
    # (plant_integrating) before the ramp count required changes that stay the same
    cfg = default_config(lags, 0.0, h)
    r = run_experiment(cfg, trace=False).result
    assert r.status == "done", r.error
    assert index_within(cfg, r.model, 0.005)
    p = cfg.plant
    rob = loop_robustness(p.num, p.den, p.delay + 0.5 * h, r.pid["Kp"], r.pid["Ti"],
                          r.pid["Td"])
    assert rob["stable"] and rob["Ms"] <= 2.0


def test_a_noisy_process_at_a_coarse_scan_holds_the_freeze_for_its_noise_estimate():
    # 2 e^-100s/(100 s + 1) at 1 % noise, scanned at Tar / 120 = 1.67 s: the default 10 s
    # freeze is 6 scans, whose noise estimate came out at half the noise; the pretest then
    # took the noise for the response before the dead time had passed (load_disturbance)
    h = 200.0 / 120.0
    cfg = default_config([100.0], 100.0, h, noise_std=0.1)
    r = run_experiment(cfg, trace=False).result
    assert r.status == "done", r.error
    freeze = next(p for p in r.phases if p["phase"] == "freeze")
    assert freeze["duration_s"] == pytest.approx(50 * h)
    assert r.measurements["dead_time"] >= 90.0  # the response came after the dead time
    assert index_within(cfg, r.model, 0.01)
