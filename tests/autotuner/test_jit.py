"""The kernels' on-disk cache: keyed by the digest of all the packages' sources, so a kernel
whose callee in another file changed compiles again instead of loading the old code."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from autotuner import jit as jit_module
from autotuner.jit import PACKAGES, SourceStampedCache, source_digest
from autotuner.phases import phase_tune

ROOT = Path(__file__).resolve().parents[2]


def _tree(tmp_path: Path) -> Path:
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def test_the_digest_follows_every_source_of_the_packages(tmp_path, monkeypatch):
    monkeypatch.setattr(jit_module, "ROOT", _tree(tmp_path))
    first = source_digest()
    assert source_digest() == first
    tuning = tmp_path / "autotuner" / "tuning.py"
    tuning.write_text(tuning.read_text() + "\n")
    assert source_digest() != first
    (tmp_path / "scan_cycle" / "new_module.py").write_text("")
    changed = source_digest()
    (tmp_path / "scan_cycle" / "new_module.py").unlink()
    assert changed != source_digest()
    before = source_digest()
    (tmp_path / "README.md").write_text("not a source")  # outside the packages
    assert source_digest() == before


def test_every_kernel_keys_its_cache_by_the_digest():
    assert isinstance(phase_tune._cache, SourceStampedCache)
    from scan_cycle.precompile import parent_kernels

    kernel, sig = parent_kernels()[-1]
    assert kernel is phase_tune
    key = kernel._cache._index_key(sig, kernel.targetctx.codegen())
    assert key[-1] == source_digest()


_COMPILES_PHASE_TUNE = """
from numba.core import event
compiled = []
class Listener(event.Listener):
    def on_start(self, ev):
        compiled.append(ev.data["dispatcher"].py_func.__qualname__)
    def on_end(self, ev):
        pass
event.register("numba:compile", Listener())
from scan_cycle.precompile import parent_kernels
kernel, sig = parent_kernels()[-1]
kernel.compile(sig)
print("phase_tune compiled" if "phase_tune" in compiled else "phase_tune loaded")
"""


@pytest.mark.slow
@pytest.mark.cold_compile
def test_a_caller_compiles_again_when_a_callee_in_another_file_changes(tmp_path):
    # phase_tune (phases.py) calls the tuning rules (tuning.py); only tuning.py is edited
    tree = _tree(tmp_path / "src")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(tree))

    def run() -> str:
        out = subprocess.run([sys.executable, "-c", _COMPILES_PHASE_TUNE], cwd=tree, env=env,
                             capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr
        return out.stdout.strip()

    assert run() == "phase_tune compiled"
    assert run() == "phase_tune loaded"
    tuning = tree / "autotuner" / "tuning.py"
    tuning.write_text(tuning.read_text() + "\n# edited\n")
    assert run() == "phase_tune compiled"
