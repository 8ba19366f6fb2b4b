"""Plant emulator on a CAN bus: steps the configured plant, reads u frames, sends y frames.

Lockstep clock: one plant step per received ControllerOutput frame (deterministic, fast, for
tests); the emulator compiles its kernels, sends y[0] and then y[k+1] after each u[k], until
the controller's TunerStatus frame. Start the controller first: y[0] goes to whoever is on
the bus. Real-time clock: free running at its own period on the newest u received. Received
frames pass the E2E checks of scan_cycle.can.frames (a frame that fails is dropped and
counted); a bus error ends the run with ``counters.fault`` set. Faults: those of
scan_cycle.emulated_plant (noise, a frame drop rate, extra latency before each y frame, a
frozen output, a stop) and a stuck alive counter.
"""

import time

from plant_sim.model import DiscretePlant
from scan_cycle.can.frames import (
    ALIVE_MODULO,
    BusCounters,
    FrameChecker,
    load_dbc,
    protected_frames,
    require_can,
)
from scan_cycle.emulated_plant import EmulatedPlant
from scan_cycle.stepped import ProcessFault


class PlantEmulator:
    def __init__(self, bus, plant: DiscretePlant, u_init: float, noise=None, db=None,
                 drop_rate: float = 0.0, freeze_after: int | None = None,
                 stop_after: int | None = None, latency_s: float = 0.0,
                 stuck_counter_after: int | None = None, seed: int = 0):
        self.can, _ = require_can()
        self.bus = bus
        self.sim = EmulatedPlant(plant, u_init, noise, drop_rate, freeze_after, stop_after,
                                 latency_s, seed)
        frames = protected_frames(db or load_dbc())
        self._meas = frames["PlantMeasurement"]
        self.counters = BusCounters()
        self._rx = FrameChecker(frames, ("ControllerOutput", "TunerStatus"),
                                ("ControllerOutput",), self.counters)
        self.stuck_counter_after = stuck_counter_after
        self.alive = 0
        self.ended = None  # why run_lockstep stopped: status, timeout, stop, max_steps, fault

    @property
    def k(self) -> int:
        """Plant steps made."""
        return self.sim.k

    def send_y(self) -> None:
        data = self._meas.encode({"Y": self.sim.output()}, self.alive)
        if self.stuck_counter_after is None or self.k < self.stuck_counter_after:
            self.alive = (self.alive + 1) % ALIVE_MODULO
        if self.sim.latency_s > 0.0:
            time.sleep(self.sim.latency_s)
        if self.sim.dropped():
            return
        msg = self.can.Message(arbitration_id=self._meas.frame_id, data=data, is_fd=True,
                               is_extended_id=False)
        try:
            self.bus.send(msg)
        except (self.can.CanError, OSError) as exc:
            raise self._fault("send", exc) from None
        self.counters.sent += 1

    def _recv(self, timeout: float):
        try:
            return self.bus.recv(timeout)
        except (self.can.CanError, OSError) as exc:
            raise self._fault("receive", exc) from None

    def _fault(self, what: str, exc: Exception) -> ProcessFault:
        text = " ".join(str(exc).split()) or type(exc).__name__
        self.counters.fault = self.counters.fault or f"the bus failed to {what} a frame ({text})"
        return ProcessFault(self.counters.fault)

    def next_frame(self, timeout_s: float):
        """(name, signals) of the next controller frame that passes the checks, within one
        deadline of timeout_s [s] however many others arrive; None at the deadline."""
        deadline = time.monotonic() + timeout_s
        while True:
            msg = self._recv(max(0.0, deadline - time.monotonic()))
            if msg is None:
                return None
            got = self._rx.check(msg)
            if got is not None:
                return got
            if time.monotonic() >= deadline:
                return None

    def run_realtime(self, period: float, n_steps: int, stop=lambda: False):
        """Free-running at its own period: each step takes the newest u received (u_init
        until the first), steps the plant and sends y. Returns the loop's Timing; a bus error
        ends the run (counters.fault)."""
        from scan_cycle.realtime import run_fixed_period

        u = {"value": self.sim.u_last}
        self.sim.warm_up()  # before the clock runs

        def tick(_k):
            try:
                while (msg := self._recv(0.0)) is not None:
                    got = self._rx.check(msg)
                    if got is not None and got[0] == "ControllerOutput":
                        u["value"] = float(got[1]["U"])
                self.sim.step(u["value"])
                self.send_y()
            except ProcessFault:
                pass  # counters.fault ends the loop

        return run_fixed_period(tick, period, n_steps,
                                stop=lambda: stop() or self.counters.fault is not None)

    def run_lockstep(self, max_steps: int, timeout_s: float = 2.0) -> int:
        """Serve until max_steps plant steps, the controller's TunerStatus frame (the test
        has ended), the stop fault, a bus error, or no controller frame for timeout_s [s].
        Returns the steps made; ``ended`` says why it stopped."""
        self.sim.warm_up()
        self.ended = "max_steps"
        try:
            self.send_y()
            while self.k < max_steps:
                if self.sim.stopped:
                    self.ended = "stop"
                    break
                got = self.next_frame(timeout_s)
                if got is None:
                    self.ended = "timeout"
                    break
                name, signals = got
                if name == "TunerStatus":
                    self.ended = "status"
                    break
                self.sim.step(float(signals["U"]))
                self.send_y()
        except ProcessFault:
            self.ended = "fault"
        return self.k
