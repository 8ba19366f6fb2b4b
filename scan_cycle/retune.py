"""Retune without retesting: PID settings from a saved result, and their predicted robustness.

``autotune tune RESULT.json --rule R [--tau-c X]`` reads the JSON of ``autotune run --json``
(its ``model``: K, theta, a, b and its ``measurements``: Ku1, omega1), computes the PID by the
same jitted rule the block uses (``autotuner.tuning.tune``, so the numbers equal the block's
for the same rule and tau_c, before the block's robustness guard: docs/method.md 7.6) and
predicts on the model

    G(s) = K e^{-theta s} / (a s^2 + b s + 1),
    C(s) = Kp (1 + 1/(Ti s) + Td s / (Td/N s + 1)),   N = 10 (the block's derivative filter),

whether the closed loop is stable and, if it is, the maximum sensitivity Ms, the gain and
phase margins (``plant_sim.robustness.loop_robustness``, python-control) and the IAE of a unit
load step at the plant input, simulated with the block's discrete PID on the exactly
discretised model. An unstable loop has none of these figures (Ms inf, the rest None).
"""

import json
import math
from pathlib import Path

import numpy as np

from autotuner.jit import jit
from autotuner.pid import pid_step
from autotuner.records import PID_STATE, new_record
from autotuner.settings import PidSettings
from autotuner.tuning import RULE_NAMES, RULE_ZN, tune
from plant_sim.kernel import plant_advance, plant_output
from plant_sim.model import DiscretePlant, PlantError, discretize
from plant_sim.quality import sopdt
from scan_cycle.textfile import UnreadableInput, read_text

MAX_STEPS = 1e7
"""Scans of the load-step simulation (and of the model's dead time) at most: its buffers
then stay within some 250 MB."""
DERIV_FILTER = 10.0


class RetuneError(ValueError):
    """A result file or a retune request that cannot be used; the message is one line."""


def load_result(path: str | Path) -> dict:
    """The result dict of ``autotune run --json``, checked: a model to tune from is present."""
    path = Path(path)
    try:
        text = read_text(path)
    except UnreadableInput as exc:
        raise RetuneError(f"{path}: {exc}") from None
    try:
        d = json.loads(text)
    except (json.JSONDecodeError, RecursionError):  # RecursionError: nested too deep
        raise RetuneError(f"{path}: not a result JSON (not valid JSON)") from None
    keys = ("status", "model", "measurements", "pid")
    if not isinstance(d, dict) or not all(k in d for k in keys):
        raise RetuneError(f"{path}: not a result JSON of 'autotune run --json'")
    if d["status"] != "done":
        e = d.get("error") or {}
        name = e.get("name", "unknown") if isinstance(e, dict) else "unknown"
        raise RetuneError(f"{path}: the test ended with status {d['status']} ({name}): no model")
    m = d["model"]
    if not isinstance(m, dict) or not all(_finite(m.get(k)) for k in ("K", "theta", "a", "b")):
        raise RetuneError(f"{path}: the result has no complete model (K, theta, a, b)")
    if not isinstance(d["measurements"], dict):
        raise RetuneError(f"{path}: not a result JSON (measurements missing)")
    if not isinstance(d["pid"], dict):
        raise RetuneError(f"{path}: not a result JSON (pid is not an object)")
    e = d.get("experiment") or {}
    h = e.get("sample_time") if isinstance(e, dict) else "experiment not an object"
    if h is not None and not (_finite(h) and h > 0.0):
        raise RetuneError(f"{path}: not a result JSON (experiment.sample_time is not a "
                          f"number > 0)")
    return d


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def pid_from_result(d: dict, rule: str, tau_c: float) -> tuple[float, float, float]:
    """(Kp, Ti, Td) by ``rule`` for the result's model, exactly as the block's tune phase."""
    if rule not in RULE_NAMES:
        raise RetuneError(f"unknown rule {rule!r}; choose one of {', '.join(RULE_NAMES)}")
    if not (_finite(tau_c) and tau_c >= 0.0):
        raise RetuneError(f"--tau-c must be a finite number >= 0, got {tau_c!r}")
    m, meas = d["model"], d["measurements"]
    code = RULE_NAMES.index(rule)
    ku, w1 = meas.get("Ku1"), meas.get("omega1")
    if code == RULE_ZN and not (_finite(ku) and _finite(w1) and w1 > 0.0):
        raise RetuneError("rule zn needs the measurements Ku1 and omega1 > 0")
    ku = float(ku) if _finite(ku) else math.nan
    tu = 2.0 * math.pi / float(w1) if _finite(w1) and w1 != 0.0 else math.nan
    kp, ti, td = tune(code, float(m["K"]), float(m["theta"]), float(m["a"]), float(m["b"]),
                      float(tau_c), ku, tu)
    if not (math.isfinite(kp) and math.isfinite(ti) and math.isfinite(td)):
        raise RetuneError(f"rule {rule} gives no valid PID for this model")
    return float(kp), float(ti), float(td)


