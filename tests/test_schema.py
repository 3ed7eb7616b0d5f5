"""The JSON Schema of mission files: shipped as generated, met by every bundled mission, failed
by the malformed ones of the catalogue, and in agreement with the parsers key by key.

The parsers stay the authority (their one-line errors); the schema is written from the section
dataclasses' metadata. The probes below walk the generated schema over two full missions and
hold each key's bounds, choices, types and nulls against ``parse_mission``, so a key added to
a parser but not to its dataclass (or the reverse), or a bound that differs, fails here.
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import yaml
from cp_helpers import ROOT
from test_bad_inputs import BAD_NAMES
from test_bad_inputs import MISSION as CATALOGUE_MISSION
from test_mission import BASE, CASES, GEO_CASES, _set
from typer.testing import CliRunner

from covplan.cli import app
from covplan.errors import InputError
from covplan.mission import parse_mission
from covplan.mission.schema import SHIPPED, mission_schema, schema_text, shipped_text

SCHEMA = mission_schema()
VALIDATOR = jsonschema.Draft7Validator(SCHEMA)
SRC = Path("/nowhere/m.yaml")

#: Bundled missions: every YAML of missions/ and examples/.
BUNDLED = sorted([*(ROOT / "missions").glob("*.yaml"), *(ROOT / "examples").rglob("*.yaml")])
MODELINE = re.compile(r"^# yaml-language-server: \$schema=(\S+)$", re.M)


def valid(doc: Any) -> bool:
    return VALIDATOR.is_valid(doc)


def test_the_shipped_schema_is_the_generated_one(update_golden):
    if update_golden:
        SHIPPED.write_text(schema_text(), encoding="utf-8")
    assert shipped_text() == schema_text(), \
        "covplan/mission/mission.schema.json is stale: pytest tests/test_schema.py --update-golden"


def test_the_schema_is_a_draft_07_schema_with_nothing_beside_a_ref():
    # draft-07: what editors' YAML support validates; it ignores keywords beside a $ref
    doc = json.loads(shipped_text())
    jsonschema.Draft7Validator.check_schema(doc)
    assert doc["$schema"] == "http://json-schema.org/draft-07/schema#"

    def refs(node):
        if isinstance(node, dict):
            if "$ref" in node:
                assert set(node) == {"$ref"}, node
                yield node["$ref"]
            for v in node.values():
                yield from refs(v)
        elif isinstance(node, list):
            for v in node:
                yield from refs(v)

    targets = set(refs(doc))
    assert targets and all(r.startswith("#/definitions/") for r in targets)
    assert {r.rsplit("/", 1)[1] for r in targets} == set(doc["definitions"])


def test_covplan_schema_prints_the_shipped_file():
    r = CliRunner().invoke(app, ["schema"])
    assert r.exit_code == 0, r.output
    assert r.stdout == shipped_text()
    assert json.loads(r.stdout)["title"] == "covplan mission"


def test_the_package_data_holds_the_schema():
    text = (ROOT / "pyproject.toml").read_text()
    assert '"covplan.mission" = ["mission.schema.json"]' in text
    assert SHIPPED.parent == ROOT / "covplan" / "mission"


@pytest.mark.parametrize("path", BUNDLED, ids=[p.name for p in BUNDLED])
def test_bundled_missions_validate_and_name_the_schema(path):
    text = path.read_text()
    errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}"
              for e in VALIDATOR.iter_errors(yaml.safe_load(text))]
    assert not errors, errors
    m = MODELINE.search(text)
    assert m is not None and text.startswith(m.group(0)), "no yaml-language-server line first"
    assert (path.parent / m.group(1)).resolve() == SHIPPED.resolve()


# ------------------------------------------------------------------ the catalogue of bad missions

#: Malformed missions of tests/test_mission.py's CASES that a JSON Schema cannot refuse: the
#: parsers alone do (the message the parser gives -> why the schema cannot).
NOT_EXPRESSIBLE = {
    "agents[1].name: duplicate agent name 'a'": "a name unique across the list's items",
    "agents[1].position: agents 'a' and 'b' start": "a separation between starts",
    "footprint.beta: expected alpha > beta": "a comparison of two keys",
    "fly.stall_time: expected less than fly.link_timeout (2 s": "a comparison of two keys",
    "footprint.beta: expected a finite number": "NaN: JSON has no NaN and the bounds let it by",
    "planner.dt: expected a finite number": "infinity: JSON has none and the bounds let it by",
    "events[0].leave: no agent 'zz'": "a name that refers to the team",
    "fly.vehicles.q: unknown key": "the vehicles' keys are the agents' names",
    "fly.spares.a: 'a' is already an agent": "a spare's name against the team's",
    "agents.standoff: expected a stand-off above": "a comparison with collision.rho",
    "agents.altitude: expected [min, max]": "min <= max within a list",
    "footprint.transition: expected the camera's distance band [1.25, 3.75] m wider than 4":
        "the camera's band (camera, footprint.D) against footprint.transition",
    "agents[0].footprint.transition_deg: expected half the field of view (2 deg) between":
        "the camera's field of view against footprint.transition_deg",
    "camera.gsd_mm: expected a ground sampling distance reached beyond range min (1 m)":
        "gsd_mm, image_px and fov_deg against range",
}


@pytest.mark.parametrize("path,value,message", CASES, ids=[c[2].split(":")[0] + str(i)
                                                              for i, c in enumerate(CASES)])
def test_the_malformed_missions_of_the_catalogue_fail_the_schema(path, value, message):
    raw = copy.deepcopy(BASE)
    _set(raw, path, value)
    assert valid(BASE)
    # exactly the listed ones pass: a stricter schema shortens the list
    assert valid(raw) == (message in NOT_EXPRESSIBLE), message


@pytest.mark.parametrize("geo,message", GEO_CASES)
def test_the_bad_geo_anchors_fail_the_schema(geo, message):
    raw = {"agents": [{"name": "a", "position": [0, 0, 1]}], **yaml.safe_load(geo)}
    assert not valid(raw), message


@pytest.mark.parametrize("name", BAD_NAMES)
def test_the_refused_agent_names_fail_the_schema(name):
    raw = copy.deepcopy(CATALOGUE_MISSION)
    raw["agents"][1]["name"] = name
    assert not valid(raw)
    raw["agents"][1]["name"] = "uav9"
    assert valid(raw)


def test_what_tests_bad_inputs_refuses_that_no_schema_can():
    # tests/test_bad_inputs.py's unsafe plans pass the schema: separations and geometry
    base = copy.deepcopy(CATALOGUE_MISSION)
    unsafe = {
        "a join at t=0 on another agent (a separation)":
            {"events": [{"t": 0.0, "join": {"name": "uav3", "position": [-1.5, -1.5, 0.5]}}]},
        "a later join where an agent then is (the planner's)":
            {"events": [{"t": 0.2, "join": {"name": "uav3", "position": [-1.5, -1.5, 0.55]}}]},
        "starts closer than rho (a separation)": {"agents": [
            base["agents"][0], {**base["agents"][1], "position": [-1.5, -1.2, 0.5]}]},
        "a start on an obstacle (a separation)": {"obstacles": [[-1.5, 1.5, 1.2]]},
        "a start inside the structure (its geometry)": {"agents": [
            {**base["agents"][0], "position": [0.0, 0.0, 1.0]}, base["agents"][1]]},
        "a vehicle's impossible port (read when connecting)":
            {"fly": {"vehicles": {"uav1": {"connection": "udpin:127.0.0.1:99999"}}}},
    }
    for why, change in unsafe.items():
        assert valid({**base, **change}), why
    # a duplicate key is the YAML reader's (covplan.io.files): no document reaches a schema


def test_geo_from_structure_needs_a_structure_or_landmarks():
    raw = {"agents": [{"name": "a", "position": [0, 0, 1]}], "geo": "from-structure"}
    assert not valid(raw)
    assert valid({**raw, "landmarks": "lm.ply"})
    assert valid({**raw, "structure": {"path": "s.laz"}})


def test_min_gain_as_a_percentage():
    for text, ok in [("0.1%", True), (" 5 %", True), ("0%", True), ("99.5%", True),
                     ("100%", False), ("-1%", False), ("x%", False), ("5", False)]:
        raw = copy.deepcopy(BASE)
        raw["planner"] = {"exchange": {"min_gain": text}}
        assert valid(raw) == ok, text
        try:
            parse_mission(raw, SRC)
            parsed = True
        except InputError:
            parsed = False
        assert parsed == ok, text


# ------------------------------------------------------------------ the schema against the parsers

FULL = {
    "name": "full",
    "landmarks": "lm.ply",
    "structure": {"path": "s.ply", "voxel": 0.1, "k": 10,
                  "crop": {"x_min": -5, "x_max": 5, "y_min": -5, "y_max": 5, "z_min": 0,
                           "z_max": 5},
                  "max_landmarks": 1000, "offset": [0, 0, 0], "classes": [6],
                  "drop_underside": True, "units": "auto"},
    "footprint": {"D": 2.5, "alpha": 0.515, "beta": 0.485, "gamma": 1.0},
    "collision": {"rho": 0.5, "structure": False},
    "camera": {"fov_deg": 90, "range": [1, 4], "pitch": [-90, 90], "gsd_mm": 2.0,
               "image_px": 4000, "max_incidence_deg": 80},
    "agents": [{"name": "a", "position": [0, 0, 1], "direction": [1, 0, 0],
                "footprint": {"D": 2.0, "alpha": 0.6, "beta": 0.4, "gamma": 0.5,
                              "model": "camera", "transition_deg": 3.0, "transition": 0.2,
                              "attraction": 0.1},
                "camera": {"fov_deg": [80, 60], "range": [1, 3], "pitch": [-60, 30]}},
               {"name": "b", "position": [3, 0, 1]}],
    "planner": {"duration": 10, "dt": 0.01, "max_speed": 0.5, "max_turn_rate": 1, "gain_v": 1,
                "gain_w": 1, "turn_below": 0.05, "grad_tol": 0.01, "seed": 0,
                "initial_assignment": "best",
                "bounds": {"min": [-10, -10, 0], "max": [10, 10, 10]},
                "exchange": {"speed_below": 0.05, "min_interval": 1, "max_interval": 5,
                             "partner": "border", "range": 10, "min_gain": 0.01,
                             "round_robin_every": 4},
                "line_of_sight": False},
    "events": [{"t": 1, "leave": "b"},
               {"t": 2, "join": {"name": "c", "position": [0, 3, 1], "direction": [0, 1, 0]}}],
    "smooth": {"speed": 0.5, "accel": 1, "yaw_rate": 1, "rate": 50, "sync": "always"},
    "fly": {"stream_rate": 50, "takeoff_altitude": 1, "link_timeout": 2, "max_error": 1,
            "hold": 5, "on_abort": "hold", "on_finish": "land",
            "vehicles": {"a": {"connection": "udpin:0.0.0.0:14540", "origin": [0, 0, 0],
                               "gimbal": "auto", "ground": "auto", "airborne_start": False,
                               "autopilot": "px4", "signing_key": "a.key", "drag": 0.5}},
            "signing_key": "fleet.key",
            "ready_timeout": 120, "start_tolerance": 0.1, "start_timeout": 30, "capture": False,
            "ground_tolerance": 0.5, "still_speed": 0.1, "on_vehicle_loss": "abort",
            "battery_reserve": 20, "on_leave": "land", "reconfigure_lead": 1.5,
            "spares": {"s1": {"connection": "udpin:0.0.0.0:14541"}}, "max_transit": 100,
            "rest_time": 2, "rest_spread": 0.25, "home_tolerance": 1, "max_speed": 20,
            "drag": 1.0, "stall_time": 0.5, "silence_abort": 10},
    "obstacles": [[8, 8, 8]],
    "geo": {"lat": 47.5, "lon": 8.5, "alt": 400, "heading": 90},
    "export": {"autopilot": "px4", "tolerance": 0.1, "yaw_tolerance": 10, "speed": 1,
               "acceptance_radius": 0.3, "capture": False, "stagger": 0, "fence_margin": 2,
               "px4_altitude": "ground", "px4_heading_height": 2, "px4_alt_acceptance": 0.3},
    "sweep": {"security": "cluster/client.yaml"},
}
LAYOUT = {"agents": {"count": 3, "layout": "ring", "standoff": 3.0, "altitude": [0, 5],
                     "names": "d"},
          "planner": {"bounds": {"min": [-10, -10, 0], "max": [10, 10, 10]}}}
DOCS = [FULL, LAYOUT]

#: Refusals of a value the schema accepts at or inside a bound: a parser's check of two values
#: together (the probe moved one of them past the other).
CROSS_FIELD = ("expected alpha > beta", "expected max_interval >= min_interval",
               "expected dt <= duration", "min < max", "min <= max", "has a fixed camera",
               "outside its camera's pitch limits", "expected a stand-off above", "time order",
               "wider than 4 transitions", "expected half the field of view",
               "expected transition_deg below camera.max_incidence_deg",
               "expected a ground sampling distance reached beyond range min",
               "expected a field of view below 180 deg with gsd_mm",
               "expected less than fly.link_timeout")


def _deref(s: dict[str, Any]) -> tuple[dict[str, Any], str | None]:
    """A reference (bare, or the one member of an allOf beside other keywords) resolved."""
    if "allOf" in s and len(s["allOf"]) == 1:
        s = {**s["allOf"][0], **{k: v for k, v in s.items() if k != "allOf"}}
    ref = s.get("$ref")
    if ref is None:
        return s, None
    name = ref.rsplit("/", 1)[1]
    target = SCHEMA["definitions"][name]
    return {**target, **{k: v for k, v in s.items() if k != "$ref"}}, name


def _branches(s: dict[str, Any]) -> list[tuple[dict[str, Any], str | None]]:
    s, name = _deref(s)
    if "anyOf" in s:
        return [b for sub in s["anyOf"] for b in _branches(sub)]
    return [(s, name)]


def _branch_for(s: dict[str, Any], value: Any) -> tuple[dict[str, Any], str | None]:
    kind = {dict: "object", list: "array", str: "string", bool: "boolean"}.get(type(value))
    if kind is None:
        kind = "number"
    for b, name in _branches(s):
        t = b.get("type")
        if t == kind or (kind == "number" and t == "integer") or \
                (kind == "string" and "enum" in b and t is None):
            return b, name
    raise AssertionError(f"no branch of {s} for {value!r}")


def _where(path: tuple) -> str:
    out = ""
    for k in path:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else k)
    return out


def _walk(value: Any, s: dict[str, Any], path: tuple, owner: str, key: str | None):
    """(kind, path, schema branch, owner def, key): every object and leaf of ``value``."""
    b, name = _branch_for(s, value)
    if isinstance(value, dict):
        yield "object", path, b, owner, key
        for k, v in value.items():
            if "properties" in b:
                yield from _walk(v, b["properties"][k], (*path, k), name or owner, k)
            else:
                yield from _walk(v, b["additionalProperties"], (*path, k), name or owner, None)
    elif isinstance(value, list):
        yield "leaf", path, b, owner, key
        for i, v in enumerate(value):
            yield from _walk(v, b["items"], (*path, i), owner, None)
    else:
        yield "leaf", path, b, owner, key


def _put(doc: dict[str, Any], path: tuple, value: Any) -> dict[str, Any]:
    doc = copy.deepcopy(doc)
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return doc


def _refusal(doc: dict[str, Any]) -> str | None:
    """The parser's error without the file, or None when it accepts."""
    try:
        parse_mission(doc, SRC)
    except InputError as exc:
        text = str(exc)
        assert text.startswith(f"{SRC}: "), text
        return text[len(str(SRC)) + 2:]
    return None


