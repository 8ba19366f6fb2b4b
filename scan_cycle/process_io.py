"""Process I/O for the stepped scan loop: where pv comes from and where cv goes.

A ProcessIO is read once and written once per scan, in that order. The simulated process
wraps the plant kernels with noise and a load step; the CAN and OPC UA adapters are others.
"""

from typing import Protocol

import numpy as np

from plant_sim.conditions import SG_OFFSET, actuate, measure, signal_tuple, spike_generator
from plant_sim.kernel import advance, output
from plant_sim.model import DiscretePlant


class ProcessIO(Protocol):
    def read(self) -> tuple[float, bool]:
        """The process value of this scan, and whether it is a fresh measurement."""

    def write(self, cv: float) -> None:
        """The controller output of this scan."""


class SimulatedProcess:
    """A discretised plant at the scan period, with measurement noise, a load step and the
    signal conditions (plant_sim.conditions; ``signal`` from signal_tuple, the spikes drawn
    from spike_generator(seed)), scan for scan as scan_cycle.sim_loop."""

    def __init__(
        self,
        plant: DiscretePlant,
        u_init: float,
        noise: np.ndarray,
        load_scan: int,
        load_value: float,
        signal: tuple | None = None,
        seed: int = 0,
    ):
        self.signal = signal_tuple(sample_time=plant.sample_time) if signal is None else signal
        self.plant = plant
        self.state = plant.new_state(u_init - self.signal[SG_OFFSET])
        self.noise = noise
        self.load_scan = load_scan
        self.load_value = load_value
        self.spike_rng = spike_generator(seed)
        self.slewed = self.position = float(u_init)
        self.k = 0

    def read(self) -> tuple[float, bool]:
        y = output(self.plant, self.state)
        pv = y + self.noise[self.k] if self.k < self.noise.shape[0] else y
        return measure(self.signal, pv, self.k, self.spike_rng), True

    def write(self, cv: float) -> None:
        u, self.slewed, self.position = actuate(self.signal, self.slewed, self.position, cv)
        if self.k >= self.load_scan:
            u += self.load_value
        advance(self.plant, self.state, u)
        self.k += 1
