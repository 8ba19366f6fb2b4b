"""A test that ends in an error hands back no model: the result, its JSON, the summary, the
report, the figures and the CAN status frame, for a fault after the models were made (stale
input in the refinement) and for a config that aborts through the command line."""

import json
import math
import uuid

import numpy as np
import pytest

from autotuner.enums import Phase
from plant_sim.model import discretize
from scan_cycle.cli import main
from scan_cycle.config import parse_config
from scan_cycle.experiment import run_experiment
from scan_cycle.process_io import SimulatedProcess
from scan_cycle.report.result import summary, to_json_dict

pytestmark = pytest.mark.slow

PLANT1_02 = ("[scan]\nsample_time = 0.2\n[plant]\ngain = 2.0\nlags = [10.0, 2.0]\ndelay = 3.0\n"
             "[autotune]\nrelay_amplitude = 0.1\n")
NULLS = ("model", "model_closed_form", "model_refined", "model_record_fit", "record_fit_source",
         "model_critical", "model_used", "candidates", "pid", "theta_source")


class StaleInRefine:
    """Plant 1 whose measurement stops refreshing once the block is in the refinement (a held
    scan runs the phase on an extrapolated pv; the config's stale_scans = 1 ends the test on
    the second)."""

    def __init__(self, cfg):
        self.block = None  # set by run_experiment
        self.sim = SimulatedProcess(discretize(cfg.plant, cfg.scan.sample_time),
                                    cfg.process.operating_point, np.zeros(0), 10**9, 0.0)

    def read(self):
        y, _ = self.sim.read()
        return y, self.block.phase < Phase.REFINE

    def write(self, cv):
        self.sim.write(cv)


@pytest.fixture(scope="module")
def stale_in_refine():
    # the paper profile: both experiments run, and the refinement after them
    cfg = parse_config(PLANT1_02 + 'stale_scans = 1\nprofile = "paper"\n')
    return run_experiment(cfg, process=StaleInRefine(cfg))


def test_a_fault_after_the_models_leaves_no_model_in_the_result(stale_in_refine):
    r = stale_in_refine.result
    assert r.status == "error" and r.error["name"] == "stale_input"
    assert r.phases[-1]["phase"] == "refine"
    for key in NULLS:
        assert getattr(r, key) is None, key
    # what was measured stays for diagnosis
    for key in ("K", "dead_time", "Ku1", "omega1", "Ku2", "omega2", "period1_relay"):
        assert r.measurements[key] is not None, key
    assert set(stale_in_refine.quality.values()) == {None}


def test_the_json_and_the_summary_of_a_faulty_test_carry_no_model(stale_in_refine):
    d = to_json_dict(stale_in_refine)
    for key in NULLS:
        key = "candidates_fit_percent" if key == "candidates" else key
        assert d[key] is None, key
    assert d["validation"]["models"] == {} and d["validation"]["best"] is None
    assert d["measurements"]["omega2"] is not None
    json.dumps(d, allow_nan=False)
    text = summary(stale_in_refine, d)
    assert "Status: ERROR 14 stale_input" in text
    assert "Models: none" in text and "PID: none" in text
    assert "Kp" not in text and "closed form" not in text
    assert "Measurements:" in text and "relay 2:" in text


def test_report_and_figures_of_a_faulty_test(stale_in_refine, tmp_path):
    pytest.importorskip("matplotlib")
    from scan_cycle.report.markdown import write_report

    path = write_report(stale_in_refine, tmp_path / "report.md")
    text = path.read_text()
    assert "Status: **error**" in text and "stale_input" in text
    assert "Model used for tuning: none" in text
    figures = sorted(p.name for p in (tmp_path / "report_figures").iterdir())
    assert figures == ["closed_loop.png", "nyquist.png", "step_responses.png", "trace.png"]


def test_can_status_of_a_faulty_test_carries_no_model(stale_in_refine):
    can = pytest.importorskip("can")
    from scan_cycle.can.adapter import CanProcessIO

    channel = f"status-{uuid.uuid4()}"
    tx = can.Bus(interface="virtual", channel=channel, fd=True)
    rx = can.Bus(interface="virtual", channel=channel, fd=True)
    try:
        io = CanProcessIO(tx)
        io.send_status(stale_in_refine.result)
        msg = rx.recv(1.0)
    finally:
        tx.shutdown()
        rx.shutdown()
    from scan_cycle.can.frames import load_dbc

    sig = load_dbc().get_message_by_name("TunerStatus").decode(msg.data)
    assert all(math.isnan(sig[k]) for k in ("K", "Theta", "T1", "T2"))
    assert sig["ErrorId"] == 14 and sig["Done"] == 0


def test_cli_run_of_a_config_that_aborts_writes_json_report_and_plots(tmp_path, capsys):
    # plant 1 at a 5 s scan in the paper profile: the dead time (3 s) is shorter than one
    # scan, its cycles never agree to period_tol
    pytest.importorskip("matplotlib")
    cfg = tmp_path / "coarse.toml"
    cfg.write_text(PLANT1_02.replace("sample_time = 0.2", "sample_time = 5.0")
                   + 'profile = "paper"\n')
    j, rep, plots = tmp_path / "r.json", tmp_path / "r.md", tmp_path / "plots"
    assert main(["run", str(cfg), "--json", str(j), "--report", str(rep),
                 "--plot", str(plots)]) == 1
    out = capsys.readouterr().out
    assert "Status: ERROR 18 sample_time_too_coarse" in out
    d = json.loads(j.read_text())
    for key in NULLS:
        key = "candidates_fit_percent" if key == "candidates" else key
        assert d[key] is None, key
    assert d["measurements"]["K"] is not None
    assert 0.0 < d["measurements"]["recommended_sample_time"] < 5.0
    assert "sample_time_too_coarse" in rep.read_text()
    assert len(list(plots.glob("*.png"))) == 4