def _names(refusal: str | None, where: str) -> bool:
    """The refusal is about the key at ``where`` (or inside it, or the list it is an item of)."""
    if refusal is None:
        return False
    key = refusal.split(": ", 1)[0]
    return key == where or key.startswith((where + ".", where + "[")) or \
        (where.startswith(key + "[") and "]" in where[len(key):])


def _agree_accept(doc: dict[str, Any], where: str, what: str) -> None:
    assert valid(doc), (where, what)
    r = _refusal(doc)
    assert r is None or any(c in r for c in CROSS_FIELD), (where, what, r)


def _agree_refuse(doc: dict[str, Any], where: str, what: str) -> None:
    assert not valid(doc), (where, what, "the schema accepts it")
    r = _refusal(doc)
    assert _names(r, where), (where, what, r)


def _probes():
    for doc in DOCS:
        for kind, path, b, owner, key in _walk(doc, SCHEMA, (), "Mission", None):
            yield doc, kind, path, b, owner, key


@pytest.mark.parametrize("doc", DOCS, ids=["full", "layout"])
def test_the_probe_missions_parse_and_validate(doc):
    assert valid(doc)
    assert _refusal(doc) is None


def test_every_key_of_the_schema_is_probed():
    seen = {(owner, key) for _, _, _, _, owner, key in _probes() if key is not None}
    keys = {("Mission", k) for k in SCHEMA["properties"]}
    for name, d in SCHEMA["definitions"].items():
        keys |= {(name, k) for k in d.get("properties", {})}
    assert keys - seen == set(), "add these keys to FULL or LAYOUT"


