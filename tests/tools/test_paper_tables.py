"""tools/paper_tables.py: Table 1 recomputed, our row, and the paper's figures redrawn."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("paper_tables", ROOT / "tools" / "paper_tables.py")
pt = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pt)


def _sig3(x):
    return float(f"{x:.3g}")


def test_published_rows_reproduce_to_3_significant_digits():
    rows = pt.published_rows()
    assert len(rows) == 5
    for r in rows:
        assert _sig3(r["I"]) == _sig3(r["I_paper"]), r
    md = pt.table1_markdown(rows)
    assert md.count("\n|") == 2 + 5 and "| Kula (paper) |" in md


@pytest.fixture(scope="module")
def runs():
    return {n: pt.paper_run(n) for n in (1, 2, 3, 4)}


@pytest.mark.slow
def test_our_row_ten_times_better(runs):
    row = pt.our_row(runs[2])
    assert row["I"] * 10 <= 0.03274
    assert row["K"] == pytest.approx(1.0, rel=1e-3) and row["T2"] == pytest.approx(10, rel=5e-3)


@pytest.mark.slow
def test_figures_hold_the_curves(runs, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image
    import matplotlib.pyplot as plt

    figs = pt.figures(runs)
    assert sorted(figs) == ["fig4_plant1_steps.png", "fig5_plant3_steps.png",
                            "fig6_plant4_steps.png", "fig7_plant2_nyquist.png",
                            "fig8_plant1_robustness.png"]
    lines = {"fig4_plant1_steps.png": 6, "fig5_plant3_steps.png": 4,
             "fig6_plant4_steps.png": 4, "fig7_plant2_nyquist.png": 6,
             "fig8_plant1_robustness.png": 4}
    for name, fig in figs.items():
        ax = fig.axes[0]
        assert len(ax.get_lines()) == lines[name], name
        assert len(ax.get_legend().get_texts()) == lines[name]
        assert ax.get_xlabel() and ax.get_ylabel()
        fig.savefig(tmp_path / name, dpi=50)
        plt.close(fig)
        img = matplotlib.image.imread(tmp_path / name)
        assert img.shape[0] > 150 and img.shape[1] > 250
        assert img[..., :3].std() > 0.05  # not blank
    # the plant's step response settles at its gain
    assert figs["fig4_plant1_steps.png"].axes[0].get_lines()[0].get_ydata()[-1] == pytest.approx(
        2.0, rel=1e-2)
