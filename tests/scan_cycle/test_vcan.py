"""The CAN path on a real SocketCAN ``vcan0``: the autotuner and the plant emulator as two OS
processes, and interoperation with can-utils (cansend, candump) decoded against the DBC.

Runs natively where vcan0 exists (``sudo modprobe vcan; sudo ip link add dev vcan0 type
vcan; sudo ip link set up vcan0``); elsewhere ``python tools/vcan_vm.py`` runs it in a VM.
Python is slow under emulation there, so nothing here asserts timing.
"""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

can = pytest.importorskip("can")

from scan_cycle.can_io import CanProcessIO, load_dbc  # noqa: E402
from scan_cycle.config import load_config  # noqa: E402
from scan_cycle.experiment import run_experiment  # noqa: E402

pytestmark = [pytest.mark.vcan, pytest.mark.can, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "plant1_slow_scan.toml"
CHANNEL = "vcan0"
CLI = [sys.executable, "-m", "scan_cycle.cli"]


def socketcan():
    return can.Bus(interface="socketcan", channel=CHANNEL, fd=True)


def candump(path: Path) -> subprocess.Popen:
    """candump in log format (-L) of everything on vcan0 into path, running until killed."""
    if shutil.which("candump") is None:
        pytest.fail("can-utils is not installed (apt-get install can-utils)")
    f = path.open("w")
    proc = subprocess.Popen(["candump", "-L", CHANNEL], stdout=f, stderr=subprocess.STDOUT)
    time.sleep(0.5)  # candump has bound its socket
    return proc


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    proc.wait(10)


def read_log(path: Path) -> list:
    """The frames of a candump -L log, parsed by python-can's can-utils reader."""
    return list(can.LogReader(str(path)))


def wait_for_line(proc: subprocess.Popen, text: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if text in line:
            return
        if not line and proc.poll() is not None:
            break
    pytest.fail(f"{' '.join(proc.args)} never printed {text!r}")


def test_lockstep_autotune_across_two_processes_matches_run(tmp_path):
    reference = run_experiment(load_config(CONFIG), quality=False).result.model
    dump = candump(tmp_path / "bus.log")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    controller = subprocess.Popen(
        [*CLI, "can", str(CONFIG), "--interface", "socketcan", "--channel", CHANNEL,
         "--json", str(tmp_path / "result.json")],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_line(controller, "waiting for the plant", 120)
        emulator = subprocess.run(
            [*CLI, "plant-emulator", str(CONFIG), "--interface", "socketcan", "--channel",
             CHANNEL], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
        out, err = controller.communicate(timeout=120)
    finally:
        controller.kill()
        stop(dump)
    assert emulator.returncode == 0, emulator.stderr
    assert controller.returncode == 0, err
    d = json.loads((tmp_path / "result.json").read_text())
    assert d["status"] == "done"
    for key in ("K", "theta", "T1", "T2", "a", "b"):
        assert d["model"][key] == pytest.approx(getattr(reference, key), rel=1e-9, abs=0.0), key
    bus = d["bus"]
    assert bus["stale_scans"] == 0 and bus["alive_skipped"] == 0 and bus["alive_repeated"] == 0

    # candump saw the same traffic, and every frame decodes against the DBC.
    db = load_dbc()
    frames = read_log(tmp_path / "bus.log")
    by_id = {}
    for msg in frames:
        by_id.setdefault(msg.arbitration_id, []).append(db.decode_message(
            msg.arbitration_id, msg.data))
    out_id = db.get_message_by_name("ControllerOutput").frame_id
    meas_id = db.get_message_by_name("PlantMeasurement").frame_id
    status_id = db.get_message_by_name("TunerStatus").frame_id
    assert len(by_id[out_id]) == bus["sent"] - 1 == bus["received"]  # one u per scan
    assert len(by_id[meas_id]) == len(by_id[out_id]) + 1  # y[0], then one y per u
    counters = [s["AliveCounter"] for s in by_id[meas_id]]
    assert all((b - a) % 256 == 1 for a, b in zip(counters, counters[1:], strict=False))
    (status,) = by_id[status_id]
    assert status["Done"] == 1
    assert status["T1"] == d["model"]["T1"] and status["Theta"] == d["model"]["theta"]


def test_cansend_measurement_reaches_the_adapter():
    db = load_dbc()
    meas = db.get_message_by_name("PlantMeasurement")
    y = 1.2345678901234567
    data = meas.encode({"Y": y, "AliveCounter": 7})
    bus = socketcan()
    try:
        io = CanProcessIO(bus, lockstep=True, timeout_s=5.0)
        frame = f"{meas.frame_id:03X}##0{data.hex().upper()}"  # CAN FD, no flags
        subprocess.run(["cansend", CHANNEL, frame], check=True, timeout=10)
        assert io.read() == (y, True)
        subprocess.run(["cansend", CHANNEL, "7FF#0102"], check=True, timeout=10)
        subprocess.run(["cansend", CHANNEL, frame], check=True, timeout=10)  # same counter
        io.timeout_s = 0.5
        assert io.read() == (y, False)
    finally:
        bus.shutdown()
    assert io.counters.unknown_id == 1 and io.counters.alive_repeated == 1


def test_controller_frames_decode_from_candump(tmp_path):
    db = load_dbc()
    out = db.get_message_by_name("ControllerOutput")
    dump = candump(tmp_path / "out.log")
    bus = socketcan()
    try:
        io = CanProcessIO(bus)
        values = [0.5, -1.0e-3, 123.456789012345]
        for v in values:
            io.write(v)
        time.sleep(0.5)
    finally:
        bus.shutdown()
        stop(dump)
    frames = [m for m in read_log(tmp_path / "out.log") if m.arbitration_id == out.frame_id]
    assert [m.is_fd for m in frames] == [True] * len(values)
    decoded = [out.decode(m.data) for m in frames]
    assert [s["U"] for s in decoded] == values
    assert [s["AliveCounter"] for s in decoded] == [0, 1, 2]
