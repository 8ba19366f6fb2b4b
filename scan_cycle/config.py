"""Experiment configuration: TOML (tomllib) into frozen, validated dataclasses.

Sections and keys (units in the names or the comments; unknown keys are an error):

    [scan]      sample_time [s], max_duration [s], start_time [s], post_time [s]
    [plant]     num, den (coefficients in s, highest power first) or gain, lags, leads
                (time constants [s]), integrating (true: a pole at 0 with gain/lags);
                delay [s] (required); noise_std [pv units]; seed; operating_point [cv];
                load_step [cv], load_time [s]; the signal conditions (plant_sim.conditions):
                quantization [pv LSB], spike_rate [per scan], spike_amplitude [pv],
                drift [pv/s], rate_limit [cv/s], backlash [cv]; 0 = off
    [autotune]  the tuner settings (autotuner.settings.TunerSettings, except sample_time)
    [pid]       the PID settings before the test (autotuner.settings.PidSettings)
"""

import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from autotuner.settings import PidSettings, SettingsError, TunerSettings
from plant_sim.model import PlantError, PlantSpec
from scan_cycle.budget import over_budget
from scan_cycle.textfile import UnreadableInput, read_text


class ConfigError(ValueError):
    """The configuration cannot be used; the message is one line for the user."""


@dataclass(frozen=True)
class ScanConfig:
    sample_time: float = 0.01  # s
    max_duration: float = 20000.0  # s of simulated time at most
    start_time: float = 1.0  # s: the tune command is given here
    post_time: float = 0.0  # s simulated after the test ends


@dataclass(frozen=True)
class ProcessConfig:
    """The simulated process around the plant: operating point, noise and load step."""

    noise_std: float = 0.0  # pv units
    seed: int = 0
    operating_point: float = 50.0  # cv before the test; the setpoint is the matching pv
    load_step: float = 0.0  # cv units added to the plant input
    load_time: float = 0.0  # s
    quantization: float = 0.0  # pv LSB [pv units]; 0 = none
    spike_rate: float = 0.0  # probability of a single-scan spike per scan
    spike_amplitude: float = 0.0  # pv units, sign at random
    drift: float = 0.0  # linear pv drift [pv units per s]
    rate_limit: float = 0.0  # actuator slew [cv units per s]; 0 = none
    backlash: float = 0.0  # actuator backlash, total width [cv units]


@dataclass(frozen=True)
class Config:
    scan: ScanConfig
    plant: PlantSpec
    process: ProcessConfig
    tuner: TunerSettings
    pid: PidSettings
    source: str = field(default="built-in default")


DEFAULT_TOML = """
[scan]
sample_time = 0.01
[plant]
num = [2.0]
den = [20.0, 12.0, 1.0]
delay = 3.0
[autotune]
relay_amplitude = 0.1
"""

_SECTIONS = ("scan", "plant", "autotune", "pid")
_PLANT_FORM_KEYS = ("num", "den", "gain", "lags", "leads", "integrating", "delay")
_SIGNED_PROCESS_KEYS = ("load_step", "drift")


def _keys(cls) -> set[str]:
    return {f.name for f in fields(cls)}


def _reject_unknown(section: str, table: dict, allowed: set[str]) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigError(
            f"unknown key [{section}] {unknown[0]} (allowed: {', '.join(sorted(allowed))})"
        )


def _number(section: str, key: str, value, *, above=None, minval=None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"[{section}] {key} must be a finite number, got {value!r}")
    if above is not None and not value > above:
        raise ConfigError(f"[{section}] {key} must be greater than {above}, got {value!r}")
    if minval is not None and value < minval:
        raise ConfigError(f"[{section}] {key} must be at least {minval}, got {value!r}")
    return float(value)


def _scan(table: dict) -> ScanConfig:
    _reject_unknown("scan", table, _keys(ScanConfig))
    positive = ("sample_time", "max_duration")
    values = {
        k: _number("scan", k, v, above=0.0) if k in positive else _number("scan", k, v, minval=0.0)
        for k, v in table.items()
    }
    scan = ScanConfig(**values)
    if scan.start_time >= scan.max_duration:
        raise ConfigError("[scan] start_time must be before max_duration")
    return scan


def _numbers(section: str, key: str, value) -> tuple[float, ...]:
    if not isinstance(value, list):
        raise ConfigError(f"[{section}] {key} must be a list of numbers, got {value!r}")
    return tuple(_number(section, key, v) for v in value)


