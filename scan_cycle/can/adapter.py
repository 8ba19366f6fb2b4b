"""CAN adapter: the block's process I/O over a python-can bus, frames from a DBC (cantools).

The adapter takes an already built ``can.Bus`` (``interface="virtual"`` in tests,
``socketcan``/``vcan0`` or any python-can interface in use). Frames and their scaling live in
``configs/autotuner.dbc``: ControllerOutput (u, block state), PlantMeasurement (y),
TunerStatus (the identified model), each with an E2E counter and CRC (scan_cycle.can.frames).
No bytes are packed by hand.

Counting, as a PLC bus coupler would: frames of other ids, or whose length, CRC or counter
does not check, are dropped and counted (scan_cycle.can.frames). A scan without a fresh
measurement is reported to the block as not fresh (``pv_fresh``), which bridges it and, too
many in a row during a test, raises the stale-input fault. A bus error raises ProcessFault
(the stepped loop ends the test with io_fault) and is kept in ``counters.fault``.
"""

import time

from scan_cycle.can.frames import (  # noqa: F401 - DBC_PATH, load_dbc, require_can: the adapter's API
    ALIVE_MODULO,
    DBC_PATH,
    BusCounters,
    FrameChecker,
    load_dbc,
    protected_frames,
    require_can,
)
from scan_cycle.stepped import ProcessFault

FIRST_FRAME_S = 120.0  # lockstep: how long the controller waits for the plant's first frame


class CanProcessIO:
    """ProcessIO over CAN. ``wait_for_plant`` waits once for the plant's first measurement.
    In lockstep mode ``read`` then waits for the next PlantMeasurement until its deadline,
    ``timeout_s`` after the read began, however many other frames arrive; in real-time mode
    it takes the newest one received since the last scan without waiting (reading for at
    most ``timeout_s``). ``write`` sends ControllerOutput with the block's state. Frames
    received and sent also go to ``listener`` (a python-can logger), if given."""

    def __init__(self, bus, db=None, lockstep: bool = True, timeout_s: float = 0.5,
                 listener=None):
        self.can, _ = require_can()
        self.bus = bus
        self.db = db or load_dbc()
        frames = protected_frames(self.db)
        self.lockstep = lockstep
        self.timeout_s = timeout_s
        self.listener = listener
        self.counters = BusCounters()
        self.block = None  # FunctionBlock whose state goes into the output frame
        self._out = frames["ControllerOutput"]
        self._status = frames["TunerStatus"]
        self._rx = FrameChecker(frames, ("PlantMeasurement",), ("PlantMeasurement",),
                                self.counters)
        self._alive_out = 0
        self._pending = False  # a fresh measurement that wait_for_plant took, for read
        self._y = float("nan")

    def _recv(self, timeout: float):
        """The next frame within timeout [s] (None), logged; a bus error is a ProcessFault."""
        try:
            msg = self.bus.recv(timeout)
        except (self.can.CanError, OSError) as exc:
            raise self._fault("receive", exc) from None
        if msg is not None and self.listener is not None:
            self.listener.on_message_received(msg)
        return msg

    def _accept(self, msg) -> bool:
        """Check a frame; True for a PlantMeasurement that passed (updates y)."""
        got = self._rx.check(msg)
        if got is None:
            return False
        self._y = float(got[1]["Y"])
        return True

    def wait_for_plant(self, wait_s: float) -> bool:
        """Wait up to wait_s [s] in all for the plant's first measurement (the first scan
        reads it); False if none came."""
        deadline = time.monotonic() + wait_s
        while not self._pending:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            msg = self._recv(left)
            self._pending = msg is not None and self._accept(msg)
        return True

    def read(self) -> tuple[float, bool]:
        """(y, fresh): the newest measurement. Lockstep waits for one until the scan's
        deadline, then takes any that queued up behind it (until the deadline), so a late
        frame cannot put the two sides out of step for good."""
        deadline = time.monotonic() + self.timeout_s
        fresh, self._pending = self._pending, False
        while self.lockstep and not fresh:
            msg = self._recv(max(0.0, deadline - time.monotonic()))
            if msg is None:
                break
            fresh = self._accept(msg)
        while time.monotonic() < deadline:
            msg = self._recv(0.0)
            if msg is None:
                break
            fresh = self._accept(msg) or fresh
        if not fresh:
            self.counters.stale_scans += 1
        return self._y, fresh

    def write(self, cv: float) -> None:
        st = self.block.state[0] if self.block is not None else None
        data = self._out.encode({
            "U": float(cv),
            "Mode": int(st["mode"]) if st is not None else 0,
            "Phase": int(st["phase"]) if st is not None else 0,
            "ErrorId": int(st["error_id"]) if st is not None else 0,
            "Busy": int(st["busy"]) if st is not None else 0,
            "Done": int(st["done"]) if st is not None else 0,
        }, self._alive_out)
        self._alive_out = (self._alive_out + 1) % ALIVE_MODULO
        self._send(self._out.frame_id, data)

    def send_status(self, result) -> None:
        """The identified model once the test has ended (NaN where not identified)."""
        m = result.model
        nan = float("nan")
        data = self._status.encode({
            "K": m.K if m and m.K is not None else nan,
            "Theta": m.theta if m and m.theta is not None else nan,
            "T1": m.T1 if m and m.T1 is not None else nan,
            "T2": m.T2 if m and m.T2 is not None else nan,
            "Phase": 0,
            "ErrorId": result.error["code"] if result.error else 0,
            "Done": 1 if result.status == "done" else 0,
        }, 0)
        self._send(self._status.frame_id, data)

    def _send(self, frame_id: int, data: bytes) -> None:
        msg = self.can.Message(arbitration_id=frame_id, data=data, is_fd=True,
                               is_extended_id=False, is_rx=False)
        try:
            self.bus.send(msg)
        except (self.can.CanError, OSError) as exc:
            raise self._fault("send", exc) from None
        msg.timestamp = time.time()  # when it went out (python-can stamps received frames)
        self.counters.sent += 1
        if self.listener is not None:
            self.listener.on_message_received(msg)

    def _fault(self, what: str, exc: Exception) -> ProcessFault:
        """The ProcessFault of a failed bus call; the first one is kept in the counters."""
        text = " ".join(str(exc).split()) or type(exc).__name__
        if self.counters.fault is None:
            self.counters.fault = f"io_fault: the bus failed to {what} a frame ({text})"
        return ProcessFault(self.counters.fault)
