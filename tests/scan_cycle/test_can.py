"""The CAN path in-process over python-can's virtual interface: the plant emulator in a
thread, the block through the CAN adapter, frames from configs/autotuner.dbc."""

import threading
import uuid
from pathlib import Path

import numpy as np
import pytest

can = pytest.importorskip("can")

from autotuner.enums import ErrorId  # noqa: E402
from plant_sim.model import discretize  # noqa: E402
from scan_cycle.can_cli import warm_up  # noqa: E402
from scan_cycle.can_io import CanProcessIO, load_dbc  # noqa: E402
from scan_cycle.config import load_config  # noqa: E402
from scan_cycle.experiment import run_experiment  # noqa: E402
from scan_cycle.plant_emulator import PlantEmulator  # noqa: E402

pytestmark = [pytest.mark.can, pytest.mark.slow]

# Plant 1 at a 0.2 s scan (5,500 scans, not 104,000) where the test is about the bus, not
# the h = 0.01 s reproduction.
SLOW_SCAN = Path(__file__).resolve().parents[2] / "configs" / "plant1_slow_scan.toml"


def bus(channel):
    return can.Bus(interface="virtual", channel=channel, fd=True)


def over_the_bus(cfg, inject=None, timeout_s=1.0, **faults):
    """A whole lockstep autotune over a fresh virtual channel; returns (result, adapter)."""
    warm_up(cfg)  # a cold numba cache must not look like a silent bus
    channel = f"autotune-{uuid.uuid4()}"
    plant_bus, ctrl_bus = bus(channel), bus(channel)
    emulator = PlantEmulator(plant_bus, discretize(cfg.plant, cfg.scan.sample_time),
                             cfg.process.operating_point, **faults)
    max_steps = int(round(cfg.scan.max_duration / cfg.scan.sample_time))
    thread = threading.Thread(target=emulator.run_lockstep, args=(max_steps, 20.0), daemon=True)
    thread.start()
    if inject:
        inject(plant_bus)
    io = CanProcessIO(ctrl_bus, lockstep=True, timeout_s=timeout_s)
    try:
        x = run_experiment(cfg, process=io, quality=False)
        io.send_status(x.result)  # the emulator stops on it (else it waits out its timeout)
    finally:
        thread.join(5.0)
        plant_bus.shutdown()
        ctrl_bus.shutdown()
    return x, io


@pytest.fixture(scope="module")
def reference():
    return run_experiment(load_config(None), quality=False)


@pytest.fixture(scope="module")
def slow_scan_reference():
    return run_experiment(load_config(SLOW_SCAN), quality=False)


def test_dbc_carries_exact_doubles():
    db = load_dbc()
    meas = db.get_message_by_name("PlantMeasurement")
    value = 100.12345678901234
    assert meas.is_fd and meas.decode(meas.encode({"Y": value, "AliveCounter": 3}))["Y"] == value


def test_lockstep_over_the_virtual_bus_reproduces_the_simulation(reference):
    x, io = over_the_bus(load_config(None))
    assert x.result.status == "done"
    ref, got = reference.result.model, x.result.model
    for key in ("K", "theta", "T1", "T2", "a", "b"):
        assert getattr(got, key) == pytest.approx(getattr(ref, key), rel=1e-9, abs=0.0), key
    assert io.counters.stale_scans == 0 and io.counters.alive_skipped == 0
    np.testing.assert_array_equal(x.trace.cv, reference.trace.cv)


def test_unknown_ids_and_bad_frames_are_ignored_and_counted(slow_scan_reference):
    def inject(b):
        b.send(can.Message(arbitration_id=0x7FF, data=b"\x01\x02", is_fd=True))
        b.send(can.Message(arbitration_id=0x200, data=b"\x00" * 8, is_fd=True))

    x, io = over_the_bus(load_config(SLOW_SCAN), inject=inject)
    assert io.counters.unknown_id == 1 and io.counters.bad_frame == 1
    assert x.result.model.T1 == pytest.approx(slow_scan_reference.result.model.T1, rel=1e-9)


