"""Rooms one can live in: no module of covplan/fly/ or covplan/mission/ over 500 lines, no
class in them over 300 (the globs find the mission package whether or not it exists yet)."""

from __future__ import annotations

import ast
from pathlib import Path

from cp_helpers import ROOT

MAX_MODULE = 500  # lines
MAX_CLASS = 300  # lines, from the first decorator to the last line of the body
PACKAGES = ("covplan/fly", "covplan/mission")


def too_big(path: Path, shown: Path | None = None) -> list[str]:
    """What in ``path`` (named ``shown``) is over the limits, one readable line each."""
    text = path.read_text()
    shown = shown or path
    out = []
    n = len(text.splitlines())
    if n > MAX_MODULE:
        out.append(f"{shown}: {n} lines (> {MAX_MODULE})")
    for node in ast.walk(ast.parse(text, filename=str(path))):
        if isinstance(node, ast.ClassDef):
            start = min([node.lineno, *(d.lineno for d in node.decorator_list)])
            size = node.end_lineno - start + 1  # type: ignore[operator]
            if size > MAX_CLASS:
                out.append(f"{shown}:{start}: class {node.name} {size} lines (> {MAX_CLASS})")
    return out


def test_no_module_or_class_is_too_big():
    files = [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]
    assert any(p.parent.name == "fly" for p in files)  # the glob finds what it checks
    bad = [line for p in files for line in too_big(p, p.relative_to(ROOT))]
    assert not bad, "\n".join(bad)


def test_the_checker_sees_a_big_module_and_class(tmp_path):
    body = "\n".join(f"    x{k} = {k}" for k in range(MAX_CLASS))
    f = tmp_path / "m.py"
    f.write_text("import dataclasses\n\n\n@dataclasses.dataclass\nclass Big:\n" + body + "\n")
    assert [s.split(": ", 1)[1] for s in too_big(f)] == [
        f"class Big {MAX_CLASS + 2} lines (> {MAX_CLASS})"]
    f.write_text("x = 1\n" * (MAX_MODULE + 1))
    assert too_big(f) == [f"{f}: {MAX_MODULE + 1} lines (> {MAX_MODULE})"]
    f.write_text("class Small:\n" + "\n".join(f"    x{k} = {k}" for k in range(MAX_CLASS - 1)))
    assert too_big(f) == []
