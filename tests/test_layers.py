"""The package map: a lower package never imports a higher one, nor a sibling stage.

    io  <-  mission  <-  plan  <-  extract, smooth  <-  fly, report  <-  sweep, export  <-  cli

Every import in every module is checked, the ones inside functions too, by walking the AST.
"""

from __future__ import annotations

import ast
from pathlib import Path

from cp_helpers import ROOT

PACKAGE = ROOT / "covplan"

# The layer of each top-level unit of covplan; a unit may import only lower layers and itself.
LAYERS = {
    "covplan": 0,  # __init__ (the version)
    "covplan.errors": 0,
    "covplan.io": 1,
    "covplan.mission": 2,
    "covplan.plan": 3,
    "covplan.extract": 4,
    "covplan.smooth": 4,
    "covplan.fly": 5,
    "covplan.report": 5,
    "covplan.sweep": 6,
    "covplan.export": 6,
    "covplan.cli": 9,
}


def unit(module: str) -> str:
    """The layered unit of a dotted module name: covplan.plan.kernels -> covplan.plan."""
    parts = module.split(".")
    return ".".join(parts[:2])


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
            # `from covplan import io` names a unit too
            if node.module == "covplan":
                found += [(node.lineno, f"covplan.{a.name}") for a in node.names
                          if (PACKAGE / a.name).is_dir() or (PACKAGE / f"{a.name}.py").exists()]
    return [(line, m) for line, m in found if m == "covplan" or m.startswith("covplan.")]


def test_every_module_belongs_to_a_layer():
    for path in sorted(PACKAGE.rglob("*.py")):
        assert unit(module_name(path)) in LAYERS, f"{path}: no layer for {unit(module_name(path))}"


def test_no_module_imports_upwards_or_across():
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        me = unit(module_name(path))
        for line, target in imports_of(path):
            other = unit(target)
            if other == "covplan" and target == "covplan":
                continue
            if other not in LAYERS:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports unknown {target}")
            elif other != me and LAYERS[other] >= LAYERS[me]:
                bad.append(f"{path.relative_to(ROOT)}:{line} ({me}, layer {LAYERS[me]}) imports "
                           f"{target} (layer {LAYERS[other]})")
    assert not bad, "\n".join(bad)


def test_the_checker_sees_a_violation(tmp_path):
    # The walk must find imports inside functions, or the test above proves nothing.
    f = tmp_path / "m.py"
    f.write_text("from covplan import __version__, io\n\ndef g():\n    from covplan.cli import app\n")
    assert sorted(imports_of(f)) == [(1, "covplan"), (1, "covplan.io"), (4, "covplan.cli")]


# Inside covplan.mission: the shared checks and the key metadata at the bottom, a section
# imports only lower ranks, the top level reads the sections, the schema writer reads all of it
# and nothing in the package reads the writer (covplan schema and the tests do).
MISSION_RANKS = {
    "covplan.mission.validate": 0, "covplan.mission.keys": 0,
    "covplan.mission.footprint": 1, "covplan.mission.collision": 1, "covplan.mission.camera": 1,
    "covplan.mission.structure": 1, "covplan.mission.planner": 1, "covplan.mission.smooth": 1,
    "covplan.mission.fly": 1, "covplan.mission.export": 1, "covplan.mission.geo": 1,
    "covplan.mission.agents": 2, "covplan.mission.events": 3, "covplan.mission.mission": 4,
    "covplan.mission.schema": 5, "covplan.mission": 6,
}
MAX_MODULE_LINES = 500
MAX_CLASS_LINES = 300


def test_the_mission_sections_import_downwards():
    bad = []
    for path in sorted((PACKAGE / "mission").rglob("*.py")):
        me = module_name(path)
        assert me in MISSION_RANKS, f"{path}: no rank for {me} in MISSION_RANKS"
        for line, target in imports_of(path):
            if target.startswith("covplan.mission") and MISSION_RANKS[target] >= MISSION_RANKS[me]:
                bad.append(f"{path.relative_to(ROOT)}:{line} ({me}) imports {target}")
    assert not bad, "\n".join(bad)


def test_no_mission_module_or_class_is_too_long():
    bad = []
    for path in sorted((PACKAGE / "mission").rglob("*.py")):
        text = path.read_text()
        if len(text.splitlines()) > MAX_MODULE_LINES:
            bad.append(f"{path.relative_to(ROOT)}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > MAX_CLASS_LINES:
                bad.append(f"{path.relative_to(ROOT)}: class {node.name} "
                           f"{node.end_lineno - node.lineno + 1} lines")
    assert not bad, "\n".join(bad)
