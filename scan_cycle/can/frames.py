"""The DBC's frames, end-to-end protected, and the checks every received frame passes.

CAN has no authentication, so each frame carries AUTOSAR E2E profile 5 protection, declared
as signals in ``configs/autotuner.dbc``: a CRC-16 (bytes 0-1) over the rest of the frame and
the frame's data id (the DBC attribute ``E2EDataId``), and an 8-bit counter (byte 2). The CRC
is computed and checked with cantools' helpers. A received frame is used only when it is a
standard-id data frame of the DBC, of the DBC's length, with a good CRC and, for a frame
sent every step, a counter that moved on by 1 to MAX_DELTA_COUNTER; anything else is dropped
and counted, never fatal.
"""

from dataclasses import dataclass
from pathlib import Path

DBC_PATH = Path(__file__).resolve().parents[2] / "configs" / "autotuner.dbc"
ALIVE_MODULO = 256
MAX_DELTA_COUNTER = 15
"""Largest counter step still used (up to 14 frames lost in a row); a larger step, or a
backwards one, is a wrong sequence: that frame is dropped and the next counts from it."""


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
    """What one side saw on the bus (frames), and the bus fault that ended its run."""

    received: int = 0
    unknown_id: int = 0  # not a frame of the DBC (other ids, extended ids, remote frames)
    bad_frame: int = 0  # a frame of the DBC of the wrong length, or that does not decode
    bad_crc: int = 0
    alive_repeated: int = 0  # the counter did not move: dropped (not a fresh value)
    alive_skipped: int = 0  # the counter moved by 2..MAX_DELTA_COUNTER: frames lost, used
    alive_wrong: int = 0  # a wrong sequence (a larger or backwards step): dropped
    stale_scans: int = 0  # controller: scans without a fresh measurement
    sent: int = 0
    fault: str | None = None  # the bus error that ended the run (io_fault)


class ProtectedFrame:
    """One DBC message with its E2E data id: encodes with counter and CRC, checks the CRC."""

    def __init__(self, message):
        from cantools.autosar import apply_profile5_crc, check_profile5_crc

        self.message = message
        self.name = message.name
        self.frame_id = message.frame_id
        self.length = message.length
        self.data_id = int(message.dbc.attributes["E2EDataId"].value)
        self._apply, self._check = apply_profile5_crc, check_profile5_crc

    def encode(self, signals: dict, counter: int) -> bytes:
        """The payload of signals (all but CRC and AliveCounter) with counter and CRC."""
        data = self.message.encode({**signals, "CRC": 0, "AliveCounter": counter})
        return bytes(self._apply(data, self.data_id))

    def crc_ok(self, data: bytes) -> bool:
        return bool(self._check(data, self.data_id))


def protected_frames(db) -> dict[str, ProtectedFrame]:
    """The DBC's frames by name."""
    return {m.name: ProtectedFrame(m) for m in db.messages}


class FrameChecker:
    """The receive checks of one side: which frames it takes, which of them are counted
    sequences. ``check(msg)`` gives (name, signals) of a frame that passed, else None."""

    def __init__(self, frames: dict[str, ProtectedFrame], accept: tuple[str, ...],
                 sequenced: tuple[str, ...], counters: BusCounters):
        self._by_id = {f.frame_id: f for f in frames.values()}
        self._accept = accept
        self._sequenced = sequenced
        self._last: dict[str, int] = {}
        self.counters = counters

    def check(self, msg):
        c = self.counters
        c.received += 1
        frame = None
        if not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame):
            frame = self._by_id.get(msg.arbitration_id)
        if frame is None:
            c.unknown_id += 1
            return None
        if frame.name not in self._accept:  # the other side's frame (own id): not ours
            return None
        data = bytes(msg.data)
        if len(data) != frame.length:
            c.bad_frame += 1
            return None
        if not frame.crc_ok(data):
            c.bad_crc += 1
            return None
        try:
            signals = frame.message.decode(data)
        except Exception:  # noqa: BLE001 - any decode failure is a bad frame
            c.bad_frame += 1
            return None
        if frame.name in self._sequenced and not self._in_sequence(frame.name,
                                                                   int(signals["AliveCounter"])):
            return None
        return frame.name, signals

    def _in_sequence(self, name: str, counter: int) -> bool:
        last = self._last.get(name)
        self._last[name] = counter
        if last is None:
            return True
        step = (counter - last) % ALIVE_MODULO
        if step == 0:
            self.counters.alive_repeated += 1
            return False
        if step > MAX_DELTA_COUNTER:
            self.counters.alive_wrong += 1
            return False
        if step > 1:
            self.counters.alive_skipped += 1
        return True
