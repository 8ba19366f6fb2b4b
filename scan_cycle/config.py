"""Experiment configuration: TOML (tomllib) into frozen, validated dataclasses.

Sections and keys (SECTIONS; every key with its unit, default and bounds in docs/config.md,
written from the fields by tools/config_doc.py; unknown keys are an error):

    [scan]      ScanConfig: sample time, duration, start and post time
    [plant]     PlantSpec (num, den or FACTORED_FORM gain, lags, leads; delay, required)
                and ProcessConfig (noise, seed, operating point, load step)
                and the real signal conditions (plant_sim.conditions): quantization,
                spike_rate, spike_amplitude, drift, rate_limit, backlash (0 = off)
    [autotune]  the tuner settings (autotuner.settings.TunerSettings, except sample_time)
    [pid]       the PID settings before the test (autotuner.settings.PidSettings)
    [opcua]     the OPC UA server, nodes and security (scan_cycle.opcua.settings)
"""

import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from autotuner.settings import PidSettings, SettingsError, TunerSettings, setting
from plant_sim.model import PlantError, PlantSpec, check_sample_time
from scan_cycle.budget import over_budget
from scan_cycle.opcua.settings import OpcUaConfig, parse_opcua
from scan_cycle.textfile import UnreadableInput, read_text


class ConfigError(ValueError):
    """The configuration cannot be used; the message is one line for the user."""


@dataclass(frozen=True)
class ScanConfig:
    sample_time: float = setting(0.01, "s", "scan period h (of the block and the simulation)",
                                 above=0.0, maxval=60.0)
    max_duration: float = setting(20000.0, "s", "simulated time at most", above=0.0)
    start_time: float = setting(1.0, "s", "the tune command is given here (before "
                                "max_duration)", minval=0.0)
    post_time: float = setting(0.0, "s", "simulated after the test ends", minval=0.0)


@dataclass(frozen=True)
class ProcessConfig:
    """The simulated process around the plant: operating point, noise and load step."""

    noise_std: float = setting(0.0, "pv", "standard deviation of the white measurement noise",
                               minval=0.0)
    seed: int = setting(0, "", "seed of the noise", minval=0, integer=True)
    operating_point: float = setting(50.0, "cv", "cv before the test (within [pid] out_min.."
                                     "out_max); the setpoint is the matching pv")
    load_step: float = setting(0.0, "cv", "load step added to the plant input")
    load_time: float = setting(0.0, "s", "time of the load step", minval=0.0)
    quantization: float = setting(0.0, "pv", "measurement resolution (LSB); 0 = none",
                                  minval=0.0)
    spike_rate: float = setting(0.0, "per scan", "probability of a single-scan spike",
                                minval=0.0, maxval=1.0)
    spike_amplitude: float = setting(0.0, "pv", "spike size, sign at random", minval=0.0)
    drift: float = setting(0.0, "pv/s", "linear drift of the measurement")
    rate_limit: float = setting(0.0, "cv/s", "actuator slew limit; 0 = none", minval=0.0)
    backlash: float = setting(0.0, "cv", "actuator backlash, total width; 0 = none",
                              minval=0.0)


@dataclass(frozen=True)
class Config:
    scan: ScanConfig
    plant: PlantSpec
    process: ProcessConfig
    tuner: TunerSettings
    pid: PidSettings
    source: str = field(default="built-in default")
    opcua: OpcUaConfig = field(default_factory=OpcUaConfig)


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

# [plant] gain, lags, leads: the factored form, in place of PlantSpec's num and den
FACTORED_FORM = {
    "gain": ("pv/cv", "static gain K (with lags and leads, in place of num and den)"),
    "lags": ("s", "time constants T of the factors 1/(T s + 1); a list"),
    "leads": ("s", "time constants T of the factors (T s + 1); a list"),
    "integrating": ("", "true: one more pole at 0 (an integrating plant) with gain/lags"),
}
# Each section's keys: the fields of these dataclasses (and for [plant] FACTORED_FORM), less
# those set from another section (INHERITED). docs/config.md is written from them.
SECTIONS = {
    "scan": (ScanConfig,),
    "plant": (PlantSpec, ProcessConfig),
    "autotune": (TunerSettings,),
    "pid": (PidSettings,),
    "opcua": (OpcUaConfig,),
}
INHERITED = {"autotune": ("sample_time",)}  # [autotune] sample_time is [scan] sample_time
_PLANT_FORM_KEYS = (*(f.name for f in fields(PlantSpec)), *FACTORED_FORM)


