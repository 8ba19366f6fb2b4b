"""Sweep specification: TOML (tomllib) naming plants, a grid of perturbations, noise and seeds.

    [sweep]
    plants = ["plant1.toml"]      # experiment configs, relative to the spec file (required,
                                  # unless family is given)
    family = 1                    # instead of plants: the plant family (plant_sim.family) of
                                  # this seed, each plant with its own scan settings
    families = ["fopdt", "lag"]   # with family: only these of its families
    noise_std = [0.002, 0.006]    # pv units; or noise_fraction = [0.01, 0.03] (of |K B|);
                                  # neither: each config's own noise_std
    seeds = 5000                  # seeds first_seed .. first_seed + 4999, or a list [1, 5, 9];
                                  # absent: each config's own seed
    first_seed = 1
    index = true                  # compute the index I of the model (docs/method.md 8)

    [grid]                        # scale factors of every plant (all default [1.0])
    gain = [0.8, 1.0, 1.25]       # static gain
    time_constants = [0.8, 1.0]   # every lag and lead: G(s) -> G(c s)
    delay = [0.5, 1.0, 2.0]       # dead time

    [conditions]                  # real signal conditions for every plant (plant_sim.conditions;
    quantization = 0.0244         # the [plant] keys of a config: quantization, spike_rate,
    spike_rate = 0.002            # spike_amplitude, drift, rate_limit, backlash), over each
    spike_amplitude = 10.0        # config's own

The experiments are the product plants x gain x time_constants x delay x noise x seeds. With
zero noise the seed changes nothing, so one seed (the first) is run per zero noise level.
Unknown keys and bad values raise SweepSpecError with a one-line message.
"""

import math
import tomllib
from dataclasses import dataclass, replace
from itertools import product
from pathlib import Path

from plant_sim.model import PlantError, PlantSpec
from scan_cycle.budget import too_many_experiments
from scan_cycle.config import (
    CONDITION_KEYS,
    Config,
    ConfigError,
    check_size,
    load_config,
    process_number,
)
from scan_cycle.textfile import UnreadableInput, read_text


class SweepSpecError(ConfigError):
    """The sweep spec cannot be used; the message is one line for the user."""


_SWEEP_KEYS = ("plants", "noise_std", "noise_fraction", "seeds", "first_seed", "index",
               "family", "families")
_GRID_KEYS = ("gain", "time_constants", "delay")
_SECTIONS = ("sweep", "grid", "conditions")


@dataclass(frozen=True)
class TrueSopdt:
    """K e^{-theta s} / ((T1 s + 1)(T2 s + 1)), T1 >= T2 > 0."""

    K: float
    theta: float
    T1: float
    T2: float


@dataclass(frozen=True)
class Variant:
    """One plant of the sweep: a config with its plant scaled by the grid factors."""

    plant: str  # the config path as written in the spec
    gain_scale: float
    tc_scale: float
    delay_scale: float
    config: Config
    sopdt: TrueSopdt | None  # the true parameters when the plant is SOPDT, else None


@dataclass(frozen=True)
class Task:
    """One experiment: a variant (index into SweepSpec.variants), its noise and seed."""

    variant: int
    noise_std: float
    seed: int


@dataclass(frozen=True)
class SweepSpec:
    source: str
    variants: tuple[Variant, ...]
    noise_std: tuple[float, ...] | None
    noise_fraction: tuple[float, ...] | None
    seeds: tuple[int, ...] | None
    index: bool

    def noise_levels(self, v: Variant) -> tuple[float, ...]:
        """The noise standard deviations [pv units] this spec runs on variant v."""
        if self.noise_std is not None:
            return self.noise_std
        if self.noise_fraction is not None:
            kb = abs(v.config.plant.gain * v.config.tuner.relay_amplitude)
            return tuple(f * kb for f in self.noise_fraction)
        return (v.config.process.noise_std,)

    def count(self) -> int:
        """The number of experiments (of tasks())."""
        seeds = 1 if self.seeds is None else len(self.seeds)
        return sum(1 if std == 0.0 else seeds for v in self.variants
                   for std in self.noise_levels(v))

    def tasks(self) -> list[Task]:
        """All experiments, variant by variant (so a worker reuses what it cached per plant)."""
        out = []
        for i, v in enumerate(self.variants):
            seeds = self.seeds if self.seeds is not None else (v.config.process.seed,)
            for std in self.noise_levels(v):
                for seed in (seeds[:1] if std == 0.0 else seeds):
                    out.append(Task(i, std, seed))
        return out


