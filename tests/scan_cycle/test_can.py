"""The CAN path in-process over python-can's virtual interface: the plant emulator in a
thread, the block through the CAN adapter, frames from configs/autotuner.dbc."""

import contextlib
import functools
import json
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

can = pytest.importorskip("can")

from autotuner.enums import ErrorId, Phase  # noqa: E402
from plant_sim.model import discretize  # noqa: E402
from scan_cycle import emulated_plant as emulator_module  # noqa: E402
from scan_cycle.can.adapter import CanProcessIO, load_dbc  # noqa: E402
from scan_cycle.can.cli import warm_up  # noqa: E402
from scan_cycle.can.emulator import PlantEmulator  # noqa: E402
from scan_cycle.can.frames import (  # noqa: E402
    MAX_DELTA_COUNTER,
    BusCounters,
    FrameChecker,
    protected_frames,
)
from scan_cycle.config import load_config  # noqa: E402
from scan_cycle.experiment import run_experiment  # noqa: E402

pytestmark = [pytest.mark.can, pytest.mark.slow]

# Plant 1 at a 0.2 s scan (5,500 scans, not 104,000): the bus carries each scan alike at
# any sample time, so every whole autotune here runs on it.
SLOW_SCAN = Path(__file__).resolve().parents[2] / "configs" / "plant1_slow_scan.toml"
FRAMES = protected_frames(load_dbc())
U_ID, Y_ID, STATUS_ID = (FRAMES[n].frame_id for n in
                         ("ControllerOutput", "PlantMeasurement", "TunerStatus"))


