"""Typed, validated parameters of the block, and their records for the kernels.

Bounds are checked when a settings object is made, so a bad value fails at load time with
a message naming the parameter (``SettingsError``), never inside a scan.
"""

import math
from dataclasses import dataclass, fields

import numpy as np

from .records import PID_PARAMS, TUNER_PARAMS, new_record
from .tuning import RULE_NAMES


class SettingsError(ValueError):
    """A parameter is out of its bounds; the message is one line naming it."""


def _check(name, value, *, above=None, minval=None, maxval=None, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SettingsError(f"{name} must be a number, got {value!r}")
    if integer and int(value) != value:
        raise SettingsError(f"{name} must be a whole number, got {value!r}")
    if not math.isfinite(value):
        raise SettingsError(f"{name} must be finite, got {value!r}")
    if above is not None and not value > above:
        raise SettingsError(f"{name} must be greater than {above}, got {value!r}")
    if minval is not None and value < minval:
        raise SettingsError(f"{name} must be at least {minval}, got {value!r}")
    if maxval is not None and value > maxval:
        raise SettingsError(f"{name} must be at most {maxval}, got {value!r}")


@dataclass(frozen=True)
class TunerSettings:
    """Tuner parameters; times in seconds, amplitudes in output (cv) or pv units.

    pv_band: the test aborts when |pv - y0| exceeds it (0: 4 |K B| once K is known).
    max_amplitude: largest allowed first-harmonic amplitude of the relay cycles in pv units
    (0: 2 |K B|). setpoint_tol: allowed setpoint change during the test. stale_scans: scans
    without a fresh pv that abort the test. max_disturbance_retries: re-centred repeats of a
    cycle phase biased by a load step. noise_ratio_max: pv noise / |K B| above which the
    noise_high warning recommends a larger relay amplitude. record_fit: fit the model to the
    whole recorded test and tune from the candidate (closed form, refined, critically damped,
    record fit) that fits the record best; false tunes from the refined model when it
    converged, else the closed form. fit_max_iter: steps of that fit, one per scan.
    actuator_rate, actuator_backlash: the actuator's slew limit [cv units per s] and backlash
    (total width, cv units) when known (0: none); the fit of the record replays the output
    through them, and a relay that cannot swing the actuator in time ends in
    actuator_limited.
    """

    sample_time: float = 0.01
    relay_amplitude: float = 0.1
    relay_hysteresis: float = 0.0
    freeze_time: float = 10.0
    steady_window: float = 1.0
    steady_tol: float = 1e-4
    pretest_timeout: float = 3600.0
    dead_time_threshold: float = 1e-7
    dead_time_timeout: float = 0.0
    sat_slope_factor: float = 1.15
    min_cycles: int = 4
    max_cycles: int = 40
    period_tol: float = 1e-4
    amplitude_tol: float = 1e-3
    cycle_timeout_factor: float = 10.0
    mismatch_tol: float = 0.03
    refine: bool = True
    refine_max_iter: int = 30
    refine_tol: float = 1e-5
    tune_from_refined: bool = True
    rule: str = "simc"
    tau_c: float = 0.0
    pv_band: float = 0.0
    max_amplitude: float = 0.0
    setpoint_tol: float = 0.0
    stale_scans: int = 10
    max_disturbance_retries: int = 2
    noise_ratio_max: float = 0.05
    record_fit: bool = True
    fit_max_iter: int = 60
    actuator_rate: float = 0.0
    actuator_backlash: float = 0.0

    def __post_init__(self):
        _check("sample_time", self.sample_time, above=0.0, maxval=60.0)
        _check("relay_amplitude", self.relay_amplitude, above=0.0)
        _check("relay_hysteresis", self.relay_hysteresis, minval=0.0)
        _check("freeze_time", self.freeze_time, minval=0.0)
        _check("steady_window", self.steady_window, minval=0.0)
        _check("steady_tol", self.steady_tol, above=0.0, maxval=0.5)
        _check("pretest_timeout", self.pretest_timeout, above=0.0)
        _check("dead_time_threshold", self.dead_time_threshold, above=0.0, maxval=0.5)
        _check("dead_time_timeout", self.dead_time_timeout, minval=0.0)
        _check("sat_slope_factor", self.sat_slope_factor, above=1.0, maxval=10.0)
        _check("min_cycles", self.min_cycles, minval=2, integer=True)
        _check("max_cycles", self.max_cycles, above=self.min_cycles, integer=True)
        _check("period_tol", self.period_tol, above=0.0, maxval=0.5)
        _check("amplitude_tol", self.amplitude_tol, above=0.0, maxval=0.5)
        _check("cycle_timeout_factor", self.cycle_timeout_factor, above=0.0)
        _check("mismatch_tol", self.mismatch_tol, above=0.0, maxval=1.0)
        _check("refine_max_iter", self.refine_max_iter, minval=1, integer=True)
        _check("refine_tol", self.refine_tol, above=0.0, maxval=0.1)
        _check("tau_c", self.tau_c, minval=0.0)
        _check("pv_band", self.pv_band, minval=0.0)
        _check("max_amplitude", self.max_amplitude, minval=0.0)
        _check("setpoint_tol", self.setpoint_tol, minval=0.0)
        _check("stale_scans", self.stale_scans, minval=1, integer=True)
        _check("max_disturbance_retries", self.max_disturbance_retries, minval=0, integer=True)
        _check("noise_ratio_max", self.noise_ratio_max, above=0.0, maxval=1.0)
        _check("fit_max_iter", self.fit_max_iter, minval=1, maxval=10000, integer=True)
        _check("actuator_rate", self.actuator_rate, minval=0.0)
        _check("actuator_backlash", self.actuator_backlash, minval=0.0)
        if self.rule not in RULE_NAMES:
            raise SettingsError(f"rule must be one of {', '.join(RULE_NAMES)}, got {self.rule!r}")
        for f in ("refine", "tune_from_refined", "record_fit"):
            if not isinstance(getattr(self, f), bool):
                raise SettingsError(f"{f} must be true or false")

    def to_record(self) -> np.ndarray:
        rec = new_record(TUNER_PARAMS)
        for f in fields(self):
            value = getattr(self, f.name)
            rec[f.name] = RULE_NAMES.index(value) if f.name == "rule" else value
        return rec


@dataclass(frozen=True)
class PidSettings:
    """PID in the ideal (ISA) form: Kp [cv per pv unit], Ti, Td, Tt [s]; output limits in cv."""

    kp: float = 1.0
    ti: float = 10.0
    td: float = 0.0
    deriv_filter: float = 10.0
    tt: float = 0.0
    out_min: float = 0.0
    out_max: float = 100.0

    def __post_init__(self):
        _check("kp", self.kp)
        _check("ti", self.ti, minval=0.0)
        _check("td", self.td, minval=0.0)
        _check("deriv_filter", self.deriv_filter, minval=1.0)
        _check("tt", self.tt, minval=0.0)
        _check("out_min", self.out_min)
        _check("out_max", self.out_max, above=self.out_min)

    def to_record(self) -> np.ndarray:
        rec = new_record(PID_PARAMS)
        for f in fields(self):
            rec[f.name] = getattr(self, f.name)
        return rec
