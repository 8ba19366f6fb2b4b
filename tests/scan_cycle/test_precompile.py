"""The two-process compile of a cold start: the kernels the child and this process compile
before the loop are the ones the simulation loop and the index I of the default plant's
models call (same signatures), so the loop compiles none of them again, and after
``autotune precompile`` a first run compiles nothing; the wait for the child ends when its
kernels are cached, when it exits, or at the time limit."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from numba import types

from scan_cycle import precompile

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow

_COLD_START = """
import sys
from numba.core import event
from scan_cycle import precompile
from scan_cycle.cli import main
from scan_cycle.sim_loop import run_simulation
compiled, in_loop = [], [False]  # (function, while the loop compiled)
class Listener(event.Listener):
    def on_start(self, ev):
        f = ev.data["dispatcher"].py_func
        compiled.append((f, in_loop[0]))
        in_loop[0] = in_loop[0] or f is run_simulation.py_func
    def on_end(self, ev):
        if ev.data["dispatcher"].py_func is run_simulation.py_func:
            in_loop[0] = False
event.register("numba:compile", Listener())
assert main(sys.argv[1:]) == 0
if sys.argv[1] == "precompile":
    from plant_sim.kernel import _simulate
    from plant_sim.sopdt_response import sopdt_abs_error_trapezoid
    before = precompile.child_kernels() + precompile.parent_kernels()
    before = [k.py_func for k, _ in before] + [_simulate.py_func, sopdt_abs_error_trapezoid.py_func]
    assert run_simulation.py_func in {f for f, _ in compiled}
    print("compiled again:", [f.__qualname__ for f, loop in compiled if loop and f in before])
else:
    print("compiled:", [f.__qualname__ for f, _ in compiled])
"""


@pytest.mark.cold_compile
def test_precompile_compiles_each_kernel_once_and_the_first_run_nothing(tmp_path):
    """On an empty cache, ``autotune precompile`` as a new install runs it: the loop compiles
    none of the kernels the two processes compiled before it (same signatures); then the
    first ``autotune run`` compiles nothing at all."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))

    def autotune(*args: str) -> str:
        out = subprocess.run([sys.executable, "-c", _COLD_START, *args], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stdout + out.stderr
        return out.stdout

    out = autotune("precompile")
    assert "autotune: kernels ready in " in out and str(tmp_path / "cache") in out
    assert "compiled again: []" in out
    out = autotune("run")
    assert "Simulated " in out and "compiled: []" in out


def test_no_child_on_a_warm_cache():
    precompile.main()  # compiles, or loads from this session's cache
    assert precompile.start_background_compile() is None


def test_cached_tells_a_cached_signature_from_one_never_compiled():
    precompile.main()
    kernel, sig = precompile.child_kernels()[0]
    assert precompile._cached(kernel, sig)
    assert not precompile._cached(kernel, sig[:2] + (types.float32,) * 3)


def test_no_compile_here_on_a_warm_cache(monkeypatch):
    precompile.main()
    monkeypatch.setattr(precompile, "parent_kernels", lambda: pytest.fail("compiled"))
    precompile.compile_for_cold_start()


def test_every_phase_is_compiled_once_by_one_of_the_two():
    from autotuner.enums import PHASE_NAMES

    kernels = [k for k, _ in precompile.child_kernels() + precompile.parent_kernels()]
    phases = [k.py_func.__name__ for k in kernels if k.py_func.__name__.startswith("phase_")]
    assert sorted(phases) == sorted(f"phase_{name}" for name in PHASE_NAMES[1:])  # not idle


def _stub_cache(monkeypatch, answers):
    """_cached answers in turn (the last one from then on)."""
    calls = []

    def cached(kernel, sig):
        calls.append(kernel)
        return answers[min(len(calls), len(answers)) - 1]

    monkeypatch.setattr(precompile, "_cached", cached)
    return calls


def test_the_wait_ends_when_the_child_kernels_are_cached(monkeypatch):
    calls = _stub_cache(monkeypatch, [False, False, True])
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        assert precompile.wait_for_child(child, limit_s=20.0)
        assert len(calls) == 3
        assert child.poll() is None  # it was not waited for
    finally:
        child.kill()
        child.wait()


def test_the_wait_ends_when_the_child_exits_without_them(monkeypatch):
    _stub_cache(monkeypatch, [False])
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    assert not precompile.wait_for_child(child, limit_s=60.0)
    assert child.poll() == 0


def test_the_wait_ends_at_its_limit(monkeypatch):
    _stub_cache(monkeypatch, [False])
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        t0 = time.monotonic()
        assert not precompile.wait_for_child(child, limit_s=0.2)
        assert time.monotonic() - t0 < 10.0
    finally:
        child.kill()
        child.wait()