def test_every_mapping_allows_the_keys_the_parser_allows():
    for doc, kind, path, b, _, _ in _probes():
        if kind != "object" or "properties" not in b:
            continue
        where = _where((*path, "zz_unknown"))
        bad = _put(doc, (*path, "zz_unknown"), 1) if path else {**doc, "zz_unknown": 1}
        assert not valid(bad), where
        r = _refusal(bad)
        assert r is not None and r.startswith(f"{where}: unknown key"), (where, r)
        allowed = set(r.rsplit("expected one of ", 1)[1].split(", "))
        assert allowed == set(b["properties"]), (where, allowed ^ set(b["properties"]))


def _numeric_probes(b: dict[str, Any]) -> list[tuple[float, bool]]:
    """(value, inside) at and beyond each bound of a number or integer branch."""
    step = 1 if b.get("type") == "integer" else 1e-6
    out = []
    if "minimum" in b:
        out += [(b["minimum"], True), (b["minimum"] - step, False)]
    if "exclusiveMinimum" in b:
        out += [(b["exclusiveMinimum"], False), (b["exclusiveMinimum"] + step, True)]
    if "maximum" in b:
        out += [(b["maximum"], True), (b["maximum"] + step, False)]
    if "exclusiveMaximum" in b:
        out += [(b["exclusiveMaximum"], False), (b["exclusiveMaximum"] - step, True)]
    if b.get("type") == "integer":
        base = b.get("minimum", b.get("exclusiveMinimum", 0))
        out.append((base + 1.5, False))
    return out


