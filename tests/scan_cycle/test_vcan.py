"""The CAN path on a real SocketCAN ``vcan0``: the autotuner and the plant emulator as two OS
processes, and interoperation with can-utils (cansend, candump) decoded against the DBC.

Runs natively where vcan0 exists (``sudo modprobe vcan; sudo ip link add dev vcan0 type
vcan; sudo ip link set up vcan0``); elsewhere ``python tools/vcan_vm.py`` runs it in a VM.
Python is slow under emulation there, so nothing here asserts timing.
"""

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

can = pytest.importorskip("can")

from scan_cycle.can.adapter import CanProcessIO, load_dbc  # noqa: E402
from scan_cycle.can.frames import protected_frames  # noqa: E402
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


def cangen() -> subprocess.Popen:
    """Random classic frames (any id, any length) at 1 kHz on vcan0 until stopped."""
    return subprocess.Popen(["cangen", CHANNEL, "-g", "1", "-I", "r", "-L", "r"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def garbage(n: int, rng) -> str:
    """n random bytes as cansend hex whose E2E CRC does not check on any of the DBC's ids
    (one random frame in 65,536 would)."""
    frames = protected_frames(load_dbc()).values()
    data = bytearray(rng.bytes(n))
    while any(f.crc_ok(bytes(data)) for f in frames):
        data[0] ^= 1
    return data.hex().upper()


def junk_on_the_block_ids(rng) -> list[str]:
    """cansend frames on the block's own ids that must be dropped and counted: short, random,
    and a well-formed measurement on the extended id 0x00000200."""
    y = protected_frames(load_dbc())["PlantMeasurement"]
    return ["100#DEADBEEF", f"100##0{garbage(16, rng)}", f"200##0{garbage(16, rng)}",
            "200#0011223344556677", f"300##0{garbage(48, rng)}", "300#DEADBEEF",
            f"00000200##0{y.encode({'Y': 1.0e6}, 0).hex().upper()}"]


def send_junk_until(done, rng) -> None:
    """Such junk through python-can, 7 frames every 0.1 s until done(): made beforehand, and
    no process per frame (under emulation a cansend or a CRC costs milliseconds)."""
    sets = [[parse_cansend(f) for f in junk_on_the_block_ids(rng)] for _ in range(10)]
    bus = socketcan()
    try:
        k = 0
        while not done():
            for msg in sets[k % len(sets)]:
                bus.send(msg)
            k += 1
            time.sleep(0.1)
    finally:
        bus.shutdown()


def parse_cansend(frame: str):
    """A can.Message from cansend's syntax (ID#DATA classic, ID##FDATA CAN FD)."""
    ident, _, data = frame.partition("#")
    fd = data.startswith("#")
    data = data[2:] if fd else data
    return can.Message(arbitration_id=int(ident, 16), data=bytes.fromhex(data), is_fd=fd,
                       is_extended_id=len(ident) == 8)


def test_lockstep_autotune_across_two_processes_matches_run(tmp_path):
    """The two commands in lockstep reproduce autotune run with random traffic at 1 kHz on
    the bus all along and junk on the block's ids at the start and throughout. Deterministic
    however slow the machine: the controller waits for the plant's first frame (whose
    emulator has compiled before it sends it), and every wait has a deadline far beyond any
    stall."""
    import numpy as np

    reference = run_experiment(load_config(CONFIG), quality=False).result.model
    rng = np.random.default_rng(13)
    dump = candump(tmp_path / "bus.log")
    traffic = cangen()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    controller = subprocess.Popen(
        [*CLI, "can", str(CONFIG), "--interface", "socketcan", "--channel", CHANNEL,
         "--wait", "3600", "--timeout", "120", "--json", str(tmp_path / "result.json")],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_line(controller, "waiting for the plant", 1800)
        for frame in junk_on_the_block_ids(rng):  # while the controller waits for y[0]
            subprocess.run(["cansend", CHANNEL, frame], check=True, timeout=60)
        emulator = subprocess.Popen(
            [*CLI, "plant-emulator", str(CONFIG), "--interface", "socketcan", "--channel",
             CHANNEL, "--timeout", "120"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)
        # and junk on the block's ids all along, until either side ends
        send_junk_until(lambda: emulator.poll() is not None or controller.poll() is not None,
                        rng)
        emu_out, emu_err = emulator.communicate(timeout=600)
        out, err = controller.communicate(timeout=600)
    finally:
        controller.kill()
        stop(traffic)
        stop(dump)
    assert emulator.returncode == 0, emu_err
    assert controller.returncode == 0, err
    d = json.loads((tmp_path / "result.json").read_text())
    assert d["status"] == "done"
    for key in ("K", "theta", "T1", "T2", "a", "b"):
        assert d["model"][key] == pytest.approx(getattr(reference, key), rel=1e-9, abs=0.0), key
    bus = d["bus"]
    assert bus["stale_scans"] == 0 and bus["fault"] is None
    assert bus["alive_skipped"] == bus["alive_repeated"] == bus["alive_wrong"] == 0
    assert bus["bad_frame"] > 0 and bus["bad_crc"] > 0  # the junk on the block's ids
    served = re.search(r"(\d+) bad frames, (\d+) bad CRCs", emu_out)
    assert served and int(served[1]) > 0 and int(served[2]) > 0, emu_out

    # candump saw the same traffic: the frames that pass the DBC's checks are the block's
    frames = {f.frame_id: f for f in protected_frames(load_dbc()).values()}
    by_id = {}
    foreign = 0
    for msg in read_log(tmp_path / "bus.log"):
        f = frames.get(msg.arbitration_id)
        foreign += f is None
        if msg.is_extended_id or f is None or len(msg.data) != f.length:
            continue
        if f.crc_ok(bytes(msg.data)):
            by_id.setdefault(f.name, []).append(f.message.decode(bytes(msg.data)))
    assert foreign > 1000  # cangen's traffic was on the bus (both sides filter it out)
    u, y = by_id["ControllerOutput"], by_id["PlantMeasurement"]
    assert len(u) == bus["sent"] - 1 == d["experiment"]["scans"]  # one u per scan
    assert len(y) == len(u) + 1  # y[0], then one y per u
    for seq in (u, y):
        counters = [s["AliveCounter"] for s in seq]
        assert all((b - a) % 256 == 1 for a, b in zip(counters, counters[1:], strict=False))
    (status,) = by_id["TunerStatus"]
    assert status["Done"] == 1
    assert status["T1"] == d["model"]["T1"] and status["Theta"] == d["model"]["theta"]


def test_cansend_measurement_reaches_the_adapter():
    meas = protected_frames(load_dbc())["PlantMeasurement"]
    y = 1.2345678901234567
    data = meas.encode({"Y": y}, 7)
    bus = socketcan()
    try:
        io = CanProcessIO(bus, lockstep=True, timeout_s=5.0)
        frame = f"{meas.frame_id:03X}##0{data.hex().upper()}"  # CAN FD, no flags
        subprocess.run(["cansend", CHANNEL, frame], check=True, timeout=10)
        assert io.read() == (y, True)
        corrupt = f"{meas.frame_id:03X}##0{data[:-1].hex().upper()}{data[-1] ^ 1:02X}"
        subprocess.run(["cansend", CHANNEL, corrupt], check=True, timeout=10)
        subprocess.run(["cansend", CHANNEL, "7FF#0102"], check=True, timeout=10)
        subprocess.run(["cansend", CHANNEL, frame], check=True, timeout=10)  # same counter
        io.timeout_s = 0.5
        assert io.read() == (y, False)
    finally:
        bus.shutdown()
    assert io.counters.unknown_id == 1 and io.counters.alive_repeated == 1
    assert io.counters.bad_crc == 1


def test_controller_frames_decode_from_candump(tmp_path):
    protected = protected_frames(load_dbc())["ControllerOutput"]
    out = protected.message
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
    assert all(protected.crc_ok(bytes(m.data)) for m in frames)
    decoded = [out.decode(m.data) for m in frames]
    assert [s["U"] for s in decoded] == values
    assert [s["AliveCounter"] for s in decoded] == [0, 1, 2]