def test_emulator_stop_is_a_stale_input_fault_with_u0_restored():
    cfg = load_config(SLOW_SCAN)
    x, io = over_the_bus(cfg, timeout_s=0.05, stop_after=1000)  # 200 s in: the relay runs
    r = x.result
    assert r.status == "error" and r.error["code"] == ErrorId.STALE_INPUT
    assert x.trace.cv[-1] == pytest.approx(cfg.process.operating_point, abs=1e-9)
    assert io.counters.stale_scans > cfg.tuner.stale_scans


def test_cli_can_with_an_emulator_thread_logs_the_bus(tmp_path, slow_scan_reference):
    import json

    from scan_cycle.cli import main

    log, result = tmp_path / "bus.asc", tmp_path / "r.json"
    channel = f"cli-{uuid.uuid4()}"
    rc = main(["can", str(SLOW_SCAN), "--interface", "virtual", "--channel", channel,
               "--emulate",
               "--log", str(log), "--json", str(result), "--plot", str(tmp_path / "fig")])
    assert rc == 0
    for name in ("trace.png", "step_responses.png", "nyquist.png", "closed_loop.png"):
        assert (tmp_path / "fig" / name).stat().st_size > 10_000
    d = json.loads(result.read_text())
    assert d["status"] == "done" and d["bus"]["stale_scans"] == 0
    assert d["model"]["T1"] == pytest.approx(slow_scan_reference.result.model.T1, rel=1e-9)
    db = load_dbc()
    frames = list(can.LogReader(str(log)))
    ids = {f.arbitration_id for f in frames}
    assert {0x100, 0x200, 0x300} <= ids
    status = [f for f in frames if f.arbitration_id == 0x300][-1]
    assert db.decode_message(0x300, status.data)["T1"] == pytest.approx(d["model"]["T1"])


def test_cli_refuses_an_interface_that_leaves_the_machine(capsys):
    from scan_cycle.cli import main

    assert main(["can", "--interface", "udp_multicast"]) == 2
    assert "leaves this machine" in capsys.readouterr().err


def test_realtime_session_against_a_free_running_emulator():
    from autotuner.enums import Phase
    from scan_cycle.can_cli import run_realtime_session

    cfg = load_config(None)
    channel = f"rt-{uuid.uuid4()}"
    plant_bus, ctrl_bus = bus(channel), bus(channel)
    emulator = PlantEmulator(plant_bus, discretize(cfg.plant, 0.01), cfg.process.operating_point)
    done = threading.Event()
    thread = threading.Thread(target=emulator.run_realtime, args=(0.01, 1000, done.is_set),
                              daemon=True)
    thread.start()
    try:
        x, timing, counters = run_realtime_session(cfg, ctrl_bus, duration_s=2.0, start_s=0.5)
    finally:
        done.set()
        thread.join(5.0)
        plant_bus.shutdown()
        ctrl_bus.shutdown()
    assert timing.scans == 200 == len(x.trace)
    assert counters.sent == 200 and counters.received > 150
    assert x.trace.phase[-1] == Phase.FREEZE  # the test started at 0.5 s and is freezing
    assert np.all(np.isfinite(x.trace.cv))


def test_stuck_alive_counter_is_a_stale_input_fault():
    cfg = load_config(SLOW_SCAN)
    x, io = over_the_bus(cfg, timeout_s=0.05, stuck_counter_after=750)
    assert x.result.error["code"] == ErrorId.STALE_INPUT
    assert io.counters.alive_repeated > cfg.tuner.stale_scans
    assert x.trace.cv[-1] == pytest.approx(cfg.process.operating_point, abs=1e-9)


def test_dropped_frames_are_skipped_counters_and_held_scans():
    cfg = load_config(None)
    x, io = over_the_bus(cfg, timeout_s=0.05, drop_rate=0.001, seed=3)
    # every dropped frame is a skipped counter and a held (stale) scan
    assert io.counters.stale_scans >= io.counters.alive_skipped > 10
    assert x.result.status == "done"
    assert x.result.model.T1 == pytest.approx(10.0, rel=0.01)