def true_sopdt(plant: PlantSpec) -> TrueSopdt | None:
    """The SOPDT parameters of plant when it is K e^{-theta s}/((T1 s+1)(T2 s+1)) with real
    time constants (constant numerator, second-order denominator, real poles); else None."""
    if len(plant.num) != 1 or len(plant.den) != 3 or plant.integrating:
        return None
    a, b = plant.den[0] / plant.den[2], plant.den[1] / plant.den[2]
    disc = b * b - 4.0 * a
    if a <= 0.0 or b <= 0.0 or disc < 0.0:
        return None
    t1 = 0.5 * (b + math.sqrt(disc))
    return TrueSopdt(plant.gain, plant.delay, t1, a / t1)


def perturb(plant: PlantSpec, gain: float, time_constants: float, delay: float) -> PlantSpec:
    """plant with its static gain times gain, G(s) -> G(c s) for c = time_constants (every lag
    and lead time constant times c) and its dead time times delay."""

    def scaled(coeffs):
        n = len(coeffs) - 1
        return tuple(v * time_constants ** (n - i) for i, v in enumerate(coeffs))

    num = tuple(gain * v for v in scaled(plant.num))
    return PlantSpec(num, scaled(plant.den), plant.delay * delay)


def _err(source: str, msg: str) -> SweepSpecError:
    return SweepSpecError(f"{source}: {msg}")


def _reject_unknown(source, section, table, allowed) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise _err(source, f"unknown key [{section}] {unknown[0]} (allowed: "
                   f"{', '.join(sorted(allowed))})")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _numbers(source, name, value, *, positive: bool) -> tuple[float, ...]:
    """A number or a non-empty list of numbers (> 0 when positive, else >= 0), no repeats."""
    values = value if isinstance(value, list) else [value]
    bound = "> 0" if positive else ">= 0"
    if not values or not all(_is_number(v) and (v > 0 if positive else v >= 0) for v in values):
        raise _err(source, f"{name} must be a number {bound} or a non-empty list of them, "
                   f"got {value!r}")
    if len(set(values)) != len(values):
        raise _err(source, f"{name} lists a value twice: {value!r}")
    return tuple(float(v) for v in values)


def _whole(v, minimum: int) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= minimum


def _seeds(source, table) -> tuple[int, ...] | None:
    first = table.get("first_seed", 1)
    if not _whole(first, 0):
        raise _err(source, f"[sweep] first_seed must be a whole number >= 0, got {first!r}")
    if "seeds" not in table:
        if "first_seed" in table:
            raise _err(source, "[sweep] first_seed needs seeds (a count)")
        return None
    seeds = table["seeds"]
    if isinstance(seeds, list):
        if "first_seed" in table:
            raise _err(source, "[sweep] first_seed goes with a seed count, not a seed list")
        if not seeds or not all(_whole(s, 0) for s in seeds):
            raise _err(source, f"[sweep] seeds must be a non-empty list of whole numbers >= 0, "
                       f"got {seeds!r}")
        if len(set(seeds)) != len(seeds):
            raise _err(source, f"[sweep] seeds lists a seed twice: {seeds!r}")
        return tuple(seeds)
    if not _whole(seeds, 1):
        raise _err(source, f"[sweep] seeds must be a count >= 1 or a list of seeds, "
                   f"got {seeds!r}")
    message = too_many_experiments(seeds)  # before the seeds are made
    if message is not None:
        raise _err(source, message)
    return tuple(range(first, first + seeds))


def _conditions(source, table: dict) -> dict:
    """The [conditions] section checked: {key: value} for ProcessConfig."""
    _reject_unknown(source, "conditions", table, CONDITION_KEYS)
    try:
        return {k: process_number("conditions", k, v) for k, v in table.items()}
    except ConfigError as exc:
        raise _err(source, str(exc)) from None


def _with_conditions(cfg: Config, conditions: dict) -> Config:
    return replace(cfg, process=replace(cfg.process, **conditions)) if conditions else cfg


def _variants(source, base_dir: Path, plants, grid: dict) -> tuple[Variant, ...]:
    if not isinstance(plants, list) or not plants or not all(
        isinstance(p, str) and p for p in plants
    ):
        raise _err(source, f"[sweep] plants must be a non-empty list of config files, "
                   f"got {plants!r}")
    scales = [_numbers(source, f"[grid] {k}", grid.get(k, 1.0), positive=True)
              for k in _GRID_KEYS]
    out = []
    for name in plants:
        path = base_dir / name
        try:
            cfg = load_config(path)
        except ConfigError as exc:
            msg = str(exc)
            raise _err(source, msg if str(path) in msg else f"{path}: {msg}") from None
        out += _scaled_variants(source, name, cfg, scales)
    return tuple(out)


