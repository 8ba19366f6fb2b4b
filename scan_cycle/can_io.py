"""CAN adapter: the block's process I/O over a python-can bus, frames from a DBC (cantools).

The adapter takes an already built ``can.Bus`` (``interface="virtual"`` in tests,
``socketcan``/``vcan0`` or any python-can interface in use). Frames and their scaling live in
``configs/autotuner.dbc``: ControllerOutput (u, alive counter, block state), PlantMeasurement
(y, alive counter), TunerStatus (the identified model). No bytes are packed by hand.

Counting, as a PLC bus coupler would: frames with unknown ids or that do not decode are
ignored and counted; a skipped alive counter is counted; a repeated one is counted and the
frame is not fresh. A scan without a fresh measurement is reported to the block as not fresh
(``pv_fresh``), which holds the output and, too many in a row during a test, raises the
stale-input fault.
"""

from dataclasses import dataclass
from pathlib import Path

DBC_PATH = Path(__file__).resolve().parents[1] / "configs" / "autotuner.dbc"
ALIVE_MODULO = 256
FIRST_FRAME_S = 60.0  # lockstep: how long the first scan waits for the plant to come up


class CanUnavailable(RuntimeError):
    """python-can or cantools is not installed."""


def require_can():
    """Import python-can and cantools, or raise CanUnavailable naming the extra."""
    try:
        import can
        import cantools
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise CanUnavailable(
            f"the CAN path needs the 'can' extra: pip install 'relay-autotuner[can]' ({exc})"
        ) from None
    return can, cantools


def load_dbc(path: str | Path = DBC_PATH):
    _, cantools = require_can()
    return cantools.database.load_file(str(path))


@dataclass
class BusCounters:
    """What the adapter saw on the bus."""

    received: int = 0
    unknown_id: int = 0
    bad_frame: int = 0
    alive_repeated: int = 0
    alive_skipped: int = 0
    stale_scans: int = 0
    sent: int = 0


class CanProcessIO:
    """ProcessIO over CAN. In lockstep mode ``read`` waits (up to ``timeout_s``) for the next
    PlantMeasurement; in real-time mode it takes the newest one received since the last scan
    without waiting. ``write`` sends ControllerOutput with the block's state."""

    def __init__(self, bus, db=None, lockstep: bool = True, timeout_s: float = 0.5):
        self.can, _ = require_can()
        self.bus = bus
        self.db = db or load_dbc()
        self.lockstep = lockstep
        self.timeout_s = timeout_s
        self.counters = BusCounters()
        self.block = None  # FunctionBlock whose state goes into the output frame
        self._meas = self.db.get_message_by_name("PlantMeasurement")
        self._out = self.db.get_message_by_name("ControllerOutput")
        self._status = self.db.get_message_by_name("TunerStatus")
        self._last_alive = None
        self._alive_out = 0
        self._y = float("nan")

    def _accept(self, msg) -> bool:
        """Decode a frame; True for a valid PlantMeasurement (updates y)."""
        self.counters.received += 1
        if msg.arbitration_id != self._meas.frame_id:
            if msg.arbitration_id not in (self._out.frame_id, self._status.frame_id):
                self.counters.unknown_id += 1
            return False
        if len(msg.data) != self._meas.length:
            self.counters.bad_frame += 1
            return False
        try:
            sig = self._meas.decode(msg.data)
        except Exception:  # noqa: BLE001 - any decode failure is a bad frame
            self.counters.bad_frame += 1
            return False
        alive = int(sig["AliveCounter"])
        if self._last_alive is not None:
            step = (alive - self._last_alive) % ALIVE_MODULO
            if step == 0:  # the sender did not update: not a fresh measurement
                self.counters.alive_repeated += 1
                return False
            if step > 1:
                self.counters.alive_skipped += 1
        self._last_alive = alive
        self._y = float(sig["Y"])
        return True

    def read(self) -> tuple[float, bool]:
        """(y, fresh): the newest measurement. Lockstep waits for one (the first scan up to
        FIRST_FRAME_S), then takes any that queued up behind it, so a late frame cannot put
        the two sides out of step for good."""
        fresh = False
        if self.lockstep:
            wait = self.timeout_s if self._last_alive is not None else max(self.timeout_s,
                                                                           FIRST_FRAME_S)
            while not fresh:
                msg = self.bus.recv(wait)
                if msg is None:
                    break
                fresh = self._accept(msg)
        while True:
            msg = self.bus.recv(0.0)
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
            "AliveCounter": self._alive_out,
            "Mode": int(st["mode"]) if st is not None else 0,
            "Phase": int(st["phase"]) if st is not None else 0,
            "ErrorId": int(st["error_id"]) if st is not None else 0,
            "Busy": int(st["busy"]) if st is not None else 0,
            "Done": int(st["done"]) if st is not None else 0,
        })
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
        })
        self._send(self._status.frame_id, data)

    def _send(self, frame_id: int, data: bytes) -> None:
        self.bus.send(self.can.Message(arbitration_id=frame_id, data=data, is_fd=True,
                                       is_extended_id=False))
        self.counters.sent += 1
