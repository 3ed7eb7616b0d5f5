"""Mission files: the bundled ones load; every kind of bad value is a one-line error."""

from __future__ import annotations

import copy
import re
from pathlib import Path

import pytest
import yaml
from cp_helpers import ROOT

from covplan.errors import InputError
from covplan.mission import load_mission, parse_mission

MISSIONS = sorted((ROOT / "missions").glob("*.yaml"))


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_bundled_missions_load(path):
    m = load_mission(path)
    assert m.agents
    assert m.structure is not None and m.structure.path.exists()


def test_paper_sim_matches_section_vii():
    m = load_mission(ROOT / "missions/paper_sim.yaml")
    assert len(m.agents) == 4
    fp = m.footprint
    assert (fp.D, fp.alpha, fp.beta, fp.gamma) == (2.5, 0.515, 0.485, 1.0)
    assert m.planner.duration == 100.0 and m.planner.exchange.min_interval == 1.0


def test_frost_lab_matches_section_viii():
    m = load_mission(ROOT / "missions/frost_lab.yaml")
    assert len(m.agents) == 2 and m.footprint.D == 1.3 and m.footprint.gamma == 0.5
    crop = m.structure.options.crop
    assert (crop.z_min, crop.z_max) == (0.5, 1.1)


BASE = {
    "name": "t",
    "footprint": {"D": 2.5, "alpha": 0.515, "beta": 0.485, "gamma": 1.0},
    "agents": [{"name": "a", "position": [0, 0, 0]}, {"name": "b", "position": [3, 0, 0]},
               {"name": "c", "position": [0, 3, 0]}],
}


def _set(d, path, value):
    keys = path.split(".")
    for k in keys[:-1]:
        d = d[int(k)] if isinstance(d, list) else d.setdefault(k, {})
    if value is _DEL:
        del d[keys[-1]]
    elif isinstance(d, list):
        d[int(keys[-1])] = value
    else:
        d[keys[-1]] = value


_DEL = object()

