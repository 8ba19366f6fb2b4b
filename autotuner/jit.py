"""The one place that sets the numba options, so every kernel compiles alike."""

from numba import njit

jit = njit(cache=True, nogil=True, error_model="numpy")
"""Decorator for every kernel: cached on disk, releases the GIL, numpy float semantics."""
