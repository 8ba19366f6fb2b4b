"""docs/config.md is what tools/config_doc.py writes from the settings dataclasses, and it
names every key the config parser accepts, section by section."""

import importlib.util
import re
from pathlib import Path

import pytest

from scan_cycle.config import ConfigError, parse_config

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("config_doc", ROOT / "tools" / "config_doc.py")
config_doc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(config_doc)


def test_config_md_is_the_generators_output():
    assert (ROOT / "docs" / "config.md").read_text(encoding="utf-8") == config_doc.render(), \
        "docs/config.md is out of date: run python tools/config_doc.py"


def _documented() -> dict[str, set[str]]:
    sections, current = {}, None
    for line in config_doc.render().splitlines():
        if m := re.fullmatch(r"## \[(\w+)\]", line):
            current = sections.setdefault(m[1], set())
        elif current is not None and (m := re.match(r"\| `(\w+)` \|", line)):
            current.add(m[1])
    return sections


def _accepted(text: str) -> list[str]:
    """The names the parser lists as allowed in its error for text."""
    with pytest.raises(ConfigError) as e:
        parse_config(text)
    return re.search(r"\(allowed: ([^)]*)\)", str(e.value))[1].split(", ")


def test_every_section_and_key_the_parser_accepts_is_documented():
    documented = _documented()
    assert sorted(documented) == sorted(_accepted("[no_such_section]\n"))
    plant = "[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n"
    for section, keys in documented.items():
        body = plant.replace("[plant]\n", "[plant]\nno_such_key = 1\n") if section == "plant" \
            else f"{plant}[{section}]\nno_such_key = 1\n"
        assert sorted(keys) == sorted(_accepted(body)), section


def test_bounds_in_the_table_are_the_ones_checked():
    rows = {r[0]: r for r in config_doc._rows("autotune")}
    assert rows["steady_tol"][4] == "> 0.0, <= 0.5" and rows["max_cycles"][4] == "> min_cycles"
    for text, message in (("[autotune]\nsteady_tol = 0.6\n", "steady_tol must be at most 0.5"),
                          ("[autotune]\nmax_cycles = 4\n", "max_cycles must be greater than 4"),
                          ("[scan]\nsample_time = 61.0\n", "sample_time must be at most 60"),
                          ("[pid]\nout_max = -1.0\n", "out_max must be greater than 0.0")):
        with pytest.raises(ConfigError, match=message):
            parse_config("[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n" + text)
