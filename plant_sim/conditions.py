"""Real signal conditions of a simulated process, the same in both scan loops.

On the measurement (``measured``): a linear drift [pv units per s], single-scan spikes (with
probability ``spike_rate`` per scan, of ``spike_amplitude`` pv units, sign at random) and the
quantization of the converter (pv rounded to a multiple of the LSB), in that order, after the
white noise. On the actuator (``actuated``): a slew rate limit [cv units per s], then a
backlash (a dead band of total width ``backlash`` cv units between the command and the
plant input); and the input offset of an integrating plant (its input is cv less the output
that balances it). Zero switches a condition off; a process without any leaves pv and cv
untouched, bit for bit.

The conditions travel as a tuple of floats (``signal_tuple``, slots SG_*), the actuator's
state as two floats (the slewed output, the backlash's position), so the kernels take only
scalars (nothing for numba to count references of inside the loop). The spikes draw from a
Generator of their own (``spike_generator``): the white noise's stream stays the same.
"""

import math

import numpy as np

from autotuner.jit import inline, jit

SG_QUANTIZATION = 0  # pv LSB [pv units]
SG_SPIKE_RATE = 1  # probability per scan
SG_SPIKE_AMPLITUDE = 2  # [pv units]
SG_DRIFT = 3  # [pv units per s]
SG_RATE_LIMIT = 4  # actuator slew [cv units per s]
SG_BACKLASH = 5  # total width [cv units]
SG_SAMPLE_TIME = 6  # h [s]
SG_OFFSET = 7  # subtracted from the actuator's output [cv units]
SIGNAL_SLOTS = 8

SPIKE_STREAM = 1
"""Second word of the spikes' seed, [seed, SPIKE_STREAM]: a stream apart from the noise's."""


def signal_tuple(quantization=0.0, spike_rate=0.0, spike_amplitude=0.0, drift=0.0,
                 rate_limit=0.0, backlash=0.0, sample_time=1.0, offset=0.0) -> tuple:
    """The conditions in the kernels' form (all off by default)."""
    return (float(quantization), float(spike_rate), float(spike_amplitude), float(drift),
            float(rate_limit), float(backlash), float(sample_time), float(offset))


def spike_generator(seed: int) -> np.random.Generator:
    """The spikes' random stream for the process seed."""
    return np.random.default_rng([seed, SPIKE_STREAM])


@inline
def measured(sg, pv, k, rng):
    """pv of scan k after the drift, a spike and the quantization (pv noisy already)."""
    if sg[SG_DRIFT] != 0.0:
        pv += sg[SG_DRIFT] * (k * sg[SG_SAMPLE_TIME])
    if sg[SG_SPIKE_RATE] > 0.0:
        if rng.random() < sg[SG_SPIKE_RATE]:
            pv += sg[SG_SPIKE_AMPLITUDE] if rng.random() < 0.5 else -sg[SG_SPIKE_AMPLITUDE]
    q = sg[SG_QUANTIZATION]
    if q > 0.0:
        pv = q * math.floor(pv / q + 0.5)
    return pv


@inline
def actuated(sg, slewed, position, cv):
    """(plant input, slewed output, backlash position) for the command cv, from the actuator's
    state of the last scan."""
    u = cv
    if sg[SG_RATE_LIMIT] > 0.0:
        step = sg[SG_RATE_LIMIT] * sg[SG_SAMPLE_TIME]
        u = min(max(u, slewed - step), slewed + step)
        slewed = u
    if sg[SG_BACKLASH] > 0.0:
        half = 0.5 * sg[SG_BACKLASH]
        if u > position + half:
            position = u - half
        elif u < position - half:
            position = u + half
        u = position
    return u - sg[SG_OFFSET], slewed, position


@jit
def measure(sg, pv, k, rng):
    """``measured`` from Python (the stepped loop's simulated process)."""
    return measured(sg, pv, k, rng)


@jit
def actuate(sg, slewed, position, cv):
    """``actuated`` from Python."""
    return actuated(sg, slewed, position, cv)