def _keys(cls) -> set[str]:
    return {f.name for f in fields(cls)}


def _bounds(cls, key: str) -> dict:
    """The bounds of a field declared with autotuner.settings.setting (``integer`` aside)."""
    field_ = next(f for f in fields(cls) if f.name == key)
    return {k: v for k, v in field_.metadata.get("bounds", {}).items() if k != "integer"}


def _reject_unknown(section: str, table: dict, allowed: set[str]) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigError(
            f"unknown key [{section}] {unknown[0]} (allowed: {', '.join(sorted(allowed))})"
        )


def _number(section: str, key: str, value, *, above=None, minval=None, maxval=None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"[{section}] {key} must be a finite number, got {value!r}")
    if above is not None and not value > above:
        raise ConfigError(f"[{section}] {key} must be greater than {above}, got {value!r}")
    if minval is not None and value < minval:
        raise ConfigError(f"[{section}] {key} must be at least {minval}, got {value!r}")
    if maxval is not None and value > maxval:
        raise ConfigError(f"[{section}] {key} must be at most {maxval}, got {value!r}")
    return float(value)


def _scan(table: dict) -> ScanConfig:
    _reject_unknown("scan", table, _keys(ScanConfig))
    values = {k: _number("scan", k, v, **_bounds(ScanConfig, k)) for k, v in table.items()}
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
    delay = _number("plant", "delay", table["delay"], **_bounds(PlantSpec, "delay"))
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
        bounds = _bounds(ProcessConfig, k)
        if isinstance(ProcessConfig.__dataclass_fields__[k].default, int):
            if isinstance(v, bool) or not isinstance(v, int) or v < bounds["minval"]:
                raise ConfigError(f"[plant] {k} must be a whole number >= {bounds['minval']}, "
                                  f"got {v!r}")
        else:
            process[k] = process_number("plant", k, v)
    return spec, ProcessConfig(**process)


CONDITION_KEYS = ("quantization", "spike_rate", "spike_amplitude", "drift", "rate_limit",
                  "backlash")
"""The [plant] keys of the real signal conditions (plant_sim.conditions)."""


def process_number(section: str, key: str, value) -> float:
    """A number key of ProcessConfig within its bounds (a one-line ConfigError naming
    [section] key)."""
    v = _number(section, key, value)
    if key == "spike_rate" and v > 1.0:
        raise ConfigError(f"[{section}] spike_rate is a probability per scan, at most 1, "
                          f"got {value!r}")
    return _number(section, key, v, **_bounds(ProcessConfig, key))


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
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ConfigError(f"unknown section [{unknown[0]}] (allowed: {', '.join(SECTIONS)})")
    for name in data:
        if not isinstance(data[name], dict):
            raise ConfigError(f"{name} must be a [section]")
    scan = _scan(data.get("scan", {}))
    if "plant" not in data:
        raise ConfigError("the [plant] section is required")
    plant, process = _plant(data["plant"])
    tuner = _settings("autotune", TunerSettings, data.get("autotune", {}),
                      {k: getattr(scan, k) for k in INHERITED["autotune"]})
    pid = _settings("pid", PidSettings, data.get("pid", {}), {})
    if not pid.out_min <= process.operating_point <= pid.out_max:
        raise ConfigError("[plant] operating_point must lie inside [pid] out_min..out_max")
    check_size(scan, plant)
    base = Path(source).parent if Path(source).is_file() else Path(".")
    opcua = parse_opcua(data.get("opcua", {}), base, ConfigError)
    return Config(scan, plant, process, tuner, pid, source, opcua)


def check_size(scan: ScanConfig, plant: PlantSpec, figures: bool = False) -> None:
    """ConfigError unless the dead time ends before [scan] max_duration and the run's buffers
    (scan_cycle.budget; the figures' too with ``figures``) fit in 1 GiB."""
    if plant.delay >= scan.max_duration:
        raise ConfigError(f"[plant] delay ({plant.delay:g} s) must be below [scan] "
                          f"max_duration ({scan.max_duration:g} s)")
    try:
        check_sample_time(plant, scan.sample_time)
    except PlantError as exc:
        raise ConfigError(f"[plant] {exc}") from None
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
