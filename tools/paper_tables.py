"""The paper's Table 1 recomputed, and its Figures 4-8 redrawn from our own runs.

    python tools/paper_tables.py [--out DIR]

Table 1 (plant 2, e^-2s/((10s+1)(s+1))): the five published models (docs/method.md 8.3) with their
index I (``plant_sim.quality.quality_index``: integral of |y_plant - y_model| over 10 S for
unit steps, divided by S = 11 s), and the model of a full simulated ``autotune run`` on
configs/plant2.toml in the paper's sequence (``profile = "paper"``), printed as Markdown.
With --out DIR, PNG figures like the paper's: fig4 step responses of plant 1 and its models,
fig5 plant 3, fig6 plant 4, fig7 the Nyquist plot of plant 2 and selected models, fig8
plant 1 with the robustness-case models.
"""

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from plant_sim.model import PlantSpec  # noqa: E402
from plant_sim.quality import lag_sum, quality_index, sopdt, step_response  # noqa: E402
from scan_cycle.config import load_config  # noqa: E402
from scan_cycle.experiment import run_experiment  # noqa: E402

CONFIGS = ROOT / "configs"
PLANT2 = PlantSpec.from_factored(1.0, lags=(10.0, 1.0), delay=2.0)


def paper_run(n: int):
    """The autotune of configs/plant{n}.toml in the paper's sequence: every phase runs, as in
    the paper whose tables and figures this redraws."""
    cfg = load_config(CONFIGS / f"plant{n}.toml")
    return run_experiment(dataclasses.replace(
        cfg, tuner=dataclasses.replace(cfg.tuner, profile="paper")))

# (name, K, theta, T1, T2, I as published): Table 1 (docs/method.md 8.3)
PUBLISHED = (
    ("Ramakrishnan-Chidambaram", 1.05, 1.814, 1.217, 9.766, 0.4603),
    ("Li-Eskinat-Luyben", 0.853, 2.0, 1.15, 7.416, 1.122),
    ("Bajarangbali-Majhi-Pandey", 0.9923, 2.0, 1.0105, 9.899, 0.05974),
    ("Shen-Wu-Yu", 0.998, 2.0, 1.044, 9.14, 0.07201),
    ("Kula (paper)", 0.996, 2.01, 0.992, 9.775, 0.03274),
)

# the paper's models of the other plants (docs/method.md 8.3)
PAPER_PLANT1 = sopdt(1.995, 3.01, T1=10.002, T2=1.982)
PAPER_PLANT1_CRITICAL = sopdt(1.995, 2.467, T1=4.986, T2=4.986)
PAPER_PLANT3 = sopdt(0.37, 4.48, a=11.4, b=6.42)
PAPER_PLANT4 = sopdt(1.486, 6.1, a=95.68, b=18.52)
ROBUST_CASE1 = sopdt(1.8, 3.6, a=3.01, b=11.19)  # as printed (docs/method.md 10: not reproducible)
ROBUST_CASE2 = sopdt(2.2, 2.4, a=57.47, b=13.47)


def published_rows() -> list[dict]:
    """The published models of Table 1 with our recomputed index I."""
    rows = []
    for name, K, theta, T1, T2, paper in PUBLISHED:
        index = quality_index(PLANT2, sopdt(K, theta, T1=T1, T2=T2))
        rows.append({"model": name, "K": K, "theta": theta, "T1": T1, "T2": T2,
                     "I": index, "I_paper": paper})
    return rows


def our_row(x=None) -> dict:
    """The model of a full simulated autotune on configs/plant2.toml (paper_run), with its
    index I."""
    if x is None:
        x = paper_run(2)
    m = x.result.model
    t1, t2 = sorted((m.T1, m.T2))
    return {"model": "this autotuner (simulated run)", "K": m.K, "theta": m.theta, "T1": t1,
            "T2": t2, "I": x.quality["model"], "I_paper": None}


