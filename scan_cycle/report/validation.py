"""Model validation from the test's own data.

The recorded cv of the trace is replayed through each candidate model (closed form, refined,
critically damped), exactly discretised at the scan period, from the operating point
(u0 = cv[0], y0 = pv[0]: the loop starts settled), in the scan order of the loop (pv[k] is read
before cv[k] acts). The model output y_m is compared with the recorded pv = y:

    fit % = 100 (1 - ||y - y_m|| / ||y - mean y||)        (100 % is a perfect replay)
    NRMSE = rms(y - y_m) / (max y - min y)

The best candidate is the one with the highest fit.
"""

import math

import numpy as np

from plant_sim.kernel import simulate
from plant_sim.model import PlantError, PlantSpec, discretize
from plant_sim.quality import sopdt
from scan_cycle.experiment import ExperimentResult

CANDIDATES = ("closed_form", "refined", "record_fit", "critical")


def candidate_models(x: ExperimentResult) -> dict[str, PlantSpec]:
    """The models of the result as plant specs (missing ones left out)."""
    r = x.result
    out = {}
    for name, m in (("closed_form", r.model_closed_form), ("refined", r.model_refined),
                    ("record_fit", r.model_record_fit)):
        if m is not None and m.a is not None and m.b is not None and m.K is not None:
            try:
                out[name] = sopdt(m.K, m.theta, a=m.a, b=m.b)
            except PlantError:
                pass
    c = r.model_critical
    if c is not None and None not in (c["K"], c["theta_c"], c["Tm"]):
        try:
            out["critical"] = sopdt(c["K"], c["theta_c"], T1=c["Tm"], T2=c["Tm"])
        except PlantError:
            pass
    return out


def replay(spec: PlantSpec, h: float, cv: np.ndarray, pv0: float) -> np.ndarray:
    """Model output for the recorded cv from the operating point (cv[0], pv0)."""
    cv = np.asarray(cv, dtype=np.float64)
    u0 = float(cv[0])
    return pv0 + simulate(discretize(spec, h), cv - u0)


def fit_scores(y: np.ndarray, y_m: np.ndarray) -> dict:
    """{"fit_percent", "nrmse"} of a model output y_m against the record y."""
    e = np.linalg.norm(y - y_m)
    spread = np.linalg.norm(y - np.mean(y))
    span = float(np.max(y) - np.min(y))
    fit = 100.0 * (1.0 - e / spread) if spread > 0.0 else math.nan
    nrmse = float(np.sqrt(np.mean((y - y_m) ** 2)) / span) if span > 0.0 else math.nan
    return {"fit_percent": float(fit), "nrmse": nrmse}


def validate(x: ExperimentResult) -> dict:
    """{"models": {name: {fit_percent, nrmse}}, "best": name or None} for the trace of x
    (no models when it ran without a trace)."""
    tr = x.trace
    h = x.config.scan.sample_time
    out = {}
    if tr is not None and len(tr) >= 2:
        for name, spec in candidate_models(x).items():
            out[name] = fit_scores(tr.pv, replay(spec, h, tr.cv, float(tr.pv[0])))
    scored = [(v["fit_percent"], k) for k, v in out.items() if math.isfinite(v["fit_percent"])]
    out = {k: {n: (s if math.isfinite(s) else None) for n, s in v.items()} for k, v in out.items()}
    return {"models": out, "best": max(scored)[1] if scored else None,
            "method": "recorded cv replayed through each model from the operating point"}


def summary_lines(v: dict) -> list[str]:
    if not v["models"]:
        return ["Validation on the recorded test: no model"]
    lines = ["Validation on the recorded test (cv replayed through the model, pv compared):"]
    for name, s in v["models"].items():
        mark = "  <- best" if name == v["best"] else ""
        if s["fit_percent"] is None:
            lines.append(f"  {name:<12} n/a (pv did not move)")
            continue
        lines.append(f"  {name:<12} fit {s['fit_percent']:.3f} %   NRMSE {s['nrmse']:.3g}{mark}")
    return lines