def pid_record(kp, ti, td, n=DERIV_FILTER):
    """PID parameter record without output limits (a linear loop)."""
    return PidSettings(kp=kp, ti=ti, td=td, deriv_filter=n, out_min=-1e300,
                       out_max=1e300).to_record()


@jit
def _closed_loop(pp, ps, ad, b_early, b_late, c, d, delay_samples, has_fraction, x, ring, head,
                 sp, load, h, y, u):
    p = pp[0]
    s = ps[0]
    for k in range(sp.shape[0]):
        pv = plant_output(c, d, delay_samples, has_fraction, x, ring, head)
        cv = pid_step(p, s, sp[k], pv, h)
        y[k] = pv
        u[k] = cv
        plant_advance(ad, b_early, b_late, delay_samples, x, ring, head, cv + load[k])


def closed_loop(dplant: DiscretePlant, pp: np.ndarray, sp: np.ndarray, load: np.ndarray):
    """(pv, cv) of the loop with the block's discrete PID on ``dplant`` from rest at 0 (deviation
    variables): setpoint ``sp[k]`` and load ``load[k]`` added to the plant input, per scan."""
    sp = np.ascontiguousarray(sp, dtype=np.float64)
    load = np.ascontiguousarray(np.broadcast_to(load, sp.shape), dtype=np.float64)
    ps = new_record(PID_STATE)
    ps[0]["initialized"] = 1
    ps[0]["pv_prev"] = 0.0
    y, u = np.empty_like(sp), np.empty_like(sp)
    _closed_loop(pp, ps, *dplant.kernel_args(dplant.new_state(0.0)), sp, load,
                 dplant.sample_time, y, u)
    return y, u


def load_step_iae(K, theta, a, b, kp, ti, td, h, t_end=None, n=DERIV_FILTER) -> float:
    """IAE = int |y| dt of a unit load step at the plant input at t = 0 (setpoint 0), on the
    model discretised exactly at sample time h, over t_end (default 10 (theta + b + Ti))."""
    if t_end is None:
        t_end = 10.0 * (theta + b + ti)
    if not (t_end / h <= MAX_STEPS and theta / h <= MAX_STEPS):
        raise RetuneError(f"the load step would be simulated over {t_end / h:.3g} scans of "
                          f"{h:g} s (dead time {theta / h:.3g} scans), more than {MAX_STEPS:g}: "
                          f"the model's time scales and the sample time are too far apart")
    steps = int(math.ceil(t_end / h))
    dplant = discretize(sopdt(K, theta, a=a, b=b), h)
    y, _ = closed_loop(dplant, pid_record(kp, ti, td, n), np.zeros(steps), 1.0)
    return float(np.sum(np.abs(y)) * h)


