"""Plant emulator on a CAN bus: steps the configured plant, reads u frames, sends y frames.

Lockstep clock: one plant step per received ControllerOutput frame (deterministic, fast, for
tests); the emulator sends y[0] first and then y[k+1] after each u[k], until the controller's
TunerStatus frame. Start the controller first: y[0] goes to whoever is on the bus.
Real-time clock: free running at its own period on the newest u received. Faults: noise
(config), a frame drop rate, extra latency before each y frame, a frozen output, a stuck
alive counter, a stop.
"""

import time

import numpy as np

from plant_sim.kernel import advance, output
from plant_sim.model import DiscretePlant, PlantState

from .can_io import ALIVE_MODULO, load_dbc, require_can


class PlantEmulator:
    def __init__(self, bus, plant: DiscretePlant, u_init: float, noise=None, db=None,
                 drop_rate: float = 0.0, freeze_after: int | None = None,
                 stop_after: int | None = None, latency_s: float = 0.0,
                 stuck_counter_after: int | None = None, seed: int = 0):
        self.can, _ = require_can()
        self.bus = bus
        self.plant = plant
        self.state = plant.new_state(u_init)
        self.noise = np.zeros(0) if noise is None else noise
        self.db = db or load_dbc()
        self._meas = self.db.get_message_by_name("PlantMeasurement")
        self._out = self.db.get_message_by_name("ControllerOutput")
        self._status = self.db.get_message_by_name("TunerStatus")
        self.drop_rate = drop_rate
        self.freeze_after = freeze_after
        self.stop_after = stop_after
        self.latency_s = latency_s
        self.stuck_counter_after = stuck_counter_after
        self.rng = np.random.default_rng(seed)
        self.k = 0
        self.alive = 0
        self.frozen_y = None

    def output(self) -> float:
        y = output(self.plant, self.state)
        if self.k < self.noise.shape[0]:
            y += self.noise[self.k]
        if self.freeze_after is not None and self.k >= self.freeze_after:
            self.frozen_y = y if self.frozen_y is None else self.frozen_y
            return self.frozen_y
        return y

    def send_y(self) -> None:
        data = self._meas.encode({"Y": self.output(), "AliveCounter": self.alive})
        if self.stuck_counter_after is None or self.k < self.stuck_counter_after:
            self.alive = (self.alive + 1) % ALIVE_MODULO
        if self.latency_s > 0.0:
            time.sleep(self.latency_s)
        if self.drop_rate > 0.0 and self.rng.random() < self.drop_rate:
            return
        self.bus.send(self.can.Message(arbitration_id=self._meas.frame_id, data=data,
                                       is_fd=True, is_extended_id=False))

    def step(self, u: float) -> None:
        advance(self.plant, self.state, u)
        self.k += 1

    def run_realtime(self, period: float, n_steps: int, stop=lambda: False):
        """Free-running at its own period: each step takes the newest u received (u_init
        until the first), steps the plant and sends y. Returns the loop's Timing."""
        from .realtime import run_fixed_period

        u = {"value": float(self.state.ring[self.state.head[0]])}
        s = self.state  # load the kernels before the clock runs
        advance(self.plant, PlantState(s.x.copy(), s.ring.copy(), s.head.copy()), u["value"])

        def tick(_k):
            while True:
                msg = self.bus.recv(0.0)
                if msg is None:
                    break
                if msg.arbitration_id == self._out.frame_id:
                    u["value"] = float(self._out.decode(msg.data)["U"])
            self.step(u["value"])
            self.send_y()

        return run_fixed_period(tick, period, n_steps, stop=stop)

    def run_lockstep(self, max_steps: int, timeout_s: float = 2.0) -> int:
        """Serve until max_steps plant steps, the controller's TunerStatus frame (the test
        has ended), the stop fault, or no u frame for timeout_s. Returns the steps made."""
        self.send_y()
        while self.k < max_steps:
            if self.stop_after is not None and self.k >= self.stop_after:
                break
            msg = self.bus.recv(timeout_s)
            if msg is None or msg.arbitration_id == self._status.frame_id:
                break
            if msg.arbitration_id != self._out.frame_id:
                continue
            u = float(self._out.decode(msg.data)["U"])
            self.step(u)
            self.send_y()
        return self.k
