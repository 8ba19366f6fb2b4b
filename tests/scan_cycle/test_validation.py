"""Model validation from the test's own data: replay of the recorded cv through the models."""

import numpy as np
import pytest

from plant_sim.model import PlantSpec
from plant_sim.quality import sopdt
from scan_cycle.report.validation import fit_scores, replay, summary_lines, validate


def test_fit_scores_by_hand():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert fit_scores(y, y) == {"fit_percent": 100.0, "nrmse": 0.0}
    s = fit_scores(y, np.full(4, 1.5))  # the mean: fit 0 %
    assert s["fit_percent"] == pytest.approx(0.0, abs=1e-12)
    assert s["nrmse"] == pytest.approx(np.sqrt(np.mean((y - 1.5) ** 2)) / 3.0)


def test_replay_of_a_known_plant_from_the_operating_point():
    # a step of the input by 0.5 at k = 10 on 2 e^-0.05s/(s+1), operating point u0 = 3, y0 = 6
    spec = PlantSpec((2.0,), (1.0, 1.0), 0.05)
    h = 0.01
    cv = np.full(500, 3.0)
    cv[10:] = 3.5
    y = replay(spec, h, cv, 6.0)
    k = np.arange(500)
    t_on = 10 * h + 0.05  # ZOH: cv[10] holds from t = 10 h, plus the dead time
    expect = 6.0 + np.where(k * h >= t_on, 1.0 * (1 - np.exp(-(k * h - t_on))), 0.0)
    assert np.allclose(y, expect, atol=1e-9)


@pytest.mark.slow
def test_validate_plant1_run_agrees_with_the_blocks_choice():
    from scan_cycle.config import load_config
    from scan_cycle.experiment import run_experiment

    x = run_experiment(load_config(None))
    v = validate(x)
    # (no refined model: the record needed no second experiment)
    assert set(v["models"]) == {"closed_form", "record_fit", "critical"}
    # the model the block chose on its (block-mean) record replays the record, exactly at the
    # scan period, as well as the best candidate does, to the record's resolution
    chosen = v["models"][x.result.model_used]
    assert chosen["fit_percent"] >= v["models"][v["best"]]["fit_percent"] - 1e-3
    assert chosen["nrmse"] < 1e-5
    assert v["models"]["record_fit"]["fit_percent"] > 99.9
    assert v["models"]["critical"]["fit_percent"] < v["models"]["closed_form"]["fit_percent"]
    # the true plant replays the record exactly (noise-free simulation)
    true = replay(sopdt(2.0, 3.0, a=20.0, b=12.0), 0.01, x.trace.cv, x.trace.pv[0])
    assert fit_scores(x.trace.pv, true)["fit_percent"] > 99.999999
    text = "\n".join(summary_lines(v))
    assert "record_fit" in text and "<- best" in text


@pytest.mark.slow
def test_validation_in_json_and_summary():
    import json

    from scan_cycle.config import load_config
    from scan_cycle.experiment import run_experiment
    from scan_cycle.report.result import summary, to_json_dict

    x = run_experiment(load_config(None))
    d = json.loads(json.dumps(to_json_dict(x), allow_nan=False))
    assert d["validation"]["best"] in ("refined", "record_fit")
    assert d["model_used"] == "record_fit"
    assert set(d["validation"]["models"]["critical"]) == {"fit_percent", "nrmse"}
    assert "Validation on the recorded test" in summary(x)


@pytest.mark.slow
def test_a_run_without_a_trace_reports_no_validation_rather_than_failing():
    from scan_cycle.config import load_config
    from scan_cycle.experiment import run_experiment
    from scan_cycle.report.result import summary, to_json_dict

    x = run_experiment(load_config(None), trace=False)
    d = to_json_dict(x)
    assert d["status"] == "done"
    assert d["validation"]["models"] == {} and d["validation"]["best"] is None
    assert "Validation on the recorded test: no model" in summary(x, d)
