"""Typed, validated parameters of the block, and their records for the kernels.

Bounds are checked when a settings object is made, so a bad value fails at load time with
a message naming the parameter (``SettingsError``), never inside a scan.
"""

import math
from dataclasses import dataclass, field, fields

import numpy as np

from .enums import PROFILE_NAMES
from .records import PID_PARAMS, TUNER_PARAMS, new_record
from .tuning import RULE_NAMES

INTEGER_MAX = 2**53
"""The largest whole-number setting: exact as a float, and within the records' 64-bit
integers."""


class SettingsError(ValueError):
    """A parameter is out of its bounds; the message is one line naming it."""


def setting(default, unit: str, doc: str, **bounds):
    """A settings field: its default, unit, one-line description and bounds (``above``,
    ``minval``, ``maxval``: a number or the name of another field; ``integer``; ``choices``),
    checked when a settings object is made (``check_settings``). A bool field is checked to
    be a bool."""
    return field(default=default, metadata={"unit": unit, "doc": doc, "bounds": bounds})


def check_settings(obj) -> None:
    """SettingsError unless every field of obj declared with ``setting`` is within its
    bounds."""
    for f in fields(obj):
        if "bounds" not in f.metadata:
            continue
        value = getattr(obj, f.name)
        bounds = {k: getattr(obj, v) if isinstance(v, str) else v
                  for k, v in f.metadata["bounds"].items() if k != "choices"}
        choices = f.metadata["bounds"].get("choices")
        if isinstance(f.default, bool):
            if not isinstance(value, bool):
                raise SettingsError(f"{f.name} must be true or false")
        elif choices is not None:
            if value not in choices:
                raise SettingsError(f"{f.name} must be one of {', '.join(choices)}, "
                                    f"got {value!r}")
        else:
            _check(f.name, value, **bounds)


