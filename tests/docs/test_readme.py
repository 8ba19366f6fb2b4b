"""The README's Python snippet runs as printed and does what the README says it prints."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"


def _snippets() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


def test_the_readme_has_one_python_snippet():
    assert len(_snippets()) == 1


@pytest.mark.slow
def test_the_readme_python_snippet_runs(capsys):
    namespace = {"__name__": "readme"}
    exec(compile(_snippets()[0], str(README), "exec"), namespace)  # noqa: S102
    out = capsys.readouterr().out.splitlines()
    r = namespace["r"]
    assert r.status == "done" and out[0] == f"done {r.model_used}"
    assert r.model.K == pytest.approx(2.0, rel=1e-3) and r.model.T1 == pytest.approx(10.0, 1e-3)
    text = README.read_text(encoding="utf-8")
    for line in out:  # the README quotes what it prints
        assert f"`{line}`" in text.replace("\n", " "), line