CASES = [
    ("agents.2.position", [1, 2], "agents[2].position: expected 3 numbers, got 2"),
    ("agents.0.name", _DEL, "agents[0].name: missing required key"),
    ("agents.1.name", "a", "agents[1].name: duplicate agent name 'a'"),
    ("agents.1.position", [0, 0, 0.005], "agents[1].position: agents 'a' and 'b' start"),
    ("agents.0.direction", [0, 0, 0], "agents[0].direction: expected a non-zero direction"),
    ("agents", [], "agents: expected at least one agent"),
    ("footprint.D", 0, "footprint.D: expected a number > 0"),
    ("footprint.D", "far", "footprint.D: expected a number, got a string"),
    ("footprint.alpha", 0.4, "footprint.beta: expected alpha > beta"),
    ("footprint.gamma", -1, "footprint.gamma: expected a number >= 0"),
    ("footprint.beta", float("nan"), "footprint.beta: expected a finite number"),
    ("footprint.dee", 1, "footprint.dee: unknown key (did you mean 'D'?)"),
    ("footprint.model", "pinhole", "footprint.model: expected one of paper, camera"),
    ("footprint.attraction", 0, "footprint.attraction: expected a number > 0"),
    ("footprint.transition_deg", 45, "footprint.transition_deg: expected a number <= 30"),
    ("footprint", {"model": "camera", "transition": 2.0},
     "footprint.transition: expected the camera's distance band [1.25, 3.75] m wider than 4"),
    ("agents.0", {"name": "a", "position": [0, 0, 0], "footprint": {"model": "camera"},
                  "camera": {"fov_deg": 4}},
     "agents[0].footprint.transition_deg: expected half the field of view (2 deg) between"),
    ("camera.gsd_mm", 2.0, "camera.image_px: expected image_px with gsd_mm"),
    ("camera.image_px", 4000.5, "camera.image_px: expected a whole number"),
    ("camera.fov_deg", [200, 50], "camera.fov_deg: expected [h, v] degrees each in (0, 180)"),
    ("camera.fov_deg", [80, 50, 3], "camera.fov_deg: expected 2 numbers, got 3"),
    ("camera.max_incidence_deg", 95, "camera.max_incidence_deg: expected a number <= 90"),
    ("camera", {"gsd_mm": 0.1, "image_px": 100, "range": [1, 4]},
     "camera.gsd_mm: expected a ground sampling distance reached beyond range min (1 m)"),
    ("colision", {"rho": 1}, "colision: unknown key (did you mean 'collision'?)"),
    ("collision.rho", -0.1, "collision.rho: expected a number >= 0"),
    ("planner.exchange.partner", "closest", "planner.exchange.partner: expected one of"),
    ("planner.exchange.round_robin_every", 0,
     "planner.exchange.round_robin_every: expected a number >= 1"),
    ("planner.exchange.round_robin_every", 2.5,
     "planner.exchange.round_robin_every: expected a whole number"),
    ("planner.exchange.round_robin_evry", 2,
     "planner.exchange.round_robin_evry: unknown key (did you mean 'round_robin_every'?)"),
    ("planner.dt", float("inf"), "planner.dt: expected a finite number"),
    ("agents.0.footprint", {"D": -2}, "agents[0].footprint.D: expected a number > 0"),
    ("events", [{"t": 5, "leave": "zz"}], "events[0].leave: no agent 'zz'"),
    ("smooth.speed", 0, "smooth.speed: expected a number > 0"),
    ("fly.vehicles", {"q": {"connection": "udp:x"}}, "fly.vehicles.q: unknown key"),
    ("fly.on_vehicle_loss", "replan", "fly.on_vehicle_loss: expected one of abort, reconfigure"),
    ("fly.battery_reserve", 120, "fly.battery_reserve: expected a number <= 100"),
    ("fly.on_leave", "home", "fly.on_leave: expected one of hold, land, rtl"),
    ("fly.reconfigure_lead", 0, "fly.reconfigure_lead: expected a number > 0"),
    ("fly.drag", -0.1, "fly.drag: expected a number >= 0"),
    ("fly.vehicles", {"a": {"connection": "udp:x", "drag": "high"}},
     "fly.vehicles.a.drag: expected a number, got a string"),
    ("fly.stall_time", 0, "fly.stall_time: expected a number > 0"),
    ("fly.stall_time", 2.5, "fly.stall_time: expected less than fly.link_timeout (2 s"),
    ("fly.silence_abort", -1, "fly.silence_abort: expected a number > 0"),
    ("fly.spares", {"a": {"connection": "udp:x"}}, "fly.spares.a: 'a' is already an agent"),
    ("fly.spares", {"s1": {"conection": "udp:x"}},
     "fly.spares.s1.conection: unknown key (did you mean 'connection'?)"),
    ("fly.spares", ["s1"], "fly.spares: expected a mapping"),
    ("agents", {"count": 0}, "agents.count: expected a number >= 1"),
    ("agents", {"layout": "ring"}, "agents.count: missing required key"),
    ("agents", {"count": 3, "layot": "ring"}, "agents.layot: unknown key (did you mean 'layout'?)"),
    ("agents", {"count": 3, "layout": "grid"}, "agents.layout: expected one of ring, shell"),
    ("agents", {"count": 3, "standoff": 0.3}, "agents.standoff: expected a stand-off above"),
    ("agents", {"count": 3, "altitude": [5, 2]}, "agents.altitude: expected [min, max]"),
    ("agents", "four", "agents: expected a list of agents or a layout mapping"),
    ("structure", {"path": "s.laz", "offset": "origin"},
     "structure.offset: expected auto or 3 numbers, got 'origin'"),
    ("structure", {"path": "s.laz", "offset": [1, 2]}, "structure.offset: expected 3 numbers"),
    ("structure", {"path": "s.laz", "classes": 6},
     "structure.classes: expected a non-empty list of ASPRS class numbers"),
    ("structure", {"path": "s.laz", "classes": [6, 300]},
     "structure.classes[1]: expected an ASPRS class number 0-255"),
    ("structure", {"path": "s.laz", "drop_underside": "yes"},
     "structure.drop_underside: expected true or false"),
    ("structure", {"path": "s.laz", "clases": [6]},
     "structure.clases: unknown key (did you mean 'classes'?)"),
    ("geo", "from-structure", "geo: from-structure needs a structure or a landmark file"),
]


@pytest.mark.parametrize("path,value,message", CASES, ids=[c[2].split(":")[0] + str(i)
                                                              for i, c in enumerate(CASES)])
def test_bad_mission_names_file_key_and_expectation(tmp_path, path, value, message):
    raw = copy.deepcopy(BASE)
    _set(raw, path, value)
    f = tmp_path / "x.yaml"
    f.write_text(yaml.safe_dump(raw))
    with pytest.raises(InputError) as exc:
        load_mission(f)
    text = str(exc.value)
    assert text.startswith(f"{f}: "), text
    assert message in text, text
    assert "\n" not in text