def _check(name, value, *, above=None, minval=None, maxval=None, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SettingsError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise SettingsError(f"{name} must be finite, got {value!r}")
    if integer and int(value) != value:
        raise SettingsError(f"{name} must be a whole number, got {value!r}")
    if integer and abs(value) > INTEGER_MAX:
        raise SettingsError(f"{name} must be at most {INTEGER_MAX}, got {value!r}")
    if above is not None and not value > above:
        raise SettingsError(f"{name} must be greater than {above}, got {value!r}")
    if minval is not None and value < minval:
        raise SettingsError(f"{name} must be at least {minval}, got {value!r}")
    if maxval is not None and value > maxval:
        raise SettingsError(f"{name} must be at most {maxval}, got {value!r}")


@dataclass(frozen=True)
class TunerSettings:
    """Tuner parameters; times in seconds, amplitudes in output (cv) or pv units. Each field
    carries its unit, a one-line description and its bounds (``setting``; docs/config.md is
    written from them by tools/config_doc.py)."""

    sample_time: float = setting(0.01, "s", "scan period h of the block", above=0.0,
                                 maxval=60.0)
    relay_amplitude: float = setting(0.1, "cv", "relay amplitude B around u0", above=0.0)
    relay_hysteresis: float = setting(
        0.0, "pv", "least relay hysteresis (with noise: at least 3 times the filtered noise)",
        minval=0.0)
    freeze_time: float = setting(10.0, "s", "output held at u0 before the pretest (noise "
                                 "estimate; at least 3 scans, with noise 50)", minval=0.0)
    steady_window: float = setting(1.0, "s", "least window of the pretest's steady-state test",
                                   minval=0.0)
    steady_tol: float = setting(1e-4, "of the step", "steady state: remaining change below "
                                "this share of the pretest step", above=0.0, maxval=0.5)
    pretest_timeout: float = setting(3600.0, "s", "longest pretest (no_steady_state, "
                                     "no_response; a noisy tail not yet settled warns "
                                     "pretest_unsettled)", above=0.0)
    dead_time_threshold: float = setting(1e-7, "of abs(K B)", "pv change that ends the "
                                         "dead-time timer", above=0.0, maxval=0.5)
    dead_time_timeout: float = setting(0.0, "s", "longest dead-time phase (0: the pretest's "
                                       "duration)", minval=0.0)
    sat_slope_factor: float = setting(1.15, "", "saturation relay slope in units of Ku",
                                      above=1.0, maxval=10.0)
    min_cycles: int = setting(4, "cycles", "least relay cycles before convergence",
                              minval=2, integer=True)
    max_cycles: int = setting(40, "cycles", "relay cycles without settling that end the test "
                              "(not_converging)", above="min_cycles", integer=True)
    period_tol: float = setting(1e-4, "relative", "cycle convergence: period change",
                                above=0.0, maxval=0.5)
    amplitude_tol: float = setting(1e-3, "relative", "cycle convergence: amplitude change",
                                   above=0.0, maxval=0.5)
    cycle_timeout_factor: float = setting(10.0, "pretest durations", "budget of the first "
                                          "relay cycle phase", above=0.0)
    mismatch_tol: float = setting(0.03, "relative", "ideal-relay amplitude mismatch above which "
                                  "the SOPDT form does not hold (high_order)", above=0.0,
                                  maxval=1.0)
    refine: bool = setting(True, "", "refine the relay frequencies on the model")
    refine_max_iter: int = setting(30, "iterations", "most refinement iterations (one per scan)",
                                   minval=1, integer=True)
    refine_tol: float = setting(1e-5, "relative", "refinement converged: frequency mismatch",
                                above=0.0, maxval=0.1)
    tune_from_refined: bool = setting(True, "", "without the record fit: tune from the refined "
                                      "model when it converged")
    rule: str = setting("simc", "", "tuning rule", choices=RULE_NAMES)
    tau_c: float = setting(0.0, "s", "closed-loop time constant for simc and imc (0: the dead "
                           "time)", minval=0.0)
    pv_band: float = setting(0.0, "pv", "abort when abs(pv - y0) exceeds it (0: 4 abs(K B) once "
                             "K is known)", minval=0.0)
    max_amplitude: float = setting(0.0, "pv", "largest first-harmonic cycle amplitude (0: "
                                   "2 abs(K B))", minval=0.0)
    setpoint_tol: float = setting(0.0, "pv", "allowed setpoint change during the test",
                                  minval=0.0)
    stale_scans: int = setting(10, "scans", "scans in a row without a fresh pv that abort the "
                               "test (stale_input)", minval=1, integer=True)
    max_disturbance_retries: int = setting(2, "repeats", "re-centred repeats of a cycle phase "
                                           "biased by a load step", minval=0, integer=True)
    noise_ratio_max: float = setting(0.05, "of abs(K B)", "pv noise above which noise_high "
                                     "recommends a larger relay amplitude", above=0.0,
                                     maxval=1.0)
    record_fit: bool = setting(True, "", "fit the model to the recorded test and tune from the "
                               "candidate that fits the record best")
    fit_max_iter: int = setting(60, "iterations", "steps of each record fit (one a scan "
                                "on a full record, more on a shorter one)",
                                minval=1, maxval=10000, integer=True)
    actuator_rate: float = setting(0.0, "cv/s", "the actuator's slew limit when known (0: "
                                   "none): the record fit replays the output through it, and a "
                                   "relay that cannot swing it in time ends in actuator_limited",
                                   minval=0.0)
    actuator_backlash: float = setting(0.0, "cv", "the actuator's backlash, total width, when "
                                       "known (0: none), replayed the same way", minval=0.0)
    ms_max: float = setting(1.8, "", "largest sensitivity peak Ms of the new PID on the "
                            "identified model: the rule's settings are detuned until they "
                            "meet it", above=1.0, maxval=10.0)
    profile: str = setting("short", "", "test sequence: short ends each phase once what it "
                           "feeds is known and skips the saturation relays (needs record_fit);"
                           " paper runs the paper's converged sequence", choices=PROFILE_NAMES)

    def __post_init__(self):
        check_settings(self)
        if self.profile == "short" and self.record_fit is False:
            raise SettingsError(
                'profile = "short" needs record_fit = true (the record fit holds what the '
                'skipped saturation relays measure); use profile = "paper" without it'
            )

    def to_record(self) -> np.ndarray:
        rec = new_record(TUNER_PARAMS)
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "rule":
                value = RULE_NAMES.index(value)
            elif f.name == "profile":
                value = PROFILE_NAMES.index(value)
            rec[f.name] = value
        return rec


@dataclass(frozen=True)
class PidSettings:
    """PID in the ideal (ISA) form: Kp [cv per pv unit], Ti, Td, Tt [s]; output limits in cv."""

    kp: float = setting(1.0, "cv/pv", "proportional gain Kp")
    ti: float = setting(10.0, "s", "integral time Ti (0: no integral action)", minval=0.0)
    td: float = setting(0.0, "s", "derivative time Td (on the measurement)", minval=0.0)
    deriv_filter: float = setting(10.0, "", "derivative filter N (time constant Td/N)",
                                  minval=1.0)
    tt: float = setting(0.0, "s", "anti-windup tracking time (0: sqrt(Ti Td), or Ti)",
                        minval=0.0)
    out_min: float = setting(0.0, "cv", "lower output limit")
    out_max: float = setting(100.0, "cv", "upper output limit", above="out_min")

    def __post_init__(self):
        check_settings(self)

    def to_record(self) -> np.ndarray:
        rec = new_record(PID_PARAMS)
        for f in fields(self):
            rec[f.name] = getattr(self, f.name)
        return rec
