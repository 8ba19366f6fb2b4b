"""docs/cli.md's command reference is what tools/cli_doc.py writes from the parser."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("cli_doc", ROOT / "tools" / "cli_doc.py")
cli_doc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cli_doc)


def test_cli_md_reference_is_the_generators_output():
    text = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    assert text == cli_doc.render(text), "docs/cli.md is out of date: run python tools/cli_doc.py"


def test_the_reference_names_every_subcommand_and_flag():
    from scan_cycle.cli import _parser

    ref = cli_doc.reference()
    for name, _, parser in cli_doc._subcommands(_parser()):
        assert f"### autotune {name}\n" in ref
        for action in parser._actions:
            for flag in action.option_strings:
                assert flag in ("-h", "--help") or f"`{flag}" in ref, flag
