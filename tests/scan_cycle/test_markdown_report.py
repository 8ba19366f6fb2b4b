"""The Markdown report: the tables of the run and links to figures that exist."""

import json
import re

import pytest

from scan_cycle.cli import main

pytestmark = pytest.mark.slow


def test_report_holds_the_summary_tables_and_the_figures(tmp_path, capsys):
    report, result = tmp_path / "run.md", tmp_path / "run.json"
    assert main(["run", "--report", str(report), "--json", str(result)]) == 0
    text = report.read_text()
    d = json.loads(result.read_text())
    assert text.startswith("# Autotune report: 2 e^-3s / (20 s^2 + 12 s + 1)")
    assert "Status: **done**" in text
    assert f"| K | {d['measurements']['K']:.6g} |" in text
    r = d["model_record_fit"]
    row = f"| record fit | {r['K']:.6g} | {r['theta']:.6g} | {r['T1']:.6g} | {r['T2']:.6g} |"
    assert row in text
    assert f"Kp {d['pid']['Kp']:.6g}, Ti {d['pid']['Ti']:.6g} s" in text
    for p in d["phases"]:
        assert f"| {p['phase']} | {p['start_s']:.2f} | {p['duration_s']:.2f} |" in text
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(links) == 4
    for link in links:
        png = report.parent / link
        assert png.is_file() and png.stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out