def table1_markdown(rows: list[dict]) -> str:
    lines = ["Table 1 (plant 2: e^-2s / ((10s+1)(s+1)); I of docs/method.md, S = 11 s, Tend 110 s)",
             "", "| model | K | theta [s] | T1 [s] | T2 [s] | I (recomputed) | I (paper) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = "" if r["I_paper"] is None else f"{r['I_paper']:.4g}"
        lines.append(f"| {r['model']} | {r['K']:.6g} | {r['theta']:.6g} | {r['T1']:.6g} | "
                     f"{r['T2']:.6g} | {r['I']:.4g} | {paper} |")
    return "\n".join(lines)


def frequency_response(spec: PlantSpec, w: np.ndarray) -> np.ndarray:
    s = 1j * np.asarray(w)
    return np.polyval(spec.num, s) / np.polyval(spec.den, s) * np.exp(-spec.delay * s)


def _model_spec(m) -> PlantSpec:
    return sopdt(m.K, m.theta, a=m.a, b=m.b)


def _critical_spec(c: dict) -> PlantSpec:
    return sopdt(c["K"], c["theta_c"], T1=c["Tm"], T2=c["Tm"])


def _step_figure(title, plant, models, t_end):
    import matplotlib.pyplot as plt

    t = np.linspace(0.0, t_end, 2001)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.plot(t, step_response(plant, t), "k", lw=2.2, label=f"plant {plant.describe()}")
    for label, spec, style in models:
        ax.plot(t, step_response(spec, t), style, lw=1.2, label=f"{label}: {spec.describe()}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("y (unit step)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return fig


def figures(runs: dict) -> dict:
    """The figures as {file name: matplotlib Figure}; runs maps plant number to experiment."""
    import matplotlib.pyplot as plt

    figs = {}
    r1 = runs[1].result
    p1 = runs[1].config.plant
    models1 = [("refined (ours)", _model_spec(r1.model_refined), "r--"),
               ("closed form (ours)", _model_spec(r1.model_closed_form), "b:"),
               ("critically damped (ours)", _critical_spec(r1.model_critical), "g-."),
               ("paper", PAPER_PLANT1, "m--"),
               ("paper, critically damped", PAPER_PLANT1_CRITICAL, "c:")]
    figs["fig4_plant1_steps.png"] = _step_figure(
        "Fig. 4: plant 1 and its models", p1, models1, 10 * lag_sum(p1) / 2)
    for n, fig_no, paper in ((3, 5, PAPER_PLANT3), (4, 6, PAPER_PLANT4)):
        r, p = runs[n].result, runs[n].config.plant
        models = [("ours", _model_spec(r.model), "r--"), ("paper", paper, "m:"),
                  ("critically damped (ours)", _critical_spec(r.model_critical), "g-.")]
        figs[f"fig{fig_no}_plant{n}_steps.png"] = _step_figure(
            f"Fig. {fig_no}: plant {n} and its models", p, models, 10 * lag_sum(p) / 2)
    # Fig. 7: Nyquist of plant 2 and selected models of Table 1
    w = np.logspace(-3, np.log10(2.0), 3000)
    fig, ax = plt.subplots(figsize=(6, 5.5))
    g = frequency_response(PLANT2, w)
    ax.plot(g.real, g.imag, "k", lw=2.2, label="plant 2")
    selected = [(PUBLISHED[0], "b--"), (PUBLISHED[1], "g-."), (PUBLISHED[4], "m:")]
    for (name, K, theta, T1, T2, _), style in selected:
        gm = frequency_response(sopdt(K, theta, T1=T1, T2=T2), w)
        ax.plot(gm.real, gm.imag, style, lw=1.2, label=name)
    gm = frequency_response(_model_spec(runs[2].result.model), w)
    ax.plot(gm.real, gm.imag, "r--", lw=1.0, label="this autotuner")
    ax.plot([-1.0 / 7.071899], [0.0], "kx", label="plant ultimate point")
    ax.set_xlabel("Re G(jw)")
    ax.set_ylabel("Im G(jw)")
    ax.set_title("Fig. 7: Nyquist plot of plant 2 and selected models")
    ax.grid(True, alpha=0.3)
    ax.axis("equal")
    ax.legend(fontsize=7)
    fig.tight_layout()
    figs["fig7_plant2_nyquist.png"] = fig
    robust = [("case 1 (K x0.9, theta, w1, w2 x1.2), as printed", ROBUST_CASE1, "b--"),
              ("case 2 (K x1.1, theta, w1, w2 x0.8)", ROBUST_CASE2, "g-."),
              ("paper nominal", PAPER_PLANT1, "m:")]
    figs["fig8_plant1_robustness.png"] = _step_figure(
        "Fig. 8: plant 1 and the robustness-case models", p1, robust, 10 * lag_sum(p1) / 2)
    return figs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", metavar="DIR", help="also write the figures (PNG) to DIR")
    args = ap.parse_args(argv)
    runs = {2: paper_run(2)}
    rows = published_rows() + [our_row(runs[2])]
    print(table1_markdown(rows))
    ours = rows[-1]["I"]
    print(f"\nOur I = {ours:.4g}: {0.03274 / ours:.1f} times better than the paper's 0.03274")
    if args.out:
        try:
            import matplotlib
        except ImportError:
            print("paper_tables: error: --out needs matplotlib: pip install "
                  "'relay-autotuner[plot]'", file=sys.stderr)
            return 2
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for n in (1, 3, 4):
            runs[n] = paper_run(n)
        for name, fig in figures(runs).items():
            fig.savefig(out / name, dpi=110)
            plt.close(fig)
            print(f"wrote {out / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
