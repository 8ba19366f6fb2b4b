"""The block's outputs read back from its state record into plain Python values."""

import math
from dataclasses import asdict, dataclass

import numpy as np

from .enums import (
    CANDIDATE_NAMES,
    ERROR_MESSAGES,
    ERROR_NAMES,
    MODEL_FORM_NAMES,
    PHASE_NAMES,
    WARNING_MESSAGES,
    WARNING_NAMES,
    ModelForm,
    Phase,
)

THETA_SOURCES = ("pretest", "limit_cycle", "critical_cap", "step_fit")


def _num(x) -> float | None:
    """A float, or None for NaN (JSON has no NaN)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _alternative(st) -> dict | None:
    """The alternative model the settings were also held on, with the tuning model's gain
    (docs/method.md 7.6: a lag taken for dead time, or the step approximation held at the
    measured dead time); None without one."""
    theta, a, b = (float(v) for v in st["alternative"])
    if not math.isfinite(theta):
        return None
    return {"theta": theta, "a": a, "b": b}


def damped_form(a, b):
    """(T [s], xi [-]) with a s^2 + b s + 1 = T^2 s^2 + 2 xi T s + 1; nan if a or b <= 0.

    Plain Python: reading a result compiles or loads no kernel."""
    if not (math.isfinite(a) and math.isfinite(b)) or a <= 0.0 or b <= 0.0:
        return math.nan, math.nan
    t = math.sqrt(a)
    return t, b / (2.0 * t)


@dataclass(frozen=True)
class Model:
    """SOPDT model K e^{-theta s}/(a s^2 + b s + 1) = K e^{-theta s}/((T1 s+1)(T2 s+1))."""

    K: float | None
    theta: float | None
    T1: float | None
    T2: float | None
    a: float | None
    b: float | None
    form: str
    T: float | None  # sqrt(a) [s], damped form
    xi: float | None  # damping ratio b / (2 sqrt(a))

    @classmethod
    def from_ab(cls, K, theta, a, b, form) -> "Model":
        T, xi = damped_form(a, b)
        t1, t2 = math.nan, math.nan
        if form in (ModelForm.OVERDAMPED, ModelForm.CRITICAL):
            disc = max(b * b - 4.0 * a, 0.0)
            t1 = 0.5 * (b + math.sqrt(disc))
            t2 = a / t1
        return cls(
            _num(K),
            _num(theta),
            _num(t1),
            _num(t2),
            _num(a),
            _num(b),
            MODEL_FORM_NAMES[form],
            _num(T),
            _num(xi),
        )


@dataclass(frozen=True)
class TuneResult:
    """Everything the block reports after a test (times in s, frequencies in rad/s)."""

    status: str  # "done", "error" or "busy"
    error: dict | None  # {code, name, message}
    warnings: list
    measurements: dict
    model: Model | None  # the model used for tuning; None unless the test is done
    model_closed_form: Model | None
    model_refined: Model | None
    model_record_fit: Model | None  # fitted to the whole recorded test
    record_fit_source: str | None  # "record", or "gain_model_step": the SOPDT fitted to the
    # step of the gain model, with its gain (docs/method.md 5.4)
    model_critical: dict | None
    model_used: str | None  # the candidate tuned from (autotuner.enums.CANDIDATE_NAMES)
    candidates: dict | None  # {candidate: fit on the block's record [%] or None}
    theta_source: str | None  # where the closed-form and refined models' dead time came from
    refine_iterations: int
    pid: dict | None  # the new settings; None unless the test is done
    phases: list  # [{phase, start_s, duration_s, ultimate_periods}]
    test: dict  # {profile, skipped_phases, test_duration_s, ultimate_period_s, ultimate_periods,
    # max_pv_excursion, pretest_pv_excursion}

    def to_dict(self) -> dict:
        return asdict(self)


def read_result(state: np.ndarray, rule: str, tune_from_refined: bool,
                record_fit: bool = True, profile: str = "short") -> TuneResult:
    """Read a block state record (after a test) into a TuneResult.

    Only a test that is done hands back models and settings: after a fault (or while busy)
    they are None, and the measurements show what was measured."""
    st = state[0]
    error = None
    if st["error"]:
        code = int(st["error_id"])
        error = {"code": code, "name": ERROR_NAMES[code], "message": ERROR_MESSAGES[code]}
    status = "error" if error else ("done" if st["done"] else "busy")
    warnings = [
        {"code": bit, "name": WARNING_NAMES[bit], "message": WARNING_MESSAGES[bit]}
        for bit in WARNING_NAMES
        if int(st["warnings"]) & bit
    ]
    m = {
        k: _num(st[f])
        for k, f in (
            ("K", "K"),
            ("dead_time", "dead_time"),
            ("limit_cycle_delay", "limit_cycle_delay"),
            ("omega1", "omega1"),
            ("omega2", "omega2"),
            ("Ku1", "Ku1"),
            ("Ku2", "Ku2"),
            ("amplitude1", "amplitude1"),
            ("amplitude2", "amplitude2"),
            ("period1", "period1"),
            ("period2", "period2"),
            ("period1_relay", "period1_relay"),
            ("period2_relay", "period2_relay"),
            ("slope1", "slope1"),
            ("slope2", "slope2"),
            ("K_pretest", "K_pretest"),
            ("K_pretest_se", "K_pretest_se"),
            ("K_gain_model", "K_gain_model"),
            ("noise_std", "noise_std"),
            ("filter_scans", "filter_scans"),
            ("relay_delay", "relay_delay"),  # [scans] (autotuner.phases._delay_the_relay)
            ("relay2_delay", "relay2_delay"),
            ("load_compensation", "u_bias"),
            ("recommended_relay_amplitude", "recommended_amplitude"),
            ("recommended_sample_time", "recommended_sample_time"),
            ("recommended_pretest_timeout", "recommended_pretest_timeout"),
            ("max_pv_excursion", "max_excursion"),
            ("pretest_pv_excursion", "pretest_excursion"),
            ("pretest_residence_time", "step_tar"),
        )
    }
    done = status == "done"
    closed = refined = fitted = critical_model = used = None
    critical = used_name = candidates = theta_source = pid = None
    if done:
        if st["form"] != ModelForm.NONE:
            closed = Model.from_ab(st["K"], st["theta"], st["a"], st["b"], int(st["form"]))
        if st["refined"]:
            refined = Model.from_ab(st["K"], st["rtheta"], st["ra"], st["rb"], int(st["rform"]))
        if st["fitted"]:
            fitted = Model.from_ab(st["fK"], st["ftheta"], st["fa"], st["fb"], int(st["fform"]))
        if math.isfinite(st["Tm"]) and math.isfinite(st["theta_c"]):
            tm = float(st["Tm"])
            critical_model = Model.from_ab(st["K"], st["theta_c"], tm * tm, 2.0 * tm,
                                           ModelForm.CRITICAL)
        if record_fit:
            used_name = CANDIDATE_NAMES[int(st["model_used"])]
        else:
            used_name = "refined" if (refined is not None and tune_from_refined) else "closed_form"
        used = {"closed_form": closed, "refined": refined, "critically_damped": critical_model,
                "record_fit": fitted}[used_name]
        critical = {"K": _num(st["K"]), "theta_c": _num(st["theta_c"]), "Tm": _num(st["Tm"])}
        candidates = {n: _num(st["cand_fit"][i]) for i, n in enumerate(CANDIDATE_NAMES)}
        theta_source = THETA_SOURCES[int(st["theta_source"])]
        pid = {
            "rule": rule,
            "form": "ideal (ISA): u = Kp (e + 1/Ti int e dt + Td de/dt)",
            "Kp": _num(st["new_kp"]),
            "Ti": _num(st["new_ti"]),
            "Td": _num(st["new_td"]),
            "ms_model": _num(st["ms_model"]),
            "band_gain": _num(st["band_gain"]),
            "ms_measured": _num(st["ms_measured"]),
            "detune": _num(st["detune"]),
            "alternative": _alternative(st),
        }
    # the test's length in ultimate periods: Tu from the first experiment (its saturation
    # relay, or the relay cycle when that phase was skipped or not reached)
    tu = next((float(st[f]) for f in ("period1", "period1_relay")
               if math.isfinite(st[f]) and st[f] > 0.0), None)
    phases = []
    for i, name in enumerate(PHASE_NAMES):
        start, end = float(st["phase_start"][i]), float(st["phase_end"][i])
        if i != Phase.IDLE and math.isfinite(start) and math.isfinite(end):
            duration = end - start
            periods = duration / tu if tu else None
            phases.append({"phase": name, "start_s": start, "duration_s": duration,
                           "ultimate_periods": periods})
    ran = {ph["phase"] for ph in phases}
    skipped = [n for n in ("sat_relay1", "relay2", "sat_relay2") if n not in ran and done]
    length = (max(ph["start_s"] + ph["duration_s"] for ph in phases)
              - min(ph["start_s"] for ph in phases)) if phases else 0.0
    test = {
        "profile": profile,
        "skipped_phases": skipped,
        "test_duration_s": length,
        "ultimate_period_s": tu,
        "ultimate_periods": length / tu if tu else None,
        "max_pv_excursion": m["max_pv_excursion"],
        "pretest_pv_excursion": m["pretest_pv_excursion"],
    }
    return TuneResult(
        status=status,
        error=error,
        warnings=warnings,
        measurements=m,
        model=used,
        model_closed_form=closed,
        model_refined=refined,
        model_record_fit=fitted,
        record_fit_source=None if fitted is None else (
            "gain_model_step" if st["step_approx"] else "record"),
        model_critical=critical,
        model_used=used_name,
        candidates=candidates,
        theta_source=theta_source,
        refine_iterations=int(st["refine_iter"]),
        pid=pid,
        phases=phases,
        test=test,
    )
