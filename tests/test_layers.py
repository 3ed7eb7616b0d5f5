"""The package map: a lower package never imports a higher one, nor a sibling stage.

    io  <-  mission  <-  plan  <-  extract, smooth  <-  fly, report  <-  sweep, export, agent  <-  cli

Every import in every module is checked, the ones inside functions too, by walking the AST.

Inside covplan.fly the same rule holds between its rooms (FLY_LEVELS): a module imports only
lower ones, so the pilot and the supervisor (one level) never import each other, the flight
composes them, and the simulated fleet knows nothing of the flight; and the rooms that are
the single place of something stay so (the link reads the datagrams, the supervisor aborts).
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
    "covplan.agent": 6,  # one process per agent: the planner's kernels, the flight's code
    "covplan.cli": 9,
    "covplan.__main__": 10,  # `python -m covplan`: the command line, as covplan.cli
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
    "covplan.mission.sweep": 1,
    "covplan.mission.agents": 2, "covplan.mission.events": 3, "covplan.mission.mission": 4,
    "covplan.mission.schema": 5, "covplan.mission": 6,
}
def test_the_mission_sections_import_downwards():
    bad = []
    for path in sorted((PACKAGE / "mission").rglob("*.py")):
        me = module_name(path)
        assert me in MISSION_RANKS, f"{path}: no rank for {me} in MISSION_RANKS"
        for line, target in imports_of(path):
            if target.startswith("covplan.mission") and MISSION_RANKS[target] >= MISSION_RANKS[me]:
                bad.append(f"{path.relative_to(ROOT)}:{line} ({me}) imports {target}")
    assert not bad, "\n".join(bad)


# The rooms of covplan.fly and their levels: a module may import only lower levels.
FLY_LEVELS = {
    "_mavlink": 0, "frames": 0,  # pymavlink behind one module; frame conversions
    "signing": 0,  # MAVLink 2 signing: keys, the check, the timestamps kept
    "telemetry": 0,  # the positions that are poses (jumps), the rest pose
    "link_store": 1,  # what a link keeps of each message
    "options": 1, "replan": 1,  # the options and errors; the re-planning core (numerical)
    "pause": 0,  # the team's pause while it re-plans: one time map on its references (numpy)
    "memory": 0,  # the flying process's memory map kept from khugepaged (both ends)
    # the simulated fleet: the vehicle's MAVLink side, its autopilot's behaviour, the mission
    # transfers; the vehicle model, the mission executor; the fleet
    "sim_link": 1, "sim_autopilot": 1, "sim_mission_transfer": 1, "sim_mission_modes": 1,
    "sim_mission_px4": 1,
    "sim_vehicle": 2, "sim_mission": 2, "sim": 3,
    "link": 2, "replan_worker": 2,  # a vehicle's MAVLink session; the re-planning process
    "state": 3, "mission_protocol": 3,  # what the parts share; the mission protocol
    "prepare": 4, "folder": 4,  # a vehicle's preparation; the records
    "stalls": 4,  # covplan's own stalls, told from the vehicles' losses
    "stream": 5, "reconfigure": 5,  # the setpoint streams; the team's re-planning
    "pilot": 6, "supervisor": 6,  # a vehicle's phases; the fleet's watchdog
    "fly": 7,  # the composition
    "auto": 8,  # fly --auto
}


def fly_imports(path: Path) -> list[tuple[int, str]]:
    """The covplan.fly modules ``path`` imports (their names in the package), with lines."""
    found = []
    for line, target in imports_of(path):
        if target.startswith("covplan.fly."):
            found.append((line, target.split(".")[2]))
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):  # from covplan.fly import _mavlink
        if isinstance(node, ast.ImportFrom) and node.module == "covplan.fly":
            found += [(node.lineno, a.name) for a in node.names]
    return found


def test_every_fly_module_has_a_level():
    names = {p.stem for p in (PACKAGE / "fly").glob("*.py")} - {"__init__"}
    assert names - set(FLY_LEVELS) == set(), "place the new module in FLY_LEVELS"


def test_no_fly_module_imports_its_level_or_above():
    bad = []
    for path in sorted((PACKAGE / "fly").glob("*.py")):
        me = path.stem
        if me == "__init__":
            continue
        for line, other in fly_imports(path):
            if other not in FLY_LEVELS:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports unknown covplan.fly.{other}")
            elif other != me and FLY_LEVELS[other] >= FLY_LEVELS[me]:
                bad.append(f"{path.relative_to(ROOT)}:{line} ({me}, level {FLY_LEVELS[me]}) "
                           f"imports covplan.fly.{other} (level {FLY_LEVELS[other]})")
    assert not bad, "\n".join(bad)


def test_the_simulated_fleet_and_the_flight_know_nothing_of_each_other():
    """The built-in fleet speaks MAVLink as a vehicle would, built on _mavlink, frames and
    signing (the protocol's own signing, shared by both ends) and memory (the process's memory
    map kept from khugepaged, by whichever end runs first) only; the flight never reaches
    into it (tests and `covplan sim` put them together)."""
    bad = []
    for path in sorted((PACKAGE / "fly").glob("*.py")):
        sim_side = path.stem.startswith("sim")
        for line, other in fly_imports(path):
            if other in ("_mavlink", "frames", "signing", "memory"):
                continue
            if other.startswith("sim") != sim_side:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports covplan.fly.{other}")
    assert not bad, "\n".join(bad)


def test_the_fly_checker_sees_a_violation(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("from covplan.fly import _mavlink as mv, link\n\ndef g():\n"
                 "    from covplan.fly.supervisor import Supervisor\n")
    assert sorted(fly_imports(f)) == [(1, "_mavlink"), (1, "link"), (4, "supervisor")]


def uses(attr: str) -> set[str]:
    """The covplan.fly modules whose code calls ``<something>.<attr>(``."""
    out = set()
    for path in (PACKAGE / "fly").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                    node.func.attr == attr:
                out.add(path.stem)
    return out


def test_the_single_places_of_the_flight():
    """The link is the one place that reads a vehicle's datagrams (recv_match: the simulated
    fleet reads its own side); the supervisor the one place that aborts the flight (sets
    the fleet's abort Event, which everybody else only waits on)."""
    flight_side = {m for m in FLY_LEVELS if not m.startswith("sim")}
    assert uses("recv_match") & flight_side == {"link"}
    setters = set()
    for path in (PACKAGE / "fly").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                    node.func.attr == "set" and isinstance(node.func.value, ast.Attribute) and \
                    node.func.value.attr == "abort":
                setters.add(path.stem)
    assert setters == {"supervisor"}


def test_no_two_test_files_share_a_name():
    """pytest imports test files by their base name (rootdir, no __init__.py): a second
    tests/*/test_x.py shadows the first, and every ``from test_x import ...`` then fails."""
    seen: dict[str, list[str]] = {}
    for p in sorted((ROOT / "tests").rglob("test_*.py")):
        seen.setdefault(p.name, []).append(str(p.relative_to(ROOT)))
    assert {k: v for k, v in seen.items() if len(v) > 1} == {}
