"""The OPC UA path on 127.0.0.1: the plant emulator's server (a thread, or a process for the
commands' parity run) and the block through the OPC UA adapter, asyncua on both sides."""

import contextlib
import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("asyncua")

from asyncua import ua  # noqa: E402
from asyncua.sync import Client  # noqa: E402

from autotuner.enums import ErrorId  # noqa: E402
from plant_sim.model import discretize  # noqa: E402
from scan_cycle.config import ConfigError, load_config, parse_config  # noqa: E402
from scan_cycle.emulated_plant import EmulatedPlant  # noqa: E402
from scan_cycle.experiment import run_experiment  # noqa: E402
from scan_cycle.opcua.adapter import OpcUaError, OpcUaProcessIO, WriteRefused  # noqa: E402
from scan_cycle.opcua.cli import run_opcua, settings_of  # noqa: E402
from scan_cycle.opcua.emulator import OpcUaPlantEmulator  # noqa: E402
from scan_cycle.session import warm_up  # noqa: E402

pytestmark = [pytest.mark.opcua, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
SLOW_SCAN = ROOT / "configs" / "plant1_slow_scan.toml"
# Plant 1 at a 0.2 s scan cut at 80 s (400 scans, in the gain pretest): a test that the I/O
# ends (a fault) or a run compared scan by scan with the simulation
SHORT = SLOW_SCAN.read_text().replace("sample_time = 0.2", "sample_time = 0.2\nmax_duration = 80.0")
PASSWORD = "s3cret-Pa55word"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def short_config(tmp_path, opcua: str = "", text: str = SHORT, timeout: float = 1.0,
                 name: str = "short.toml"):
    path = tmp_path / name
    path.write_text(f"{text}\n[opcua]\nendpoint = \"opc.tcp://127.0.0.1:{free_port()}\"\n"
                    f"timeout = {timeout}\n{opcua}")
    return load_config(path), path


@contextlib.contextmanager
def serving(cfg, realtime=False, timeout_s=20.0, bad_status_after=None, wrong_type_after=None,
            steps=None, **faults):
    """The plant emulator's server in a thread at the config's endpoint (real time: for
    steps, default max_duration); yields it."""
    h = cfg.scan.sample_time
    sim = EmulatedPlant(discretize(cfg.plant, h), cfg.process.operating_point, **faults)
    em = OpcUaPlantEmulator(sim, cfg.opcua, cfg.opcua.endpoint,
                            cfg.plant.gain * cfg.process.operating_point,
                            bad_status_after=bad_status_after, wrong_type_after=wrong_type_after)
    steps = steps or int(round(cfg.scan.max_duration / h))
    thread = threading.Thread(target=em.run, args=(steps, timeout_s, realtime, h),
                              daemon=True)
    thread.start()
    assert em.ready.wait(30.0) and em.fault is None, em.fault
    try:
        yield em
    finally:
        em.stop()
        thread.join(10.0)
        assert not thread.is_alive()


@pytest.fixture(scope="module")
def certificates(tmp_path_factory):
    """Self-signed client and server certificates (DER) and keys (PEM)."""
    from asyncua.crypto.cert_gen import (
        dump_private_key_as_pem,
        generate_private_key,
        generate_self_signed_app_certificate,
    )
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import Encoding
    from cryptography.x509.oid import ExtendedKeyUsageOID

    folder = tmp_path_factory.mktemp("pki")
    for name, usage in (("client", ExtendedKeyUsageOID.CLIENT_AUTH),
                        ("server", ExtendedKeyUsageOID.SERVER_AUTH),
                        ("stranger", ExtendedKeyUsageOID.CLIENT_AUTH)):
        key = generate_private_key()
        sans = [x509.UniformResourceIdentifier(f"urn:relay-autotuner:test:{name}"),
                x509.DNSName("localhost")]
        cert = generate_self_signed_app_certificate(key, name, {}, sans, [usage])
        (folder / f"{name}.der").write_bytes(cert.public_bytes(Encoding.DER))
        (folder / f"{name}_key.pem").write_bytes(dump_private_key_as_pem(key))
    return folder


def secure_section(pki, mode, client="client", user="operator", password=PASSWORD):
    return (f'security_policy = "Basic256Sha256"\nsecurity_mode = "{mode}"\n'
            f'certificate = "{pki}/{client}.der"\nprivate_key = "{pki}/{client}_key.pem"\n'
            f'server_certificate = "{pki}/server.der"\n'
            f'server_private_key = "{pki}/server_key.pem"\n'
            f'user = "{user}"\npassword = "{password}"\n')


def connected(cfg, lockstep=True):
    io = OpcUaProcessIO(cfg.opcua, lockstep=lockstep)
    io.connect(10.0)
    return io


# --- lockstep parity -------------------------------------------------------------------


def test_the_two_commands_in_lockstep_reproduce_autotune_run(tmp_path):
    """`autotune plant-emulator --opcua-server URL --lockstep` in its own process and
    `autotune opcua --endpoint URL --lockstep --json` end done with the model and PID of
    the simulation, to 1e-9."""
    from scan_cycle.cli import main

    url = f"opc.tcp://127.0.0.1:{free_port()}"
    ref = run_experiment(load_config(SLOW_SCAN))
    emulator = subprocess.Popen(
        [sys.executable, "-m", "scan_cycle.cli", "plant-emulator", str(SLOW_SCAN),
         "--opcua-server", url, "--lockstep"], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        out = tmp_path / "out.json"
        rc = main(["opcua", str(SLOW_SCAN), "--endpoint", url, "--lockstep", "--json",
                   str(out), "--trace", str(tmp_path / "t.csv"), "--wait", "60"])
        stdout, stderr = emulator.communicate(timeout=30)
    finally:
        emulator.kill()
    assert rc == 0 and emulator.returncode == 0, stderr
    assert "ended by status" in stdout
    d = json.loads(out.read_text())
    assert d["status"] == "done" and d["opcua"]["stale_scans"] == 0
    for key in ("K", "theta", "T1", "T2", "a", "b"):
        assert d["model"][key] == pytest.approx(getattr(ref.result.model, key), rel=1e-9), key
    for key in ("Kp", "Ti", "Td"):
        assert d["pid"][key] == pytest.approx(ref.result.pid[key], rel=1e-9), key
    assert d["experiment"]["scans"] == len(ref.trace) == d["opcua"]["writes"]
    cv = np.loadtxt(tmp_path / "t.csv", delimiter=",", skiprows=1, usecols=3)
    np.testing.assert_array_equal(cv, ref.trace.cv)


# --- security ----------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["Sign", "SignAndEncrypt"])
def test_basic256sha256_with_a_user_runs_scan_by_scan_as_the_simulation(
        tmp_path, certificates, mode, capsys):
    from scan_cycle.cli import main

    cfg, path = short_config(tmp_path, secure_section(certificates, mode))
    ref = run_experiment(cfg)
    with serving(cfg) as em:
        rc = main(["opcua", str(path), "--json", str(tmp_path / "r.json"), "--trace",
                   str(tmp_path / "t.csv")])
    out = capsys.readouterr()
    assert rc == 1  # the 80 s run ends before the test does
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["error"]["name"] == "simulation_too_short" and d["opcua"]["fault"] is None
    assert (d["opcua"]["security_mode"], d["opcua"]["user"]) == (mode, "operator")
    assert em.status == 0 and em.k == 400  # the status: the block's error id (none yet)
    cv = np.loadtxt(tmp_path / "t.csv", delimiter=",", skiprows=1, usecols=3)
    np.testing.assert_array_equal(cv, ref.trace.cv)
    texts = [out.out, out.err, *(p.read_text() for p in tmp_path.iterdir() if p.is_file()
                                 and p.suffix != ".toml")]
    assert not any(PASSWORD in t for t in texts)
    assert PASSWORD not in repr(cfg)


def test_a_wrong_password_and_an_untrusted_certificate_are_refused(tmp_path, certificates,
                                                                    capsys):
    from scan_cycle.cli import main

    cfg, path = short_config(tmp_path, secure_section(certificates, "SignAndEncrypt"))
    stranger, _ = short_config(tmp_path, secure_section(certificates, "SignAndEncrypt",
                                                        "stranger"), name="stranger.toml")
    (tmp_path / "wrong.toml").write_text(path.read_text().replace(PASSWORD, "not-the-password"))
    with serving(cfg) as em:
        rc = main(["opcua", str(tmp_path / "wrong.toml"), "--wait", "5"])
        io = OpcUaProcessIO(settings_of(stranger, cfg.opcua.endpoint))
        with pytest.raises(OpcUaError, match="cannot open a session"):
            io.connect(5.0)
    err = capsys.readouterr().err
    assert rc == 2 and em.writes == 0
    assert err.splitlines()[-1].startswith("autotune: error: cannot open a session")
    assert "Traceback" not in err and "not-the-password" not in err


def test_the_client_writes_cv_only(tmp_path):
    cfg, _ = short_config(tmp_path)
    with serving(cfg) as em:
        io = connected(cfg)
        try:
            for node in ("ns=2;s=pv", "ns=2;s=step", "ns=2;s=sp", "ns=2;s=other"):
                with pytest.raises(WriteRefused):
                    io.write_value(node, 1.0)
            io.write(50.5)
        finally:
            io.close()
        assert em.writes == 1 and em.k == 1
        # and the server refuses a plain client's write to the measurement
        client = Client(cfg.opcua.endpoint, timeout=2)
        client.connect()
        try:
            pv = client.get_node("ns=2;s=pv")
            with pytest.raises(ua.UaStatusCodeError, match="BadUserAccessDenied"):
                pv.write_value(ua.DataValue(ua.Variant(0.0, ua.VariantType.Double)))
        finally:
            client.disconnect()


# --- faults ------------------------------------------------------------------------------


def faulty_run(cfg, **faults):
    warm_up(cfg)
    with serving(cfg, **faults) as em:
        x, io, _ = run_opcua(cfg, cfg.opcua, wait_s=10.0, quiet=True)
    return x, io, em


def test_a_lost_connection_is_an_io_fault_with_the_outputs_in_one_line(tmp_path, capsys):
    from scan_cycle.cli import main

    cfg, path = short_config(tmp_path)
    warm_up(cfg)
    with serving(cfg, stop_after=150) as em:  # the server shuts down at step 150
        rc = main(["opcua", str(path), "--json", str(tmp_path / "r.json"), "--trace",
                   str(tmp_path / "t.csv")])
    err = capsys.readouterr().err
    assert rc == 1 and em.ended == "stop"
    assert err.count("\n") == 2 and "Traceback" not in err  # connecting to, and the error
    assert err.splitlines()[-1].startswith("autotune: error: io_fault: the OPC UA ")
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["error"]["name"] == "io_fault" and d["opcua"]["fault"].startswith("io_fault")
    rows = (tmp_path / "t.csv").read_text().splitlines()
    assert 150 < len(rows) - 1 < 160
    assert float(rows[-1].split(",")[3]) == pytest.approx(50.0, abs=1e-12)  # u0 back


def test_a_late_step_count_is_a_timeout_ending_in_stale_input(tmp_path):
    cfg, _ = short_config(tmp_path, timeout=0.05)
    x, io, em = faulty_run(cfg, latency_s=0.1)
    assert x.result.error["code"] == ErrorId.STALE_INPUT
    assert io.counters.late_steps > cfg.tuner.stale_scans and io.counters.fault is None
    assert x.trace.cv[-1] == pytest.approx(cfg.process.operating_point, abs=1e-12)
    assert em.status == ErrorId.STALE_INPUT  # the block's error id on the status node


def test_a_bad_status_code_holds_scans_until_stale_input(tmp_path):
    cfg, _ = short_config(tmp_path)
    x, io, em = faulty_run(cfg, bad_status_after=100)
    assert x.result.error["code"] == ErrorId.STALE_INPUT
    assert io.counters.bad_status == cfg.tuner.stale_scans + 1 == io.counters.stale_scans
    assert len(x.trace) == 100 + cfg.tuner.stale_scans + 1
    assert x.trace.cv[-1] == pytest.approx(cfg.process.operating_point, abs=1e-12)


def test_a_value_of_the_wrong_type_is_an_io_fault(tmp_path):
    cfg, _ = short_config(tmp_path)
    x, io, em = faulty_run(cfg, wrong_type_after=100)
    assert x.result.error["name"] == "io_fault"
    assert io.counters.fault == "io_fault: node ns=2;s=pv holds String, not a number"
    assert len(x.trace) == 101 and np.isnan(x.trace.pv[-1])
    assert x.trace.cv[-1] == pytest.approx(cfg.process.operating_point, abs=1e-12)
    assert em.writes == 101  # u0 still written after the fault, then the status
    assert em.status == ErrorId.IO_FAULT


def test_dropped_measurements_are_held_scans_and_the_run_goes_on(tmp_path):
    cfg, _ = short_config(tmp_path, timeout=0.05)
    x, io, em = faulty_run(cfg, drop_rate=0.02, seed=4)
    assert 0 < io.counters.late_steps == io.counters.stale_scans < 30
    assert x.result.status == "busy"  # the 80 s run ends before the test does
    assert em.k == len(x.trace) == 400


# --- real time, settings, commands -------------------------------------------------------


def test_realtime_session_against_the_free_running_server(tmp_path):
    fast = ("[scan]\nsample_time = 0.02\nmax_duration = 1.5\nstart_time = 1.0\n[plant]\n"
            "gain = 2.0\nlags = [1.0, 0.2]\ndelay = 0.3\n[autotune]\nrelay_amplitude = 0.1\n")
    cfg, _ = short_config(tmp_path, text=fast)
    warm_up(cfg)
    with serving(cfg, realtime=True, steps=10_000) as em:
        x, io, timing = run_opcua(cfg, settings_of(cfg, sp="ns=2;s=sp"), realtime=True,
                                  wait_s=10.0, quiet=True)
        assert em.ready.wait(0) and em.status == 0  # the block's error id: none
    assert timing.scans == 75 == len(x.trace) and io.counters.fault is None
    assert io.counters.status_error is None and em.ended == "status"
    # the plant ran from the first cv write on: a step or a skipped deadline for each period
    assert io.step0 == 0 and em.k + em.clock_timing.skipped >= 70
    assert io.counters.stale_scans < 20 and np.all(np.isfinite(x.trace.cv))
    np.testing.assert_array_equal(x.trace.sp, cfg.plant.gain * cfg.process.operating_point)


def test_opcua_settings_are_checked_in_one_line(tmp_path, capsys):
    from scan_cycle.cli import main

    base = SHORT + "\n[opcua]\n"
    for extra, message in (('colour = "red"', "unknown key [opcua] colour"),
                           ('security_mode = "Sign"', "both None or neither"),
                           ('security_policy = "Basic256Sha256"', "needs certificate"),
                           ('password = "x"', "password needs user"),
                           ('endpoint = "http://127.0.0.1"', "opc.tcp:// URL"),
                           ('endpoint = "opc.tcp://127.0.0.1:99999"', "port must be"),
                           ('endpoint = "opc.tcp://127.0.0.1:abc"', "port must be"),
                           ("timeout = 0", "timeout must be")):
        with pytest.raises(ConfigError, match=message.replace("[", r"\[")):
            parse_config(base + extra)
    path = tmp_path / "c.toml"
    path.write_text(base)
    assert main(["opcua", str(path), "--cv", "ns=2;s=pv"]) == 2
    assert "cv and status must be nodes of their own" in capsys.readouterr().err
    t0 = time.monotonic()
    rc = main(["opcua", str(path), "--endpoint", f"opc.tcp://127.0.0.1:{free_port()}",
               "--wait", "0.5"])
    err = capsys.readouterr().err
    assert rc == 2 and time.monotonic() - t0 < 10.0
    assert err.splitlines()[-1].startswith("autotune: error: no OPC UA server answered")


def test_paths_in_opcua_are_relative_to_the_config(tmp_path):
    from scan_cycle.opcua.cli import run_plant_server

    (tmp_path / "pki").mkdir()
    cfg, _ = short_config(tmp_path, 'security_policy = "Basic256Sha256"\n'
                                    'certificate = "pki/c.der"\nprivate_key = "pki/k.pem"\n')
    assert cfg.opcua.certificate == str(tmp_path / "pki" / "c.der")
    assert cfg.opcua.security_mode == "SignAndEncrypt"
    with pytest.raises(ConfigError, match="needs server_certificate and server_private_key"):
        run_plant_server(cfg, cfg.opcua)  # the emulator's own certificate is missing


def test_the_emulator_without_a_controller_times_out(tmp_path):
    from scan_cycle.opcua.cli import run_plant_server

    cfg, _ = short_config(tmp_path)
    t0 = time.monotonic()
    em = run_plant_server(cfg, cfg.opcua, timeout_s=0.3, first_wait_s=0.3)
    assert em.ended == "timeout" and em.writes == 0 and time.monotonic() - t0 < 10.0