@functools.cache
def relay_scan(path=SLOW_SCAN):
    """The scan in the middle of the relay cycles of the config's test (lockstep over the
    bus runs the simulation's scans)."""
    phase = run_experiment(load_config(path), quality=False).trace.phase
    scans = np.flatnonzero(phase == Phase.RELAY1)
    return int(scans[len(scans) // 2])


def bus(channel):
    return can.Bus(interface="virtual", channel=channel, fd=True)


class FailingBus:
    """A bus whose recv or send raises (as a python-can interface does when the link goes
    down) from the n-th call on."""

    def __init__(self, inner, recv_after=None, send_after=None, exc=None):
        self.inner = inner
        self.recv_after, self.send_after = recv_after, send_after
        self.exc = exc or can.CanOperationError("Network is down [Error Code 100]")
        self.recvs = self.sends = 0

    def recv(self, timeout=None):
        self.recvs += 1
        if self.recv_after is not None and self.recvs > self.recv_after:
            raise self.exc
        return self.inner.recv(timeout)

    def send(self, msg, timeout=None):
        self.sends += 1
        if self.send_after is not None and self.sends > self.send_after:
            raise self.exc
        return self.inner.send(msg, timeout)

    def shutdown(self):
        self.inner.shutdown()


def over_the_bus(cfg, inject=None, timeout_s=1.0, wrap=lambda b: b, delay_s=0.0, spy=False,
                 **faults):
    """A whole lockstep autotune over a fresh virtual channel; returns (result, adapter,
    emulator, the frames a third node saw with spy). The emulator starts after delay_s."""
    warm_up(cfg)  # a cold numba cache must not look like a silent bus
    channel = f"autotune-{uuid.uuid4()}"
    plant_bus, ctrl_bus = bus(channel), bus(channel)
    spy = bus(channel) if spy else None
    emulator = PlantEmulator(plant_bus, discretize(cfg.plant, cfg.scan.sample_time),
                             cfg.process.operating_point, **faults)
    max_steps = int(round(cfg.scan.max_duration / cfg.scan.sample_time))

    def serve():
        time.sleep(delay_s)
        emulator.run_lockstep(max_steps, 20.0)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    intruder = bus(channel) if inject else None
    stop_inject = inject(intruder) if inject else None  # a third node: both sides see it
    io = CanProcessIO(wrap(ctrl_bus), lockstep=True, timeout_s=timeout_s)
    try:
        assert io.wait_for_plant(60.0)
        x = run_experiment(cfg, process=io, quality=False)
        try:
            io.send_status(x.result)  # the emulator stops on it (else it waits out its timeout)
        except Exception:  # noqa: BLE001 - a failing bus: counted in io.counters.fault
            pass
    finally:
        thread.join(5.0 if io.counters.fault is None else 0.1)  # after a fault it times out
        if stop_inject is not None:
            stop_inject()
        for b in (plant_bus, ctrl_bus, intruder):
            if b is not None:
                b.shutdown()
    seen = []
    if spy is not None:
        while (msg := spy.recv(0.0)) is not None:
            seen.append(msg)
        spy.shutdown()
    return x, io, emulator, seen


def decoded(frames, frame_id):
    return [FRAMES_BY_ID[frame_id].message.decode(bytes(m.data)) for m in frames
            if m.arbitration_id == frame_id and len(m.data) == FRAMES_BY_ID[frame_id].length
            and FRAMES_BY_ID[frame_id].crc_ok(bytes(m.data))]


FRAMES_BY_ID = {f.frame_id: f for f in FRAMES.values()}


@pytest.fixture(scope="module")
def slow_scan_reference():
    return run_experiment(load_config(SLOW_SCAN), quality=False)


def test_dbc_carries_exact_doubles():
    db = load_dbc()
    meas = db.get_message_by_name("PlantMeasurement")
    value = 100.12345678901234
    data = meas.encode({"Y": value, "AliveCounter": 3, "CRC": 0})
    assert meas.is_fd and meas.decode(data)["Y"] == value


def test_frames_carry_an_e2e_counter_and_crc_with_a_data_id_each():
    from cantools.autosar import check_profile5_crc

    ids = {f.data_id for f in FRAMES.values()}
    assert len(ids) == 3 and 0 not in ids
    meas = FRAMES["PlantMeasurement"]
    data = meas.encode({"Y": 1.5}, counter=7)
    assert check_profile5_crc(data, meas.data_id) and meas.crc_ok(data)
    assert meas.message.decode(data)["AliveCounter"] == 7
    for i in range(2, len(data)):  # the CRC covers the counter and the payload
        corrupt = bytearray(data)
        corrupt[i] ^= 0x10
        assert not meas.crc_ok(bytes(corrupt)), i
    other = FRAMES["ControllerOutput"]
    assert not other.crc_ok(data)  # the same bytes on another frame's data id do not check


def test_frame_checker_drops_bad_length_crc_and_counter_and_counts_them():
    counters = BusCounters()
    rx = FrameChecker(FRAMES, ("PlantMeasurement",), ("PlantMeasurement",), counters)
    meas = FRAMES["PlantMeasurement"]

    def frame(data, frame_id=Y_ID, extended=False):
        return can.Message(arbitration_id=frame_id, data=data, is_fd=True,
                           is_extended_id=extended)

    assert rx.check(frame(meas.encode({"Y": 1.0}, 10)))[1]["Y"] == 1.0
    assert rx.check(frame(b"\xde\xad\xbe\xef")) is None  # short
    assert rx.check(frame(bytes(16))) is None  # right length, CRC zero
    assert rx.check(frame(meas.encode({"Y": 2.0}, 11), extended=True)) is None
    assert rx.check(frame(meas.encode({"Y": 2.0}, 10))) is None  # repeated counter
    assert rx.check(frame(meas.encode({"Y": 3.0}, 13)))[1]["Y"] == 3.0  # two lost: used
    assert rx.check(frame(meas.encode({"Y": 4.0}, 12))) is None  # backwards: wrong sequence
    assert rx.check(frame(meas.encode({"Y": 5.0}, 13)))[1]["Y"] == 5.0  # counts from it
    far = (13 + MAX_DELTA_COUNTER + 1) % 256
    assert rx.check(frame(meas.encode({"Y": 6.0}, far))) is None
    u = {"U": 1.0, "Mode": 1, "Phase": 0, "ErrorId": 0, "Busy": 0, "Done": 0}
    assert rx.check(frame(FRAMES["ControllerOutput"].encode(u, 0), U_ID)) is None  # not ours
    assert (counters.bad_frame, counters.bad_crc, counters.unknown_id) == (1, 1, 1)
    assert (counters.alive_repeated, counters.alive_skipped, counters.alive_wrong) == (1, 1, 2)
    assert counters.received == 10


def test_lockstep_over_the_virtual_bus_reproduces_the_simulation(slow_scan_reference):
    x, io, _, _ = over_the_bus(load_config(SLOW_SCAN))
    assert x.result.status == "done"
    ref, got = slow_scan_reference.result.model, x.result.model
    for key in ("K", "theta", "T1", "T2", "a", "b"):
        assert getattr(got, key) == pytest.approx(getattr(ref, key), rel=1e-9, abs=0.0), key
    assert io.counters.stale_scans == 0 and io.counters.alive_skipped == 0
    np.testing.assert_array_equal(x.trace.cv, slow_scan_reference.trace.cv)


def test_unknown_ids_and_bad_frames_are_ignored_and_counted(slow_scan_reference):
    def inject(b):
        b.send(can.Message(arbitration_id=0x7FF, data=b"\x01\x02", is_fd=True,
                           is_extended_id=False))
        b.send(can.Message(arbitration_id=Y_ID, data=b"\x00" * 8, is_fd=True,
                           is_extended_id=False))

    x, io, _, _ = over_the_bus(load_config(SLOW_SCAN), inject=inject)
    assert io.counters.unknown_id == 1 and io.counters.bad_frame == 1
    assert x.result.model.T1 == pytest.approx(slow_scan_reference.result.model.T1, rel=1e-9)


def test_junk_on_the_block_ids_is_dropped_on_both_sides(slow_scan_reference):
    """Short, garbage and extended-id frames on the u, y and status ids, and random traffic,
    all through the test: the lockstep still reproduces the simulation and nothing stops."""
    rng = np.random.default_rng(5)
    stop = threading.Event()
    y = FRAMES["PlantMeasurement"]

    def junk(b):
        b.send(can.Message(arbitration_id=U_ID, data=b"\xde\xad\xbe\xef", is_fd=False,
                           is_extended_id=False))
        while not stop.is_set():
            for frame_id, n in ((U_ID, 16), (Y_ID, 16), (STATUS_ID, 48), (STATUS_ID, 4),
                                (int(rng.integers(0, 0x800)), int(rng.integers(0, 9)))):
                data = bytearray(rng.bytes(n))
                if frame_id in FRAMES_BY_ID and FRAMES_BY_ID[frame_id].crc_ok(bytes(data)):
                    data[0] ^= 1  # one random frame in 65,536 checks: that one would be used
                b.send(can.Message(arbitration_id=frame_id, data=data, is_fd=n > 8,
                                   is_extended_id=False))
            b.send(can.Message(arbitration_id=Y_ID, data=y.encode({"Y": 1e6}, 0),
                               is_fd=True, is_extended_id=True))
            time.sleep(0.002)

    def inject(b):
        thread = threading.Thread(target=junk, args=(b,), daemon=True)
        thread.start()
        return lambda: (stop.set(), thread.join(5.0))

    x, io, emulator, _ = over_the_bus(load_config(SLOW_SCAN), inject=inject)
    assert x.result.status == "done"
    ref = slow_scan_reference.result.model
    for key in ("K", "theta", "T1", "T2"):
        assert getattr(x.result.model, key) == pytest.approx(getattr(ref, key), rel=1e-9), key
    c, e = io.counters, emulator.counters
    assert c.stale_scans == 0 and c.alive_skipped == c.alive_repeated == c.alive_wrong == 0
    # junk all through the test (a junk round every 2 ms of a test of 1,273 lockstep scans)
    assert c.bad_crc > 25 and c.unknown_id > 25
    assert e.bad_crc > 25 and e.bad_frame > 25 and e.unknown_id > 25
    assert emulator.ended == "status" and emulator.k == len(x.trace)


def test_an_extended_id_frame_is_not_a_measurement():
    channel = f"ext-{uuid.uuid4()}"
    sender, ctrl = bus(channel), bus(channel)
    try:
        io = CanProcessIO(ctrl)
        data = FRAMES["PlantMeasurement"].encode({"Y": 3.0}, 0)
        sender.send(can.Message(arbitration_id=Y_ID, data=data, is_fd=True,
                                is_extended_id=True))
        assert not io.wait_for_plant(0.3)
        assert io.counters.unknown_id == 1
    finally:
        sender.shutdown()
        ctrl.shutdown()


def test_lockstep_read_has_one_deadline_however_busy_the_bus():
    channel = f"busy-{uuid.uuid4()}"
    sender, ctrl = bus(channel), bus(channel)
    stop = threading.Event()

    def flood():  # for 3 s at most: a wait restarted by each frame would last as long
        end = time.monotonic() + 3.0
        while not stop.is_set() and time.monotonic() < end:
            sender.send(can.Message(arbitration_id=0x123, data=b"\x00", is_fd=False,
                                    is_extended_id=False))
            time.sleep(0.001)

    thread = threading.Thread(target=flood, daemon=True)
    thread.start()
    try:
        io = CanProcessIO(ctrl, lockstep=True, timeout_s=0.2)
        t0 = time.monotonic()
        assert io.read()[1] is False
        assert time.monotonic() - t0 < 1.0  # not restarted by each of the frames
        assert io.counters.unknown_id > 20
        t0 = time.monotonic()
        assert not io.wait_for_plant(0.5)
        assert time.monotonic() - t0 < 1.5
    finally:
        stop.set()
        thread.join(5.0)
        sender.shutdown()
        ctrl.shutdown()


def test_the_controller_waits_for_a_slow_plant_before_scan_0(slow_scan_reference):
    """The plant comes up long after the per-scan timeout: the first scan waits for it."""
    x, io, _, _ = over_the_bus(load_config(SLOW_SCAN), timeout_s=0.2, delay_s=1.5)
    assert io.counters.stale_scans == 0
    assert x.result.model.T1 == pytest.approx(slow_scan_reference.result.model.T1, rel=1e-9)


def test_the_emulator_compiles_before_it_sends_y0(monkeypatch, slow_scan_reference):
    """A plant kernel slow on its first call (a cold compile) delays y[0], not y[1]."""
    real = emulator_module.advance
    first = [True]

    def cold_advance(*args):
        if first[0]:
            first[0] = False
            time.sleep(1.0)
        return real(*args)

    monkeypatch.setattr(emulator_module, "advance", cold_advance)
    x, io, _, _ = over_the_bus(load_config(SLOW_SCAN), timeout_s=0.3)
    assert io.counters.stale_scans == 0
    assert x.result.model.T1 == pytest.approx(slow_scan_reference.result.model.T1, rel=1e-9)


def test_emulator_stop_is_a_stale_input_fault_with_u0_restored():
    cfg = load_config(SLOW_SCAN)
    x, io, _, _ = over_the_bus(cfg, timeout_s=0.05, stop_after=relay_scan())
    r = x.result
    assert r.status == "error" and r.error["code"] == ErrorId.STALE_INPUT
    assert x.trace.cv[-1] == pytest.approx(cfg.process.operating_point, abs=1e-9)
    assert io.counters.stale_scans > cfg.tuner.stale_scans


@pytest.mark.parametrize("side", ["recv", "send"])
def test_a_bus_error_ends_the_test_through_the_block_with_io_fault(side):
    cfg = load_config(SLOW_SCAN)
    u0 = cfg.process.operating_point
    scan = relay_scan()  # in the relay cycles (two receive calls a scan)
    after = {"recv_after": 2 * scan} if side == "recv" else {"send_after": scan}
    x, io, emulator, seen = over_the_bus(cfg, wrap=lambda b: FailingBus(b, **after), spy=True)
    r = x.result
    assert r.status == "error" and r.error["name"] == "io_fault"
    assert len(x.trace) == scan + 1 and x.trace.cv[-1] == pytest.approx(u0, abs=1e-12)
    assert x.trace.phase[-1] == 0 and not np.isnan(x.trace.cv).any()
    assert f"failed to {side}" in io.counters.fault.replace("receive", "recv")
    assert "Network is down" in io.counters.fault
    u = decoded(seen, U_ID)
    assert u[-2]["Busy"] == 1 and u[-2]["U"] != pytest.approx(u0, abs=1e-12)  # the relay ran
    if side == "recv":  # the bus still takes frames: u0 goes out last, then the status
        assert u[-1]["U"] == pytest.approx(u0, abs=1e-12)
        assert (u[-1]["Busy"], u[-1]["ErrorId"]) == (0, ErrorId.IO_FAULT)
        (status,) = decoded(seen, STATUS_ID)
        assert status["ErrorId"] == ErrorId.IO_FAULT and status["Done"] == 0
        assert emulator.ended == "status"
    else:
        assert decoded(seen, STATUS_ID) == []


def test_an_emulator_bus_error_ends_its_run_with_a_fault():
    cfg = load_config(SLOW_SCAN)
    channel = f"emu-fault-{uuid.uuid4()}"
    plant_bus = FailingBus(bus(channel), recv_after=0, exc=OSError(100, "Network is down"))
    try:
        emulator = PlantEmulator(plant_bus, discretize(cfg.plant, cfg.scan.sample_time), 50.0)
        assert emulator.run_lockstep(100, 1.0) == 0
    finally:
        plant_bus.shutdown()
    assert emulator.ended == "fault" and "failed to receive" in emulator.counters.fault


@contextlib.contextmanager
def free_running_emulator(cfg, name):
    """A plant emulator of cfg at a 0.01 s scan, free-running on a new virtual channel in a
    thread; yields the controller's bus, and stops and shuts both down afterwards."""
    channel = f"{name}-{uuid.uuid4()}"
    plant_bus, ctrl_bus = bus(channel), bus(channel)
    emulator = PlantEmulator(plant_bus, discretize(cfg.plant, 0.01), cfg.process.operating_point)
    done = threading.Event()
    thread = threading.Thread(target=emulator.run_realtime, args=(0.01, 1000, done.is_set),
                              daemon=True)
    thread.start()
    try:
        yield ctrl_bus
    finally:
        done.set()
        thread.join(5.0)
        plant_bus.shutdown()
        ctrl_bus.shutdown()


def test_realtime_session_against_a_free_running_emulator():
    from autotuner.enums import Phase
    from scan_cycle.can.cli import run_realtime_session

    cfg = load_config(None)
    with free_running_emulator(cfg, "rt") as ctrl_bus:
        x, timing, counters = run_realtime_session(cfg, ctrl_bus, duration_s=2.0, start_s=0.5)
    assert timing.scans == 200 == len(x.trace)
    assert counters.sent == 200 and counters.received > 150
    assert x.trace.phase[-1] == Phase.FREEZE  # the test started at 0.5 s and is freezing
    assert np.all(np.isfinite(x.trace.cv))


def test_realtime_session_bus_error_is_an_io_fault():
    from scan_cycle.can.cli import run_realtime_session

    cfg = load_config(None)
    with free_running_emulator(cfg, "rt-fault") as ctrl_bus:
        x, timing, counters = run_realtime_session(cfg, FailingBus(ctrl_bus, send_after=100),
                                                   duration_s=3.0, start_s=0.5)
    assert timing.scans == 101 == len(x.trace)  # ended at the scan whose send failed
    assert x.result.error["name"] == "io_fault" and "failed to send" in counters.fault
    assert x.trace.cv[-1] == pytest.approx(cfg.process.operating_point, abs=1e-12)


def test_stuck_alive_counter_is_a_stale_input_fault():
    cfg = load_config(SLOW_SCAN)
    x, io, _, _ = over_the_bus(cfg, timeout_s=0.05, stuck_counter_after=relay_scan())
    assert x.result.error["code"] == ErrorId.STALE_INPUT
    assert io.counters.alive_repeated > cfg.tuner.stale_scans
    assert x.trace.cv[-1] == pytest.approx(cfg.process.operating_point, abs=1e-9)


def test_dropped_frames_are_skipped_counters_and_held_scans():
    cfg = load_config(SLOW_SCAN)
    x, io, _, _ = over_the_bus(cfg, timeout_s=0.05, drop_rate=0.02, seed=3)
    # every dropped frame is a skipped counter and a held (stale) scan
    assert io.counters.stale_scans >= io.counters.alive_skipped > 0.01 * len(x.trace)
    assert x.result.status == "done"
    assert x.result.model.T1 == pytest.approx(10.0, rel=0.01)


@pytest.mark.parametrize("seed", [1, 2])
def test_two_percent_frame_loss_keeps_the_time_base(seed):
    """Held scans run the phase on the extrapolated pv, so the block's time keeps step with
    the plant's: within the 1 %-noise tolerances (K 1 %, T1 and T2 5 %)."""
    cfg = load_config(SLOW_SCAN)
    x, io, _, _ = over_the_bus(cfg, timeout_s=0.05, drop_rate=0.02, seed=seed)
    scans = len(x.trace)
    assert io.counters.alive_skipped > 0.01 * scans  # 2 % of the frames each way lost
    assert io.counters.stale_scans >= io.counters.alive_skipped
    r = x.result
    assert r.status == "done", r.error
    assert r.model.K == pytest.approx(2.0, rel=0.01)
    assert r.model.T1 == pytest.approx(10.0, rel=0.05)
    assert r.model.T2 == pytest.approx(2.0, rel=0.05)
    # as many scans as without loss
    assert scans < 1.02 * run_experiment(cfg, quality=False, trace=False).scans


# --- the commands ----------------------------------------------------------------------


def _first_bus_fails(monkeypatch, **fail):
    """open_bus gives the first caller (the controller) a FailingBus."""
    import scan_cycle.can.cli as cli_mod

    real = cli_mod.open_bus
    calls = []

    def open_bus(interface, channel, receive=()):
        b = real(interface, channel, receive)
        calls.append(b)
        return FailingBus(b, **fail) if len(calls) == 1 else b

    monkeypatch.setattr(cli_mod, "open_bus", open_bus)


def test_cli_can_with_an_emulator_thread_logs_the_bus(tmp_path, slow_scan_reference):
    from scan_cycle.cli import main

    log, result = tmp_path / "bus.asc", tmp_path / "r.json"
    channel = f"cli-{uuid.uuid4()}"
    t0 = time.time()
    rc = main(["can", str(SLOW_SCAN), "--interface", "virtual", "--channel", channel,
               "--emulate",
               "--log", str(log), "--json", str(result), "--plot", str(tmp_path / "fig")])
    t1 = time.time()
    assert rc == 0
    for name in ("trace.png", "step_responses.png", "nyquist.png", "closed_loop.png"):
        assert (tmp_path / "fig" / name).stat().st_size > 10_000
    d = json.loads(result.read_text())
    assert d["status"] == "done" and d["bus"]["stale_scans"] == 0 and d["bus"]["fault"] is None
    assert d["model"]["T1"] == pytest.approx(slow_scan_reference.result.model.T1, rel=1e-9)
    frames = list(can.LogReader(str(log)))
    ids = {f.arbitration_id for f in frames}
    assert {U_ID, Y_ID, STATUS_ID} <= ids
    (status,) = decoded(frames, STATUS_ID)
    assert status["T1"] == pytest.approx(d["model"]["T1"])
    # every frame, sent or received, stamped with its time: in order, within the run
    stamps = np.array([f.timestamp for f in frames])
    sent = np.array([f.timestamp for f in frames if f.arbitration_id == U_ID])
    assert np.all(np.diff(stamps) >= 0.0) and len(sent) == d["bus"]["sent"] - 1
    assert sent[-1] - sent[0] > 0.5 * (stamps[-1] - stamps[0]) > 0.0
    assert stamps[-1] - stamps[0] < t1 - t0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bus.asc", "fig", "r.json"]


def test_cli_bus_log_is_written_whole_or_not_at_all(tmp_path, capsys):
    from scan_cycle.cli import main

    log = tmp_path / "bus.blf"
    log.write_bytes(b"the previous log")
    rc = main(["can", str(SLOW_SCAN), "--interface", "virtual", "--channel",
               f"nobody-{uuid.uuid4()}", "--wait", "0.3", "--log", str(log)])
    assert rc == 2 and "no plant answered" in capsys.readouterr().err
    assert log.read_bytes() == b"the previous log"
    assert [p.name for p in tmp_path.iterdir()] == ["bus.blf"]


def test_cli_can_bus_fault_is_one_line_exit_1_with_the_outputs(tmp_path, capsys, monkeypatch):
    from scan_cycle.cli import main

    scan = relay_scan()
    _first_bus_fails(monkeypatch, recv_after=2 * scan)  # in the relay cycles
    paths = {k: tmp_path / n for k, n in (("json", "r.json"), ("trace", "t.csv"),
                                          ("log", "bus.asc"))}
    rc = main(["can", str(SLOW_SCAN), "--interface", "virtual", "--channel",
               f"cli-fault-{uuid.uuid4()}", "--emulate",
               *(a for k, p in paths.items() for a in (f"--{k}", str(p)))])
    err = capsys.readouterr().err
    assert rc == 1
    assert err.startswith("autotune: error: io_fault: the bus failed to receive")
    assert err.count("\n") == 1 and "Traceback" not in err
    d = json.loads(paths["json"].read_text())
    assert d["status"] == "error" and d["error"]["name"] == "io_fault"
    assert "Network is down" in d["bus"]["fault"]
    rows = paths["trace"].read_text().splitlines()
    assert len(rows) == 1 + scan + 1
    frames = list(can.LogReader(str(paths["log"])))
    assert decoded(frames, U_ID)[-1]["U"] == pytest.approx(50.0, abs=1e-12)


def test_cli_can_refuses_a_log_it_could_not_write_before_the_run(tmp_path, capsys):
    from scan_cycle.cli import main

    rc = main(["can", str(SLOW_SCAN), "--interface", "virtual", "--channel",
               f"nobody-{uuid.uuid4()}", "--log", str(tmp_path / "missing" / "bus.asc")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("autotune: error: --log ") and err.count("\n") == 1


def test_cli_can_without_a_plant_waits_once_and_fails_in_one_line(capsys):
    from scan_cycle.cli import main

    t0 = time.monotonic()
    rc = main(["can", str(SLOW_SCAN), "--interface", "virtual", "--channel",
               f"nobody-{uuid.uuid4()}", "--wait", "0.5"])
    err = capsys.readouterr().err
    assert rc == 2 and time.monotonic() - t0 < 10.0
    assert err.splitlines()[-1].startswith("autotune: error: no plant answered")
    assert "Traceback" not in err


def test_cli_emulator_that_served_no_controller_exits_non_zero(capsys):
    from scan_cycle.cli import main

    rc = main(["plant-emulator", str(SLOW_SCAN), "--interface", "virtual", "--channel",
               f"nobody-{uuid.uuid4()}", "--timeout", "0.3"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("autotune: error: no controller answered")
    assert err.count("\n") == 1


def test_cli_emulator_bus_fault_is_one_line_exit_1(capsys, monkeypatch):
    from scan_cycle.cli import main

    _first_bus_fails(monkeypatch, send_after=0)
    rc = main(["plant-emulator", str(SLOW_SCAN), "--interface", "virtual", "--channel",
               f"emu-{uuid.uuid4()}"])
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith("autotune: error: plant emulator: the bus failed to send")
    assert err.count("\n") == 1


def test_the_commands_filter_the_bus_to_the_frames_their_side_reads():
    from scan_cycle.can.cli import CONTROLLER_RECEIVES, EMULATOR_RECEIVES, open_bus

    channel = f"filter-{uuid.uuid4()}"
    sender = bus(channel)
    ctrl = open_bus("virtual", channel, CONTROLLER_RECEIVES)
    plant = open_bus("virtual", channel, EMULATOR_RECEIVES)
    try:
        for frame_id, extended in ((0x7FF, False), (Y_ID, True), (Y_ID, False), (U_ID, False),
                                   (STATUS_ID, False), (U_ID, True)):
            sender.send(can.Message(arbitration_id=frame_id, data=b"\x00",
                                    is_extended_id=extended))

        def got(b):
            out = []
            while (m := b.recv(0.1)) is not None:
                out.append((m.arbitration_id, m.is_extended_id))
            return out

        assert got(ctrl) == [(Y_ID, False)]
        assert got(plant) == [(U_ID, False), (STATUS_ID, False)]
    finally:
        for b in (sender, ctrl, plant):
            b.shutdown()


def test_cli_refuses_an_interface_that_leaves_the_machine(capsys):
    from scan_cycle.cli import main

    assert main(["can", "--interface", "udp_multicast"]) == 2
    assert "leaves this machine" in capsys.readouterr().err
