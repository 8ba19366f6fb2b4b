"""Test-session setup: one BLAS thread.

The kernels and the linear algebra around them work on matrices of a few rows, where
OpenBLAS's extra threads only spin: on a machine whose cores are busy, a batch of small expm
calls (the exact step responses of the figures and the quality tests) takes ten times as long
with two threads as with one. The variable is set before numpy loads, and the tests'
subprocesses inherit it, as the ``autotune`` command limits itself (scan_cycle.cli).

The tests use the numba cache the ``autotune`` command uses (numba's default, or
NUMBA_CACHE_DIR), so the kernels ``make``'s set-up precompiled are found; autotuner.jit keys
every cached kernel by the digest of all the sources, so an edit never loads a stale one.
"""

import os
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def pytest_collection_modifyitems(config, items):
    """cold_compile tests first: with one process per core (make test) their files then run
    beside the rest, not after it. vcan-marked tests need a SocketCAN vcan0; without one they
    are skipped here and run in a VM by tools/vcan_vm.py (which .ci/run calls)."""
    import pytest

    items.sort(key=lambda item: "cold_compile" not in item.keywords)  # stable
    if Path("/sys/class/net/vcan0").exists():
        return
    skip = pytest.mark.skip(reason="no vcan0 here: run python tools/vcan_vm.py")
    for item in items:
        if "vcan" in item.keywords:
            item.add_marker(skip)