def test_not_yaml_and_missing(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("agents: [\n")
    with pytest.raises(InputError, match="not valid YAML"):
        load_mission(f)
    with pytest.raises(InputError, match="no such mission file"):
        load_mission(tmp_path / "none.yaml")


def test_paths_are_relative_to_the_mission(tmp_path):
    raw = copy.deepcopy(BASE)
    raw["structure"] = {"path": "../data/s.ply"}
    sub = tmp_path / "m"
    sub.mkdir()
    (sub / "x.yaml").write_text(yaml.safe_dump(raw))
    m = load_mission(sub / "x.yaml")
    assert m.structure.path == sub / "../data/s.ply"
    assert isinstance(m.structure.path, Path)


def test_agent_footprint_overrides_only_given_keys(tmp_path):
    raw = copy.deepcopy(BASE)
    raw["agents"][1]["footprint"] = {"D": 2.0}
    (tmp_path / "x.yaml").write_text(yaml.safe_dump(raw))
    m = load_mission(tmp_path / "x.yaml")
    assert m.agents[1].footprint.D == 2.0 and m.agents[1].footprint.alpha == 0.515
    assert m.agents[0].footprint.D == 2.5


def test_agents_as_a_layout_keep_the_spec(tmp_path):
    raw = copy.deepcopy(BASE)
    raw["agents"] = {"count": 5, "layout": "shell", "standoff": 4.0, "altitude": [1, 6],
                     "names": "d"}
    raw["fly"] = {"vehicles": {"d5": {"connection": "udpin:127.0.0.1:14545"}}}
    raw["events"] = [{"t": 3, "leave": "d2"}]
    (tmp_path / "x.yaml").write_text(yaml.safe_dump(raw))
    m = load_mission(tmp_path / "x.yaml")
    assert m.agents == () and m.layout is not None
    assert (m.layout.count, m.layout.layout, m.layout.standoff, m.layout.altitude) == \
        (5, "shell", 4.0, (1.0, 6.0))
    assert m.agent_names() == ["d1", "d2", "d3", "d4", "d5"]


def _geo_mission(tmp_path, geo_yaml: str):
    p = tmp_path / "m.yaml"
    p.write_text("agents:\n  - {name: a, position: [0, 0, 1], direction: [1, 0, 0]}\n" + geo_yaml)
    return p


def test_structure_survey_keys(tmp_path):
    raw = copy.deepcopy(BASE)
    raw["structure"] = {"path": "s.laz"}
    o = parse_mission(raw, tmp_path / "m.yaml").structure.options
    assert (o.offset, o.classes, o.drop_underside) == (None, None, True)
    raw["structure"] = {"path": "s.laz", "offset": [500000, 5400000.5, 0], "classes": [6, 2, 6],
                        "drop_underside": False}
    o = parse_mission(raw, tmp_path / "m.yaml").structure.options
    assert (o.offset, o.classes, o.drop_underside) == ((500000.0, 5400000.5, 0.0), (2, 6), False)
    raw["structure"]["offset"] = "auto"
    assert parse_mission(raw, tmp_path / "m.yaml").structure.options.offset is None


def test_geo_is_parsed_with_defaults(tmp_path):
    m = load_mission(_geo_mission(tmp_path, "geo: {lat: 47.5, lon: 8.5}\n"))
    assert (m.geo.lat, m.geo.lon, m.geo.alt, m.geo.heading) == (47.5, 8.5, 0.0, 90.0)
    assert load_mission(_geo_mission(tmp_path, "")).geo is None


GEO_CASES = [
    ("geo: {lat: 95, lon: 8}", "geo.lat: expected a number <= 90"),
    ("geo: {lat: 47, lon: 8, heading: 360}", "geo.heading: expected degrees in [0, 360)"),
    ("geo: {lat: 47}", "geo.lon: missing required key"),
    ("geo: {lat: 47, lon: 8, hdg: 3}", "geo.hdg: unknown key (did you mean 'heading'?)"),
]


@pytest.mark.parametrize("geo, message", GEO_CASES)
def test_geo_errors_name_the_key(tmp_path, geo, message):
    with pytest.raises(InputError, match=re.escape(message)):
        load_mission(_geo_mission(tmp_path, geo + "\n"))


def test_camera_footprint_keys_and_the_band_they_share():
    raw = copy.deepcopy(BASE)
    raw["footprint"] = {"model": "camera", "D": 4.0, "transition": 0.3, "attraction": 0.2}
    raw["camera"] = {"fov_deg": 60, "range": [1.0, 9.0], "gsd_mm": 2.0, "image_px": 4000,
                     "max_incidence_deg": 70}
    raw["agents"][1]["footprint"] = {"model": "paper"}
    m = parse_mission(raw, Path("/virtual/x.yaml"))
    fp, cam = m.footprint, m.camera
    assert (fp.model, fp.D, fp.transition_m(), fp.attraction) == ("camera", 4.0, 0.3, 0.2)
    assert m.agents[0].footprint.model == "camera" and m.agents[1].footprint.model == "paper"
    # far = gsd image_px / (2 tan(fov/2)) = 0.002 * 4000 / (2 tan 30 deg) = 6.93 m < 9 m
    near, far = cam.band(fp.D)
    assert near == 1.0 and abs(far - 8.0 / (2 * 0.5773502691896257)) < 1e-9
    assert cam.max_incidence_deg == 70 and cam.fov_v_deg is None
    raw["camera"]["fov_deg"] = [80, 50]  # a rectangular sensor; an agent may go back to a cone
    raw["agents"][2]["camera"] = {"fov_deg": 70}
    m = parse_mission(raw, Path("/virtual/x.yaml"))
    assert (m.camera.fov_deg, m.camera.fov_v_deg) == (80.0, 50.0)
    assert (m.agents[0].camera.fov_deg, m.agents[0].camera.fov_v_deg) == (80.0, 50.0)
    assert (m.agents[2].camera.fov_deg, m.agents[2].camera.fov_v_deg) == (70.0, None)
    # the default: paper footprint, the band [0.5 D, 1.5 D], facing only
    d = parse_mission(copy.deepcopy(BASE), Path("/virtual/x.yaml"))
    assert d.footprint.model == "paper" and d.camera.band(2.0) == (1.0, 3.0)
    assert d.camera.max_incidence_deg == 90.0
