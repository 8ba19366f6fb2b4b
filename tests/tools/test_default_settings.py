"""tools/default_settings.py: the tuner's defaults on processes from 0.1 s to 1000 s."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("default_settings",
                                               ROOT / "tools" / "default_settings.py")
ds = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ds)


def test_every_shape_time_constant_and_noise_level_is_a_case():
    cases = ds.cases()
    assert len(cases) == len(ds.SHAPES) * len(ds.TIME_CONSTANTS) * len(ds.NOISE)
    assert len(set(cases)) == len(cases)


def test_the_scan_is_tar_over_120_and_at_most_a_fifth_of_the_dead_time():
    assert ds.sample_time([10.0, 10.0], 0.0) == pytest.approx(20.0 / 120.0)
    assert ds.sample_time([10.0], 10.0) == pytest.approx(20.0 / 120.0)
    assert ds.sample_time([10.0, 10.0], 0.5) == pytest.approx(0.1)


def test_a_done_run_reports_its_index_against_the_target_and_its_ms():
    row = ds.run_case(("e^-Ts/(Ts+1)", 10.0, 0.0))
    assert row["status"] == "done" and row["error"] == ""
    assert row["index_ok"] is True and row["I"] < 0.005
    assert 1.0 < row["Ms"] <= ds.MS_MAX


def test_the_table_shows_the_recommended_timeout_of_an_error():
    rows = [{"shape": "1/(Ts+1)^4", "T": 1000.0, "noise": 0.0, "h": 33.3333, "status": "error",
             "error": "no_steady_state", "recommended_pretest_timeout": 7200.0, "I": None,
             "index_ok": None, "Ms": None}]
    assert ("| 1/(Ts+1)^4 | 1000 | 0 | 33.33 | error | no_steady_state | 7200 |  |  |  |"
            in ds.markdown(rows))
