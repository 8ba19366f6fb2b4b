"""tools/plant_family.py: plant selection, the summary's statistics and targets, the command."""

import csv
import importlib.util
import math
from pathlib import Path

import pytest

from plant_sim.family import COUNTS, FAMILIES

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("plant_family", ROOT / "tools" / "plant_family.py")
pf = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pf)


def _row(family="fopdt", noise=0.0, status="done", I_ar=0.001, I_best=0.001, stable=True,
         Ms=1.6, test_Tu=15.0, error=""):
    r = dict.fromkeys(pf.COLUMNS, math.nan)
    r.update(plant=f"{family}-x", family=family, noise_fraction=noise, status=status,
             error=error, warnings="", I_ar=I_ar, I_best=I_best, stable=stable, Ms=Ms,
             test_Tu=test_Tu)
    if status != "done":
        r.update(I_ar=math.nan, stable="", Ms=math.nan)
    return r


def test_subset_spreads_over_each_family():
    plants = pf.select_plants(subset=3)
    assert len(plants) == 3 * len(FAMILIES)
    names = [p.name for p in plants]
    assert names[:3] == ["fopdt-01", "fopdt-31", "fopdt-60"]
    assert names[-1] == f"underdamped-{COUNTS['underdamped']}"
    assert [p.name for p in pf.select_plants(families=("lag",), subset=100)] == [
        f"lag-{i:02d}" for i in range(1, 36)]
    assert len(pf.select_plants()) == sum(COUNTS.values())


def test_index_target_and_its_ratio():
    assert pf.index_ok(_row(I_ar=0.025, I_best=0.01))  # 2 * 0.01 + 0.005
    assert not pf.index_ok(_row(I_ar=0.0251, I_best=0.01))
    assert pf.index_ok(_row(noise=0.01, I_ar=0.03, I_best=0.01))  # 2 * 0.01 + 0.01
    assert not pf.index_ok(_row(I_ar=math.nan))
    assert pf.excess_ratio(_row(I_ar=0.025, I_best=0.01)) == pytest.approx(2.0)
    assert pf.excess_ratio(_row(I_ar=0.005, I_best=1e-12)) == pytest.approx(2.0)


def test_group_summary_counts_and_passes():
    rows = [_row(test_Tu=t) for t in (10.0, 12.0, 14.0, 16.0, 18.0)] * 20  # 100 done
    s = pf.group_summary(rows)
    assert s["done_pct"] == 100.0 and s["index_ok"] == 100 and s["stable"] == 100
    assert s["length_median"] == 14.0 and s["Ms_max"] == 1.6
    assert s["pass"] == {"done": True, "robust": True, "index": True, "length": True,
                         "all": True}
    # one error in 100 passes noise-free (99 %), two do not
    s = pf.group_summary(rows[:99] + [_row(status="error", error="no_oscillation")])
    assert s["pass"]["done"] and s["errors"] == {"no_oscillation": 1}
    s = pf.group_summary(rows[:98] + [_row(status="error", error="a")] * 2)
    assert not s["pass"]["done"] and not s["pass"]["all"]
    # 97 % is enough at 1 % noise
    noisy = [dict(r, noise_fraction=0.01) for r in rows[:97]]
    s = pf.group_summary(noisy + [_row(noise=0.01, status="error", error="x")] * 3)
    assert s["pass"]["done"]
    # an unstable loop or one Ms above 2 fails robustness
    s = pf.group_summary(rows[:99] + [_row(stable=False, Ms=math.inf)])
    assert not s["pass"]["robust"] and s["Ms_max"] == math.inf and s["stable"] == 99
    assert not pf.group_summary(rows[:99] + [_row(Ms=2.01)])["pass"]["robust"]
    # the length targets: the median and the 90th percentile
    assert not pf.group_summary([_row(test_Tu=21.0)] * 10)["pass"]["length"]
    long_tail = [_row(test_Tu=10.0)] * 8 + [_row(test_Tu=40.0)] * 2
    s = pf.group_summary(long_tail)
    assert s["length_median"] == 10.0 and s["length_p90"] == 40.0 and not s["pass"]["length"]
    # nothing done: every target fails
    s = pf.group_summary([_row(status="error", error="no_response")])
    assert not any(s["pass"].values())


