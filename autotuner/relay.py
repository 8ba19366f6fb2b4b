"""Relay elements, acting on a signal s whose positive side asks for a positive output."""

from .jit import inline


@inline
def ideal_relay(s, previous, amplitude, hysteresis):
    """+-amplitude with a hysteresis band [-hysteresis, hysteresis] around zero.

    ``previous`` is the last output; inside the band it is held (0 starts on s's side)."""
    if s > hysteresis:
        return amplitude
    if s < -hysteresis:
        return -amplitude
    if previous == 0.0:
        return amplitude if s >= 0.0 else -amplitude
    return previous


@inline
def saturation_relay(s, slope, amplitude):
    """Linear with ``slope`` (output units per signal unit), clipped at +-amplitude."""
    v = slope * s
    if v > amplitude:
        return amplitude
    if v < -amplitude:
        return -amplitude
    return v
