"""tools/conditions.py: each real-signal condition of the table, run as a whole experiment on
paper plant 1 (0.1 s scan, relay 5, outputs 0-100) or its own plant, against its target."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("conditions", ROOT / "tools" / "conditions.py")
cd = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cd)

pytestmark = pytest.mark.slow


def _rows(condition):
    return [cd.run_case(c) for c in cd.CASES if c.condition == condition]


def test_a_quantized_pv_is_done_at_every_operating_point():
    rows = _rows("quantization")
    assert len(rows) == 5
    assert all(r["status"] == "done" and r["I"] <= 0.01 for r in rows)


def test_spikes_are_rejected_before_the_detectors():
    # at least 4 of 5 seeds done, each with I <= 0.02; a run that is not done names its
    # error (the short profile judges a relay phase on one cycle, whose duty cycle a spike
    # that got through can bias: load_disturbance)
    rows = _rows("spikes")
    assert len(rows) == 5
    done = [r for r in rows if r["status"] == "done"]
    assert len(done) >= 4 and all(r["I"] <= 0.02 for r in done)
    assert all(r["error"] in ("load_disturbance",) for r in rows if r["status"] != "done")
    assert cd.target_met("spikes", rows)


def test_a_slow_drift_is_removed():
    (row,) = _rows("drift 0.002")
    assert row["status"] == "done" and row["I"] <= 0.02


def test_a_fast_drift_is_done_or_the_drift_error():
    (row,) = _rows("drift 0.05")
    assert cd.target_met("drift 0.05", [row])
    assert row["status"] == "done" or row["error"] == "drift"


def test_a_known_slew_limit_and_backlash_are_replayed_in_the_record_fit():
    rows = _rows("rate limit") + _rows("backlash")
    assert len(rows) == 2
    assert all(r["status"] == "done" and r["I"] <= 0.02 for r in rows)


def test_an_actuator_too_slow_for_the_relay_is_named():
    (row,) = _rows("actuator too slow")
    assert row["status"] == "error" and row["error"] == "actuator_limited"


def test_a_coarse_scan_still_gives_the_lags():
    (row,) = _rows("sample time 0.5 s")
    assert row["status"] == "done"
    assert abs(row["T1_err"]) <= 5.0 and abs(row["T2_err"]) <= 5.0


def test_the_non_minimum_phase_plant_is_tuned_with_ms_at_most_2():
    (row,) = _rows("non-minimum phase")
    assert row["status"] == "done" and row["Ms"] <= 2.0


def test_the_integrating_plant_is_named():
    (row,) = _rows("integrating")
    assert row["status"] == "error" and row["error"] == "plant_integrating"


def test_the_table_prints_every_run_and_its_verdict(capsys):
    assert cd.main(["--only", "integrating"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("| condition | run | status")
    assert len(out) == 3 and "plant_integrating" in out[2] and out[2].endswith("| met |")
    with pytest.raises(SystemExit):
        cd.main(["--only", "no such condition"])


def test_a_slow_drift_the_freeze_cannot_measure_ends_named_or_within_the_drift_target():
    # with 1 % noise or a 12-bit pv the 10 s freeze cannot measure 0.002 pv/s (0.02 pv is a
    # fifth of the noise, or one LSB): no target, but a done run must still be good
    rows = _rows("drift with noise") + _rows("drift with quantization")
    assert len(rows) == 2
    assert cd.target_met("drift with noise", rows[:1]) is None
    assert all(r["I"] <= 0.02 if r["status"] == "done" else r["error"] for r in rows)
