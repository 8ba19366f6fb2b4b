"""Write the command reference of docs/cli.md (between its two markers) from the argument
parser of ``autotune`` (scan_cycle.cli): every subcommand's usage and every argument with its
default and help.

    python tools/cli_doc.py [--out docs/cli.md]

The text around the markers is kept as it is. tests/docs/test_cli_doc.py fails when the
reference differs from what this writes, so a new subcommand or flag only needs this run again.
"""

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUT = ROOT / "docs" / "cli.md"
BEGIN = "<!-- begin: written by tools/cli_doc.py -->"
END = "<!-- end: written by tools/cli_doc.py -->"
WIDTH = 100  # usage lines wrap here


def _fixed_width(prog: str) -> argparse.HelpFormatter:
    return argparse.HelpFormatter(prog, width=WIDTH)


def _subcommands(parser: argparse.ArgumentParser):
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help for a in sub._choices_actions}
    return [(name, helps.get(name, ""), p) for name, p in sub.choices.items()]


def _argument(action: argparse.Action) -> tuple[str, str, str]:
    if action.option_strings:
        name = ", ".join(action.option_strings)
        if action.nargs != 0:
            name += f" {action.metavar or action.dest.upper()}"
    else:
        name = action.metavar or action.dest.upper()
        if action.nargs == "?":
            name = f"[{name}]"
    default = ""
    if action.default is not None and action.default is not argparse.SUPPRESS \
            and action.nargs != 0:
        default = f"`{action.default}`"
    return f"`{name}`", default, (action.help or "").replace("|", "\\|")


def reference() -> str:
    """The Markdown between the markers."""
    from scan_cycle.cli import _parser

    parser = _parser()
    out = [BEGIN, "", "## Commands", ""]
    subcommands = _subcommands(parser)
    out += [f"- [`autotune {name}`](#autotune-{name}): {text}" for name, text, _ in subcommands]
    for name, text, p in subcommands:
        p.prog = f"autotune {name}"
        p.formatter_class = _fixed_width  # not the terminal's
        usage = p.format_usage().strip().removeprefix("usage: ").splitlines()
        usage = [usage[0], *(line.removeprefix(" " * len("usage: ")) for line in usage[1:])]
        out += ["", f"### autotune {name}", "", text[:1].upper() + text[1:] + ".", "", "```",
                *usage, "```", "",
                "| argument | default | meaning |", "|---|---|---|"]
        for action in p._actions:
            if isinstance(action, argparse._HelpAction) or action.help == argparse.SUPPRESS:
                continue
            out.append("| " + " | ".join(_argument(action)) + " |")
    out += ["", END]
    return "\n".join(out)


def render(text: str) -> str:
    """text (docs/cli.md) with the part between the markers written anew."""
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return head + reference() + tail


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT, help="file to update (docs/cli.md)")
    args = ap.parse_args(argv)
    args.out.write_text(render(args.out.read_text(encoding="utf-8")), encoding="utf-8")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