def test_the_bounds_and_whole_numbers_are_the_parsers():
    n = 0
    for doc, kind, path, b, _, _ in _probes():
        if kind != "leaf" or b.get("type") not in ("number", "integer"):
            continue
        where = _where(path)
        for value, inside in _numeric_probes(b):
            n += 1
            probe = _put(doc, path, value)
            (_agree_accept if inside else _agree_refuse)(probe, where, repr(value))
    assert n > 100


def test_the_choices_are_the_parsers():
    n = 0
    for doc, kind, path, b, _, _ in _probes():
        if kind != "leaf" or "enum" not in b:
            continue
        where = _where(path)
        for choice in b["enum"]:
            _agree_accept(_put(doc, path, choice), where, choice)
            n += 1
        wrong = _put(doc, path, "zz-no-such-choice")
        _agree_refuse(wrong, where, "a wrong choice")
        listed = re.search(r"expected one of (.*), got 'zz-no-such-choice'", _refusal(wrong))
        assert listed and set(listed.group(1).split(", ")) == set(b["enum"]), (where, listed)
    assert n > 15


def test_the_types_are_the_parsers():
    wrong = {"number": "x", "integer": "x", "boolean": "yes", "string": 5, "array": True}
    for doc, kind, path, b, _, _ in _probes():
        if kind != "leaf":
            continue
        t = "string" if "enum" in b else b.get("type")
        if t in wrong and path[-1] != "min_gain":  # min_gain: a number or a "P%" string
            _agree_refuse(_put(doc, path, wrong[t]), _where(path), f"not a {t}")


def test_null_is_allowed_where_the_parser_allows_it():
    for doc, _, path, _, _, _ in _probes():
        if not path:
            continue
        probe = _put(doc, path, None)
        where = _where(path)
        parsed = not _names(_refusal(probe), where)
        assert valid(probe) == parsed, (where, "schema", valid(probe), "parser", parsed)
