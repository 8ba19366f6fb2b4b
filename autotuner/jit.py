"""The one place that sets the numba options, so every kernel compiles alike.

``jit`` makes a compiled function of its own: the entry points (the simulation loop, the scan
step, the phase dispatcher) and the large kernels called from several places (the model
cycle, the pretest fit, the tuning rules). ``inline`` is for everything else: numba copies its
body into the jitted caller (before type inference), so the scan path has no call overhead
and no separately compiled, cached and re-linked library per helper. Called from Python, an
``inline`` kernel compiles on its own like a ``jit`` one (the tests drive them that way).
"""

from numba import njit

_OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}

jit = njit(**_OPTIONS)
"""Decorator for a kernel compiled on its own: cached on disk, releases the GIL, numpy float
semantics. Call it from jitted code only with non-literal arguments (variables, record
fields, enum constants): numba compiles one specialisation per literal int or bool."""

inline = njit(inline="always", **_OPTIONS)
"""Decorator for a small or single-use kernel: inlined into its jitted callers."""