def _plant(table: dict) -> tuple[PlantSpec, ProcessConfig]:
    _reject_unknown("plant", table, set(_PLANT_FORM_KEYS) | _keys(ProcessConfig))
    if "delay" not in table:
        raise ConfigError("[plant] delay is required (dead time in s; 0 for none)")
    delay = _number("plant", "delay", table["delay"], minval=0.0)
    polynomial = "num" in table or "den" in table
    factored = any(k in table for k in ("gain", "lags", "leads", "integrating"))
    try:
        if polynomial and factored:
            raise ConfigError("[plant] give either num/den or gain/lags/leads, not both")
        if polynomial:
            if "num" not in table or "den" not in table:
                raise ConfigError("[plant] num and den go together")
            spec = PlantSpec(
                _numbers("plant", "num", table["num"]),
                _numbers("plant", "den", table["den"]),
                delay,
            )
        elif factored:
            if "gain" not in table:
                raise ConfigError("[plant] gain is required with lags/leads")
            integrating = table.get("integrating", False)
            if not isinstance(integrating, bool):
                raise ConfigError(f"[plant] integrating must be true or false, "
                                  f"got {integrating!r}")
            spec = PlantSpec.from_factored(
                _number("plant", "gain", table["gain"]),
                _numbers("plant", "lags", table.get("lags", [])),
                _numbers("plant", "leads", table.get("leads", [])),
                delay,
                integrating,
            )
        else:
            raise ConfigError("[plant] needs num and den, or gain (and lags, leads)")
    except PlantError as exc:
        raise ConfigError(f"[plant] {exc}") from None
    process = {k: table[k] for k in _keys(ProcessConfig) if k in table}
    for k, v in process.items():
        if k == "seed":
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"[plant] seed must be a whole number >= 0, got {v!r}")
        else:
            process[k] = process_number("plant", k, v)
    return spec, ProcessConfig(**process)


CONDITION_KEYS = ("quantization", "spike_rate", "spike_amplitude", "drift", "rate_limit",
                  "backlash")
"""The [plant] keys of the real signal conditions (plant_sim.conditions)."""


def process_number(section: str, key: str, value) -> float:
    """A number key of ProcessConfig, checked (a one-line ConfigError naming [section] key)."""
    v = _number(section, key, value, minval=None if key in _SIGNED_PROCESS_KEYS else 0.0)
    if key == "spike_rate" and v > 1.0:
        raise ConfigError(f"[{section}] spike_rate is a probability per scan, at most 1, "
                          f"got {value!r}")
    return v


def _settings(section: str, cls, table: dict, extra: dict):
    allowed = _keys(cls) - set(extra)
    _reject_unknown(section, table, allowed)
    try:
        return cls(**table, **extra)
    except SettingsError as exc:
        raise ConfigError(f"[{section}] {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"[{section}] {exc}") from None


def parse_config(text: str, source: str = "<string>") -> Config:
    """Parse TOML text into a validated Config; raises ConfigError with a one-line message."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise ConfigError(f"unknown section [{unknown[0]}] (allowed: {', '.join(_SECTIONS)})")
    for name in data:
        if not isinstance(data[name], dict):
            raise ConfigError(f"{name} must be a [section]")
    scan = _scan(data.get("scan", {}))
    if "plant" not in data:
        raise ConfigError("the [plant] section is required")
    plant, process = _plant(data["plant"])
    tuner = _settings(
        "autotune", TunerSettings, data.get("autotune", {}), {"sample_time": scan.sample_time}
    )
    pid = _settings("pid", PidSettings, data.get("pid", {}), {})
    if not pid.out_min <= process.operating_point <= pid.out_max:
        raise ConfigError("[plant] operating_point must lie inside [pid] out_min..out_max")
    check_size(scan, plant)
    return Config(scan, plant, process, tuner, pid, source)


def check_size(scan: ScanConfig, plant: PlantSpec, figures: bool = False) -> None:
    """ConfigError unless the dead time ends before [scan] max_duration and the run's buffers
    (scan_cycle.budget; the figures' too with ``figures``) fit in 1 GiB."""
    if plant.delay >= scan.max_duration:
        raise ConfigError(f"[plant] delay ({plant.delay:g} s) must be below [scan] "
                          f"max_duration ({scan.max_duration:g} s)")
    message = over_budget(scan, plant, figures)
    if message is not None:
        raise ConfigError(message)


def load_config(path: str | Path | None) -> Config:
    """Load a config file, or the built-in default (paper plant 1) when path is None."""
    if path is None:
        return parse_config(DEFAULT_TOML, "built-in default")
    p = Path(path)
    try:
        text = read_text(p)
    except UnreadableInput as exc:
        raise ConfigError(f"cannot read config {p}: {exc}") from None
    return parse_config(text, str(p))