def robustness(K, theta, a, b, kp, ti, td, h, n=DERIV_FILTER) -> dict:
    """Stability, Ms, margins of the PID on the model and, when stable, the load-step IAE."""
    # python-control (and the matplotlib it loads) only here: the plots import this module
    from plant_sim.robustness import RobustnessError, loop_robustness

    try:
        out = loop_robustness([K], [a, b, 1.0], theta, kp, ti, td, n)
    except RobustnessError as exc:
        raise RetuneError(f"the loop cannot be analysed: {exc}") from None
    except (ArithmeticError, ValueError) as exc:  # a model far out (LinAlgError is a ValueError)
        raise RetuneError(f"the loop of this model cannot be analysed numerically ({exc}); "
                          f"K {K:g}, theta {theta:g} s, a {a:g} s^2, b {b:g} s") from None
    out["iae_load_step"] = load_step_iae(K, theta, a, b, kp, ti, td, h, n=n) if out[
        "stable"] else math.inf
    return out


def retune(d: dict, rule: str, tau_c: float | None = None, h: float | None = None) -> dict:
    """The PID by ``rule`` for the result ``d`` and its predicted robustness on the model.

    tau_c defaults to the one the run used (``pid.tau_c`` of the JSON, else 0: the rule's
    default); h to the experiment's sample time (else (theta + b)/1000)."""
    if tau_c is None:
        tau_c = d["pid"].get("tau_c", 0.0) if isinstance(d["pid"], dict) else 0.0
        if not (_finite(tau_c) and tau_c >= 0.0):
            raise RetuneError(f"the result's pid.tau_c must be a finite number >= 0, got "
                              f"{tau_c!r}")
    kp, ti, td = pid_from_result(d, rule, tau_c)
    m = d["model"]
    K, theta, a, b = (float(m[k]) for k in ("K", "theta", "a", "b"))
    if h is None:
        h = (d.get("experiment") or {}).get("sample_time") or (theta + b) / 1000.0
    try:
        rob = robustness(K, theta, a, b, kp, ti, td, float(h))
    except PlantError as exc:
        raise RetuneError(f"the model cannot be simulated: {exc}") from None
    return {"rule": rule, "tau_c": tau_c, "Kp": kp, "Ti": ti, "Td": td,
            "deriv_filter": DERIV_FILTER, "sample_time": float(h),
            "model": {"K": K, "theta": theta, "a": a, "b": b}, **rob}


def _g(v, fmt=".6g") -> str:
    return "inf" if v is None or not math.isfinite(v) else format(v, fmt)


def format_retune(r: dict) -> str:
    m = r["model"]
    tau = "default" if not r["tau_c"] else f"{r['tau_c']:g} s"
    lines = [
        f"Model: {m['K']:.6g} e^-{m['theta']:.6g}s / ({m['a']:.6g} s^2 + {m['b']:.6g} s + 1)",
        f"PID ({r['rule']}, tau_c {tau}, ideal form, derivative filter Td/{r['deriv_filter']:g}):",
        f"  Kp {r['Kp']:.10g}   Ti {r['Ti']:.10g} s   Td {r['Td']:.10g} s",
        "Predicted on the model:",
    ]
    if not r["stable"]:
        n = r["unstable_poles"]
        return "\n".join([*lines, f"  UNSTABLE closed loop ({n} pole{'s' * (n != 1)} in the right"
                           " half-plane): Ms, margins and load-step IAE not meaningful"])
    gm = r["gain_margin"]
    gm_db = "inf" if not math.isfinite(gm) else f"{20 * math.log10(gm):.2f} dB"
    return "\n".join([
        *lines,
        "  stable closed loop",
        f"  Ms {r['Ms']:.4g}   gain margin {_g(gm, '.4g')} ({gm_db})"
        f"   phase margin {_g(r['phase_margin_deg'], '.4g')} deg",
        f"  gain crossover {_g(r['gain_crossover'], '.4g')} rad/s"
        f"   phase crossover {_g(r['phase_crossover'], '.4g')} rad/s",
        f"  IAE of a unit load step at the plant input {r['iae_load_step']:.5g}"
        f" (h = {r['sample_time']:g} s)",
    ])
