"""The one place that sets the numba options, so every kernel compiles alike.

``jit`` makes a compiled function of its own: the entry points (the simulation loop, the
phases, the block's scans around the phase dispatch), the large kernels called from several
places (the model cycle, the pretest fit, the tuning rules, the 2x2 matrix exponential) and
the helpers that run once per test or per fit but are called from several kernels (the
closed form, the record fit, its parabolic steps, the step weights, the end of a test), since
numba types and lowers an inlined body anew at every call site. ``inline`` is for everything
else: numba copies its body into the jitted caller (before type inference), so the scan path
has no call overhead and no separately compiled, cached and re-linked library per helper.
Called from Python, an ``inline`` kernel compiles on its own like a ``jit`` one (the tests
drive them that way).

Both cache the compiled code on disk. numba keys a cached kernel by its own source file's
time stamp only, while the code it holds includes every kernel it calls or inlines, from
other files too: edit a callee and its callers would load with the old one compiled in. So
each kernel's cache key here also holds the digest of all the packages' sources, and any
source change compiles everything anew.
"""

import functools
import hashlib
from pathlib import Path

from numba import njit
from numba.core.caching import FunctionCache

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("autotuner", "plant_sim", "scan_cycle")  # the packages whose kernels call each other


def source_digest() -> str:
    """SHA-256 of the paths and contents of every Python source in PACKAGES under ROOT."""
    digest = hashlib.sha256()
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            digest.update(path.relative_to(ROOT).as_posix().encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


_digest = functools.cache(source_digest)  # read once per process, at the first cache look-up


class SourceStampedCache(FunctionCache):
    """numba's on-disk cache of one kernel, its entries keyed also by source_digest()."""

    def _index_key(self, sig, codegen):
        return (*super()._index_key(sig, codegen), _digest())


def _kernel_decorator(**options):
    def decorate(fn):
        # cache=False and the cache set here: numba's own would be built and discarded (each
        # build checks its directory by writing a file)
        kernel = njit(cache=False, nogil=True, error_model="numpy", **options)(fn)
        kernel._cache = SourceStampedCache(fn)
        return kernel

    return decorate


jit = _kernel_decorator()
"""Decorator for a kernel compiled on its own: cached on disk, releases the GIL, numpy float
semantics. Call it from jitted code only with non-literal arguments (variables, record
fields, enum constants): numba compiles one specialisation per literal int or bool."""

inline = _kernel_decorator(inline="always")
"""Decorator for a small or single-use kernel: inlined into its jitted callers."""