def _scaled_variants(source, name: str, cfg, scales) -> list[Variant]:
    """The variants of one plant config, its plant scaled by each grid point; each checked
    to be a plant whose run fits in memory (check_size)."""
    out = []
    for g, c, d in product(*scales):
        try:
            plant = perturb(cfg.plant, g, c, d)
        except PlantError as exc:
            raise _err(source, f"{name} scaled by gain {g}, time constants {c}, "
                       f"delay {d}: {exc}") from None
        label = name if (g, c, d) == (1.0, 1.0, 1.0) else (
            f"{name} (gain x{g:g}, time constants x{c:g}, delay x{d:g})")
        try:
            check_size(cfg.scan, plant)
        except ConfigError as exc:
            raise _err(source, f"{label}: {exc}") from None
        out.append(Variant(name, g, c, d, replace(cfg, plant=plant, source=label),
                           true_sopdt(plant)))
    return out


def _family_variants(source, sweep: dict, grid: dict) -> tuple[Variant, ...]:
    """The plant family's plants as variants (named as in the family, e.g. "sopdt-07"), each
    with its experiment config (scan_cycle.sweep.family.family_config), scaled by the grid."""
    from plant_sim.family import FAMILIES, FamilyError, plant_family
    from scan_cycle.sweep.family import family_config

    seed = sweep["family"]
    if not _whole(seed, 0):
        raise _err(source, f"[sweep] family must be the family's seed, a whole number >= 0, "
                   f"got {seed!r}")
    names = sweep.get("families", list(FAMILIES))
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise _err(source, f"[sweep] families must be a non-empty list of family names, "
                   f"got {names!r}")
    try:
        plants = plant_family(seed, tuple(names))
    except FamilyError as exc:
        raise _err(source, f"[sweep] {exc}") from None
    scales = [_numbers(source, f"[grid] {k}", grid.get(k, 1.0), positive=True)
              for k in _GRID_KEYS]
    out = []
    for fp in plants:
        out += _scaled_variants(source, fp.name, family_config(fp), scales)
    return tuple(out)


def parse_sweep_spec(text: str, source: str = "<string>", base_dir: str | Path = ".") -> SweepSpec:
    """Parse a sweep spec; plant configs are read relative to base_dir."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _err(source, f"not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise _err(source, f"unknown section [{unknown[0]}] (allowed: {', '.join(_SECTIONS)})")
    for name in data:
        if not isinstance(data[name], dict):
            raise _err(source, f"{name} must be a [section]")
    if "sweep" not in data:
        raise _err(source, "the [sweep] section is required")
    sweep, grid = data["sweep"], data.get("grid", {})
    _reject_unknown(source, "sweep", sweep, _SWEEP_KEYS)
    _reject_unknown(source, "grid", grid, _GRID_KEYS)
    if "plants" in sweep and "family" in sweep:
        raise _err(source, "[sweep] give plants or family, not both")
    if "plants" not in sweep and "family" not in sweep:
        raise _err(source, "[sweep] plants is required (a list of config files), or family")
    if "families" in sweep and "family" not in sweep:
        raise _err(source, "[sweep] families needs family (the family's seed)")
    if "noise_std" in sweep and "noise_fraction" in sweep:
        raise _err(source, "[sweep] give noise_std or noise_fraction, not both")
    noise_std = noise_fraction = None
    if "noise_std" in sweep:
        noise_std = _numbers(source, "[sweep] noise_std", sweep["noise_std"], positive=False)
    if "noise_fraction" in sweep:
        noise_fraction = _numbers(source, "[sweep] noise_fraction", sweep["noise_fraction"],
                                  positive=False)
    index = sweep.get("index", True)
    if not isinstance(index, bool):
        raise _err(source, f"[sweep] index must be true or false, got {index!r}")
    seeds = _seeds(source, sweep)
    conditions = _conditions(source, data.get("conditions", {}))
    if "family" in sweep:
        variants = _family_variants(source, sweep, grid)
    else:
        variants = _variants(source, Path(base_dir), sweep["plants"], grid)
    variants = tuple(replace(v, config=_with_conditions(v.config, conditions))
                     for v in variants)
    spec = SweepSpec(source, variants, noise_std, noise_fraction, seeds, index)
    message = too_many_experiments(spec.count())
    if message is not None:
        raise _err(source, message)
    return spec


def load_sweep_spec(path: str | Path) -> SweepSpec:
    """Load a sweep spec file; its plant configs are relative to the file's folder."""
    p = Path(path)
    try:
        text = read_text(p)
    except UnreadableInput as exc:
        raise SweepSpecError(f"cannot read sweep spec {p}: {exc}") from None
    return parse_sweep_spec(text, str(p), p.parent)
