"""Write docs/config.md: every key of every config section with its unit, default, bounds and
meaning, from the fields of the settings dataclasses (scan_cycle.config.SECTIONS; units,
descriptions and bounds from their metadata, autotuner.settings.setting).

    python tools/config_doc.py [--out docs/config.md]

tests/docs/test_config_doc.py fails when the file differs from what this writes, so a new or
changed key only needs this run again.
"""

import argparse
import dataclasses
import sys
import typing
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scan_cycle.config import DEFAULT_TOML, FACTORED_FORM, INHERITED, SECTIONS  # noqa: E402

OUT = ROOT / "docs" / "config.md"

INTRO = """# Configuration

An experiment config is a TOML file (`configs/plant1.toml` ... `plant5.toml` are the paper's
five plants). Every section is optional except `[plant]`, and every key except `[plant]
delay` and one plant form (`num` and `den`, or `gain` with `lags` and `leads`) has the default
below. An unknown section or key, a value of the wrong type or out of its bounds ends the
command with a one-line message naming it (exit status 2). The minimal config, the built-in
default (paper plant 1):

```toml{default}```

Units (`-`: none): `s` seconds, `cv` the controller output's units, `pv` the measurement's
units, `cv/pv` output units per measurement unit; `K` the plant's static gain, `B` the relay
amplitude.

This file is written by `python tools/config_doc.py` from the settings dataclasses
(`scan_cycle/config.py`, `autotuner/settings.py`, `plant_sim/model.py`); do not edit it by hand.
"""

SECTION_NOTES = {
    "plant": "The plant `num(s)/den(s) e^(-delay s)`, or `gain prod(leads s + 1) / "
             "prod(lags s + 1) e^(-delay s)`, stable and proper, and the simulated process "
             "around it.",
    "autotune": "The tuner settings (`autotuner.settings.TunerSettings`); its sample time is "
                "`[scan] sample_time`.",
    "pid": "The PID settings in place before the test (`autotuner.settings.PidSettings`), "
           "ideal (ISA) form `u = Kp (e + 1/Ti int e dt + Td de/dt)`.",
    "scan": "The simulation's time base (`scan_cycle.config.ScanConfig`).",
    "opcua": "The OPC UA server, its nodes and the security of `autotune opcua` and "
             "`autotune plant-emulator --opcua-server` (`scan_cycle.opcua.settings`; "
             "docs/opcua.md).",
}

_TYPES = {float: "number", int: "whole number", bool: "true or false", str: "string"}


def _type(t) -> str:
    if typing.get_origin(t) is tuple:
        return "list of numbers"
    return _TYPES.get(t, getattr(t, "__name__", str(t)))


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _bounds(meta: dict, default) -> str:
    b = meta.get("bounds", {})
    parts = []
    for key, op in (("above", ">"), ("minval", ">="), ("maxval", "<=")):
        if key in b:
            v = b[key]
            parts.append(f"{op} {v if isinstance(v, str) else _toml(v)}")
    if "choices" in b:
        parts.append("one of " + ", ".join(f"`{c}`" for c in b["choices"]))
    return ", ".join(parts)


def _rows(section: str):
    """(key, type, unit, default, bounds, meaning) of every key of the section."""
    skip = set(INHERITED.get(section, ()))
    for cls in SECTIONS[section]:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name in skip:
                continue
            has_default = f.default is not dataclasses.MISSING
            default = _toml(f.default) if has_default else "required" if f.name == "delay" \
                else "-"
            yield (f.name, _type(hints[f.name]), f.metadata.get("unit") or "-", default,
                   _bounds(f.metadata, f.default), f.metadata.get("doc", ""))
        if section == "plant" and cls.__name__ == "PlantSpec":
            for key, (unit, doc) in FACTORED_FORM.items():
                kind = "number" if key == "gain" else "list of numbers"
                yield key, kind, unit, "-", "non-zero" if key == "gain" else "", doc


def render() -> str:
    """The text of docs/config.md."""
    out = [INTRO.format(default=DEFAULT_TOML)]
    for section in SECTIONS:
        out.append(f"\n## [{section}]\n\n{SECTION_NOTES.get(section, '')}\n\n"
                   "| key | type | unit | default | bounds | meaning |\n"
                   "|---|---|---|---|---|---|\n")
        for row in _rows(section):
            key, *rest = (c.replace("|", "\\|") for c in row)
            out.append(f"| `{key}` | " + " | ".join(rest) + " |\n")
    return "".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT, help="file to write (docs/config.md)")
    args = ap.parse_args(argv)
    args.out.write_text(render(), encoding="utf-8")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
