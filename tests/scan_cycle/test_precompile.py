"""The background compile of a cold start: the kernels the child compiles are the ones the
simulation loop and the index I of the default plant's models call (same signatures), so
the run loads them from the cache."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from scan_cycle import precompile

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow

_LOOP_AFTER_CHILD = """
import sys
from numba.core import event
from scan_cycle import precompile
precompile.main()
compiled = set()
class Listener(event.Listener):
    def on_start(self, ev):
        compiled.add(ev.data["dispatcher"].py_func)
    def on_end(self, ev):
        pass
event.register("numba:compile", Listener())
from scan_cycle.config import load_config
from scan_cycle.experiment import run_experiment
x = run_experiment(load_config(sys.argv[1]))
assert x.result.status == "done", x.result.status
from plant_sim.kernel import _simulate
from plant_sim.sopdt_response import sopdt_abs_error_trapezoid
child = [k for k, _ in precompile.kernels()] + [_simulate, sopdt_abs_error_trapezoid]
again = [k.py_func.__qualname__ for k in child if k.py_func in compiled]
print("compiled again:", again)
assert not again
assert "run_simulation" in {f.__qualname__ for f in compiled}
"""


def test_the_loop_loads_every_kernel_the_child_compiled(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run(
        [sys.executable, "-c", _LOOP_AFTER_CHILD, str(ROOT / "configs" / "plant1_slow_scan.toml")],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=600,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "compiled again: []" in out.stdout


def test_no_child_on_a_warm_cache():
    precompile.main()  # compiles, or loads from this session's cache
    assert precompile.start_background_compile() is None
