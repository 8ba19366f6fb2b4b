"""Process I/O for the stepped scan loop: where pv comes from and where cv goes.

A ProcessIO is read once and written once per scan, in that order. The simulated process
wraps the plant kernels with noise and a load step; the CAN and OPC UA adapters are others.
"""

from typing import Protocol

import numpy as np

from plant_sim.kernel import advance, output
from plant_sim.model import DiscretePlant


class ProcessIO(Protocol):
    def read(self) -> tuple[float, bool]:
        """The process value of this scan, and whether it is a fresh measurement."""

    def write(self, cv: float) -> None:
        """The controller output of this scan."""


class SimulatedProcess:
    """A discretised plant at the scan period, with measurement noise and a load step."""

    def __init__(
        self,
        plant: DiscretePlant,
        u_init: float,
        noise: np.ndarray,
        load_scan: int,
        load_value: float,
    ):
        self.plant = plant
        self.state = plant.new_state(u_init)
        self.noise = noise
        self.load_scan = load_scan
        self.load_value = load_value
        self.k = 0

    def read(self) -> tuple[float, bool]:
        y = output(self.plant, self.state)
        return (y + self.noise[self.k] if self.k < self.noise.shape[0] else y), True

    def write(self, cv: float) -> None:
        u = cv + self.load_value if self.k >= self.load_scan else cv
        advance(self.plant, self.state, u)
        self.k += 1
