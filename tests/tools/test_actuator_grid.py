"""tools/actuator_grid.py: slew limits and backlash of the simulated actuator, declared to the
block or not, and the summary of what the block did with them."""

import importlib.util
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("actuator_grid",
                                               ROOT / "tools" / "actuator_grid.py")
ag = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ag)


def test_the_grid_covers_every_process_delay_and_limit_declared_and_not():
    cases = ag.cases()
    assert len(cases) == len(ag.PROCESSES) * len(ag.DELAYS) * len(ag.LIMITS) * 2
    assert len(set(cases)) == len(cases)


def test_a_declared_slew_too_slow_for_the_relay_is_actuator_limited():
    row = ag.run_case(("2/(10s+1)", 0.5, "rate_limit", 1.0, True))
    assert row["status"] == "error" and row["error"] == "actuator_limited"
    assert row["Ms"] is None


def test_a_done_run_reports_the_ms_of_its_pid_on_the_process():
    row = ag.run_case(("2/(10s+1)", 2.0, "rate_limit", 20.0, False))
    assert row["status"] == "done"
    assert 1.0 < row["Ms"] <= ag.MS_MAX


@pytest.mark.parametrize("delay", [0.0, 0.2])
def test_an_undeclared_slew_before_a_lead_leaves_a_stable_loop(delay):
    # the slew gives relay 1 its -180 deg point and the SOPDT model of that record falls off
    # as 1/w^2 above it, the lead process as 1/w: settings that cross over above w1 were
    # unstable on the process at both dead times (sensitivity.band_gain)
    row = ag.run_case(("2(4s+1)/(10s+1)^2", delay, "rate_limit", 5.0, False))
    assert row["status"] == "done"
    assert row["Ms"] <= ag.MS_MAX


def test_the_summary_counts_errors_high_ms_and_unstable_runs():
    def row(status, error="", ms=None, declared=False):
        return {"process": "p", "delay": 0.0, "limit": "backlash 2", "declared": declared,
                "status": status, "error": error, "Ms": ms}

    rows = [row("done", ms=1.5), row("done", ms=2.5), row("done", ms=math.inf),
            row("error", "actuator_limited"), row("error", "actuator_limited"),
            row("done", ms=1.2, declared=True)]
    undeclared, declared = ag.summary(rows)
    assert undeclared == {"limit": "backlash 2", "declared": False, "runs": 5, "done": 3,
                          "errors": "actuator_limited: 2", "above": 2, "unstable": 1,
                          "ms_max": 2.5}
    assert declared["runs"] == 1 and declared["above"] == 0 and declared["ms_max"] == 1.2
    table = ag.markdown(rows)
    assert "| backlash 2 | no | 5 | 3 | actuator_limited: 2 | 2 | 1 | 2.50 |" in table
