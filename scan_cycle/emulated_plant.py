"""The plant an emulator serves and the faults it injects, whatever carries the signals
(CAN frames in scan_cycle.can.emulator, OPC UA nodes in scan_cycle.opcua.emulator).

One step per call of ``step(u)``: the discretised plant at the scan period, measurement
noise by step, and the faults of the transport-neutral kind: a measurement dropped (share
``drop_rate``), an extra latency [s] before each measurement goes out, an output frozen
from step ``freeze_after`` on, and a stop at step ``stop_after``.
"""

import numpy as np

from plant_sim.kernel import advance, output
from plant_sim.model import DiscretePlant, PlantState


class EmulatedPlant:
    def __init__(self, plant: DiscretePlant, u_init: float, noise=None,
                 drop_rate: float = 0.0, freeze_after: int | None = None,
                 stop_after: int | None = None, latency_s: float = 0.0, seed: int = 0):
        self.plant = plant
        self.state = plant.new_state(u_init)
        self.noise = np.zeros(0) if noise is None else noise
        self.drop_rate = drop_rate
        self.freeze_after = freeze_after
        self.stop_after = stop_after
        self.latency_s = latency_s
        self.rng = np.random.default_rng(seed)
        self.k = 0  # steps made
        self.frozen_y = None

    @property
    def u_last(self) -> float:
        """The plant input of the last step (u_init before the first)."""
        return float(self.state.ring[self.state.head[0]])

    def warm_up(self) -> None:
        """Compile (or load) the plant kernels on a copy of the state, before any peer waits."""
        s = self.state
        copy = PlantState(s.x.copy(), s.ring.copy(), s.head.copy())
        output(self.plant, copy)
        advance(self.plant, copy, self.u_last)

    def output(self) -> float:
        """y[k] with its noise, or the value frozen at freeze_after."""
        y = output(self.plant, self.state)
        if self.k < self.noise.shape[0]:
            y += self.noise[self.k]
        if self.freeze_after is not None and self.k >= self.freeze_after:
            self.frozen_y = y if self.frozen_y is None else self.frozen_y
            return self.frozen_y
        return y

    def step(self, u: float) -> None:
        advance(self.plant, self.state, u)
        self.k += 1

    def dropped(self) -> bool:
        """Whether this measurement is lost (one draw per measurement sent)."""
        return self.drop_rate > 0.0 and self.rng.random() < self.drop_rate

    @property
    def stopped(self) -> bool:
        """The stop fault: no more steps from stop_after on."""
        return self.stop_after is not None and self.k >= self.stop_after
