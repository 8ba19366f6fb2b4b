"""The jitted loop and the stepped Python loop give the same trace and result (a complete
test without noise, and a noisy one with a load step that ends in a fault)."""

import numpy as np
import pytest

from autotuner.enums import Phase
from scan_cycle.config import parse_config
from scan_cycle.experiment import run_experiment

CONFIG = """
[scan]
sample_time = 0.01
post_time = 5.0
[plant]
gain = 1.0
lags = [10.0, 1.0]
delay = 2.0
noise_std = 0.0005
seed = 7
load_step = 0.2
load_time = 150.0
[autotune]
relay_amplitude = 0.1
period_tol = 2e-3
amplitude_tol = 5e-3
steady_tol = 2e-3
dead_time_threshold = 0.05
relay_hysteresis = 0.002
"""


NOISELESS = """
[scan]
sample_time = 0.01
post_time = 20.0
[plant]
num = [2.0]
den = [20.0, 12.0, 1.0]
delay = 3.0
[autotune]
relay_amplitude = 0.1
"""


# CONFIG's load step (twice |K B|) comes at 150 s, in relay1: the relay cannot swing pv back
@pytest.mark.parametrize("text, status", [(NOISELESS, "done"), (CONFIG, "error")])
def test_stepped_equals_jitted(text, status):
    cfg = parse_config(text)
    fast = run_experiment(cfg, quality=False)
    assert fast.result.status == status
    slow = run_experiment(cfg, stepped=True, quality=False)
    assert len(fast.trace) == len(slow.trace)
    assert Phase.RELAY1 in set(fast.trace.phase)  # through the relay cycles
    for name in ("pv", "cv", "phase"):
        np.testing.assert_array_equal(getattr(fast.trace, name), getattr(slow.trace, name))
    assert fast.result == slow.result


CONDITIONS = """
[scan]
sample_time = 0.2
start_time = 20.0
post_time = 5.0
[plant]
num = [2.0]
den = [20.0, 12.0, 1.0]
delay = 3.0
operating_point = 50.0
noise_std = 0.002
seed = 11
quantization = 0.01
spike_rate = 0.01
spike_amplitude = 0.5
drift = 0.0005
rate_limit = 20.0
backlash = 0.05
[autotune]
relay_amplitude = 1.0
"""


def test_stepped_equals_jitted_with_every_signal_condition():
    cfg = parse_config(CONDITIONS)
    fast = run_experiment(cfg, quality=False)
    slow = run_experiment(cfg, stepped=True, quality=False)
    assert len(fast.trace) == len(slow.trace) > 1000
    for name in ("pv", "cv", "phase"):
        np.testing.assert_array_equal(getattr(fast.trace, name), getattr(slow.trace, name))
    assert fast.result == slow.result
    pv = fast.trace.pv
    lsb = pv / 0.01
    np.testing.assert_allclose(lsb, np.round(lsb), atol=1e-9)  # every pv on the LSB grid
    assert np.count_nonzero(np.abs(np.diff(pv)) > 0.4) >= 4  # spikes came through


def test_an_integrating_plant_rests_at_the_operating_point_until_the_test():
    cfg = parse_config(CONDITIONS.replace(
        'num = [2.0]\nden = [20.0, 12.0, 1.0]', 'gain = 0.1\nlags = [5.0]\nintegrating = true'
    ).split("noise_std")[0] + "[autotune]\nrelay_amplitude = 1.0\n")
    fast = run_experiment(cfg)
    slow = run_experiment(cfg, stepped=True)
    np.testing.assert_array_equal(fast.trace.pv, slow.trace.pv)
    assert fast.result.error["name"] == "plant_integrating"
    assert fast.quality["model"] is None
    before = fast.trace.pv[: int(20.0 / 0.2)]
    np.testing.assert_array_equal(before, 0.0)  # the setpoint: at rest on the operating point
