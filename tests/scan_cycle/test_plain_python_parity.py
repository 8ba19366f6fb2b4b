"""The whole experiment run as plain Python (numba's JIT disabled) equals the jitted one.

The benchmark's plain-Python reference (tools/benchmark.py) rests on this: the same code, the
same scans, the same results. Two short experiments (paper plant 1 at a 0.2 s scan, about
5,500 scans each: seconds in plain Python) through every phase, the fit of the whole record
included, one noise-free and one with measurement noise (which also runs the moving averages,
the pretest fit and the dead-time alternation of the refinement), in a subprocess with
NUMBA_DISABLE_JIT=1.

How close: bit for bit. The trace (pv, cv, phase of every scan), the model, the measurements
and the PID are equal to the last bit; no tolerance is needed, so none is allowed. A
difference means the kernels no longer compute the same thing in both modes (a fast-math
flag, a numba-only code path, a different random stream).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from autotuner.enums import PHASE_NAMES, Phase
from scan_cycle.config import parse_config
from scan_cycle.experiment import run_experiment

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]

PLANT1_COARSE = """
[scan]
sample_time = 0.2
[plant]
num = [2.0]
den = [20.0, 12.0, 1.0]
delay = 3.0
{noise}
[autotune]
relay_amplitude = 0.1
{profile}
"""
CONFIGS = {
    # the paper profile runs every phase (the saturation relays too), the default short
    # profile its own transitions (the deferred second experiment) and the noisy path
    "noise-free": PLANT1_COARSE.format(noise="", profile='profile = "paper"'),
    "noisy": PLANT1_COARSE.format(noise="noise_std = 0.002\nseed = 3", profile=""),
}

_PLAIN = """
import json, sys
import numpy as np
from numba.core import config
from autotuner.block import scan_step
from scan_cycle.config import parse_config
from scan_cycle.experiment import run_experiment
from scan_cycle.sim_loop import run_simulation

assert config.DISABLE_JIT
assert type(run_simulation).__name__ == "function" and type(scan_step).__name__ == "function"
configs = json.loads(sys.argv[1])
out = {}
for name, text in configs.items():
    x = run_experiment(parse_config(text), quality=False)
    np.save(sys.argv[2] + "_" + name + ".npy", np.stack([x.trace.pv, x.trace.cv, x.trace.phase]))
    out[name] = {"scans": x.scans, "result": x.result.to_dict()}
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def plain_python(tmp_path_factory):
    """{name: (scans, result dict, trace rows pv, cv, phase)} of the plain-Python runs."""
    stem = str(tmp_path_factory.mktemp("plain") / "trace")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", _PLAIN, json.dumps(CONFIGS), stem], cwd=ROOT,
                         env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    runs = json.loads(out.stdout)
    return {name: (r["scans"], r["result"], np.load(f"{stem}_{name}.npy"))
            for name, r in runs.items()}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_plain_python_experiment_equals_the_jitted_one_bit_for_bit(plain_python, name):
    scans, result, trace = plain_python[name]
    x = run_experiment(parse_config(CONFIGS[name]), quality=False)
    assert x.result.status == "done"
    assert x.result.model_record_fit is not None
    # the paper profile refines; the short one needs no second experiment on plant 1
    assert (x.result.model_refined is not None) == (name == "noise-free")
    assert scans == x.scans
    # the whole test is in the trace, every phase the profile ran
    ran = {PHASE_NAMES.index(p["phase"]) for p in x.result.phases}
    assert set(np.unique(x.trace.phase)) >= ran | {Phase.IDLE}
    jitted = np.stack([x.trace.pv, x.trace.cv, x.trace.phase])
    np.testing.assert_array_equal(trace, jitted)  # every scan, exactly
    # the model, the measurements, the PID and the timeline, exactly (JSON keeps every bit)
    assert result == json.loads(json.dumps(x.result.to_dict()))
    if name == "noisy":
        assert "relay2" in x.result.test["skipped_phases"]
        assert x.result.measurements["filter_scans"] > 1
