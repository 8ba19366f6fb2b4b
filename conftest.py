"""Test-session setup: one BLAS thread and a numba cache keyed by the sources.

The kernels and the linear algebra around them work on matrices of a few rows, where
OpenBLAS's extra threads only spin: on a machine whose cores are busy, a batch of small expm
calls (the exact step responses of the figures and the quality tests) takes ten times as long
with two threads as with one. The variable is set before numpy loads, and the tests'
subprocesses inherit it, as the ``autotune`` command limits itself (scan_cycle.cli).

numba invalidates a cached kernel only when its own file changes, not when a kernel it calls
in another module does. Keying the cache folder by a hash of every package source makes any
edit recompile everything once, so tests never run a stale kernel.
"""

import hashlib
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parent


def _source_hash() -> str:
    h = hashlib.sha256()
    for pkg in ("autotuner", "plant_sim", "scan_cycle"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache" / _source_hash()))


def pytest_collection_modifyitems(config, items):
    """vcan-marked tests need a SocketCAN vcan0; without one they are skipped here and run
    in a VM by tools/vcan_vm.py (which .ci/run calls)."""
    import pytest

    if Path("/sys/class/net/vcan0").exists():
        return
    skip = pytest.mark.skip(reason="no vcan0 here: run python tools/vcan_vm.py")
    for item in items:
        if "vcan" in item.keywords:
            item.add_marker(skip)