def test_time_split_takes_the_medians_of_all_done_runs_and_of_the_longest_tenth():
    rows = []
    for i in range(10):  # tests of 10 ... 100 Tu, half pretest, the rest relay1 and relay2
        t = 10.0 * (i + 1)
        r = _row(test_Tu=t)
        r.update(freeze_Tu=0.0, pretest_Tu=0.5 * t, relay1_Tu=0.2 * t, relay2_Tu=0.3 * t,
                 rest_Tu=0.0)
        rows.append(r)
    rows.append(_row(status="error", error="no_response"))  # not done: left out
    (done, longest), = pf.time_split(rows).values()
    assert done[:3] == ("done", "10", "55") and done[4] == "27.5"  # pretest median
    # the 90th percentile is 91 Tu: only the 100 Tu run is in the longest tenth
    assert longest[:5] == ("longest tenth", "1", "100", "0", "50")
    text = pf.format_text(pf.summarize(rows), pf.time_split(rows))
    assert "where the test's time goes" in text and "longest tenth" in text
    md = pf.format_markdown(pf.summarize(rows), "", pf.time_split(rows))
    assert "| longest tenth | 1 | 100 | 0 | 50 | 20 | 30 | 0 |" in md


def test_summary_by_noise_and_family_and_the_tables():
    rows = [_row("fopdt"), _row("lag", I_ar=0.5), _row("fopdt", noise=0.01),
            _row("lag", noise=0.01, status="error", error="not_converging")]
    s = pf.summarize(rows)
    assert list(s) == [0.0, 0.01]
    assert list(s[0.0]) == ["fopdt", "lag", "all"]
    assert s[0.0]["all"]["plants"] == 2 and s[0.01]["all"]["done"] == 1
    assert s[0.0]["lag"]["pass"]["index"] is False and s[0.0]["fopdt"]["pass"]["all"]
    text = pf.format_text(s)
    assert "noise-free" in text and "white noise 1 % of |K B|" in text
    assert "not_converging 1" in text and text.count("PASS") == 2  # fopdt at both levels
    md = pf.format_markdown(s, "head")
    assert md.startswith("head") and md.count("| fopdt |") == 2
    assert md.count("\n|---") == 2


def test_bad_arguments_exit_2(capsys):
    for argv in (["--families", "fopdt,nope"], ["--workers", "0"], ["--noise", "x"],
                 ["--noise", "-0.1"]):
        with pytest.raises(SystemExit) as exc:
            pf.parse_args(argv)
        assert exc.value.code == 2
    assert pf.main(["--csv", "/no/such/dir/x.csv"]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.slow
def test_command_on_two_plants_writes_csv_and_markdown(tmp_path, capsys):
    """Two sopdt plants, noise-free, on two workers: the table, one CSV row per plant and
    noise level, the Markdown; the rows equal a run on one worker."""
    csv_path, md_path = tmp_path / "rows.csv", tmp_path / "table.md"
    argv = ["--families", "sopdt", "--subset", "2", "--noise", "0", "--no-progress"]
    assert pf.main([*argv, "--workers", "2", "--csv", str(csv_path),
                    "--markdown", str(md_path)]) == 0
    out = capsys.readouterr().out
    assert "2 plants x 1 noise levels, seed 1, short profile, on 2 worker(s)" in out
    assert "| sopdt |" in md_path.read_text() and "sopdt " in out
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["plant"] for r in rows] == ["sopdt-01", "sopdt-60"]
    assert list(rows[0]) == list(pf.COLUMNS)
    one, _ = pf.run_family(pf.select_plants(families=("sopdt",), subset=2), (0.0,), 1,
                           progress=False)
    assert [r["status"] for r in one] == [r["status"] for r in rows]
    assert [repr(r["I_best"]) for r in one] == [r["I_best"] for r in rows]
