"""`covplan export`: every format written for geo-anchored paper_sim and frost_lab, read back
by strict readers (a JSON schema of QGroundControl's .plan, the QGC WPL rules, GeoJSON and KML
parsed by hand), and checked against the trajectories it came from."""

from __future__ import annotations

import importlib
import json
import math
import xml.etree.ElementTree as ET

import jsonschema
import numpy as np
import pytest
import yaml
from cp_helpers import ROOT
from export_helpers import GEO, geo_copy
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from covplan.cli import app
from covplan.export.items import heading_deg, thin
from covplan.export.qgc import read_plan, read_wpl
from covplan.io import mavitems as mi
from covplan.io.folders import write_folder
from covplan.io.geo import Geo, lla_to_world
from covplan.smooth.folder import COLUMNS, read_trajectories

runner = CliRunner()

NUM = {"type": "number"}
NUM_OR_NULL = {"type": ["number", "null"]}
ITEM = {
    "type": "object",
    "required": ["type", "autoContinue", "command", "doJumpId", "frame", "params"],
    "additionalProperties": False,
    "properties": {
        "type": {"const": "SimpleItem"}, "autoContinue": {"type": "boolean"},
        "command": {"type": "integer"}, "doJumpId": {"type": "integer", "minimum": 1},
        "frame": {"enum": [mi.FRAME_GLOBAL, mi.FRAME_MISSION, mi.FRAME_GLOBAL_RELATIVE_ALT]},
        "params": {"type": "array", "minItems": 7, "maxItems": 7, "items": NUM_OR_NULL},
        "AltitudeMode": {"const": 1}, "Altitude": NUM, "AMSLAltAboveTerrain": {"type": "null"},
    },
    # QGC saves the altitude keys for exactly the items that have a coordinate
    "if": {"properties": {"command": {"enum": [16, 21, 22]}}},
    "then": {"required": ["AltitudeMode", "Altitude", "AMSLAltAboveTerrain"]},
    "else": {"not": {"anyOf": [{"required": ["AltitudeMode"]}, {"required": ["Altitude"]}]}},
}
LATLON = {"type": "array", "minItems": 2, "maxItems": 2, "items": NUM}
PLAN_SCHEMA = {  # QGroundControl 4.x .plan (see covplan/export/qgc.py)
    "type": "object",
    "required": ["fileType", "version", "groundStation", "mission", "geoFence", "rallyPoints"],
    "additionalProperties": False,
    "properties": {
        "fileType": {"const": "Plan"}, "version": {"const": 1},
        "groundStation": {"type": "string"},
        "mission": {
            "type": "object", "additionalProperties": False,
            "required": ["version", "firmwareType", "vehicleType", "cruiseSpeed", "hoverSpeed",
                         "plannedHomePosition", "items", "globalPlanAltitudeMode"],
            "properties": {
                "version": {"const": 2}, "firmwareType": {"enum": [3, 12]},
                "vehicleType": {"const": 2}, "cruiseSpeed": {"type": "number", "exclusiveMinimum": 0},
                "hoverSpeed": {"type": "number", "exclusiveMinimum": 0},
                "globalPlanAltitudeMode": {"const": 1},
                "plannedHomePosition": {"type": "array", "minItems": 3, "maxItems": 3, "items": NUM},
                "items": {"type": "array", "minItems": 1, "items": ITEM}}},
        "geoFence": {
            "type": "object", "additionalProperties": False,
            "required": ["version", "polygons", "circles"],
            "properties": {
                "version": {"const": 2}, "circles": {"type": "array", "maxItems": 0},
                "polygons": {"type": "array", "items": {
                    "type": "object", "additionalProperties": False,
                    "required": ["inclusion", "polygon", "version"],
                    "properties": {"inclusion": {"const": True}, "version": {"const": 1},
                                   "polygon": {"type": "array", "minItems": 3,
                                               "items": LATLON}}}}}},
        "rallyPoints": {"type": "object", "additionalProperties": False,
                        "required": ["version", "points"],
                        "properties": {"version": {"const": 2}, "points": {"type": "array"}}},
    },
}


def export(smoothed, out, *args):
    _, _, mission, traj = smoothed
    r = runner.invoke(app, ["export", str(traj), "-m", str(mission), "-o", str(out), *args])
    assert r.exit_code == 0, r.output
    return r


def polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance from each point (N, 3) to a polyline (K, 3)."""
    best = np.full(len(points), np.inf)
    for a, b in zip(line[:-1], line[1:], strict=True):
        ab = b - a
        L2 = float(ab @ ab)
        u = np.zeros(len(points)) if L2 == 0 else np.clip((points - a) @ ab / L2, 0, 1)
        best = np.minimum(best, np.linalg.norm(points - (a + u[:, None] * ab), axis=1))
    return best


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_every_format_written_and_read_back(smoothed, tmp_path, autopilot):
    name, _, mission, traj_dir = smoothed
    out = tmp_path / "export"
    export(smoothed, out, "--autopilot", autopilot)
    man = yaml.safe_load((out / "export.yaml").read_text())
    traj = read_trajectories(traj_dir)
    geo = Geo(**man["geo"])
    assert sorted(p.name for p in out.iterdir() if p.name != ".covplan.yaml") == sorted(
        ["export.yaml", "fleet.kml", "fleet.geojson"]
        + [f"{n}{ext}" for n in traj.names for ext in (".plan", ".waypoints")])
    for v in man["vehicles"]:
        n = v["name"]
        doc = json.loads((out / f"{n}.plan").read_text())
        jsonschema.validate(doc, PLAN_SCHEMA)
        assert [it["doJumpId"] for it in doc["mission"]["items"]] == \
            list(range(1, len(doc["mission"]["items"]) + 1))
        plan = read_plan(out / f"{n}.plan")
        assert plan.autopilot == autopilot
        wpl = read_wpl(out / f"{n}.waypoints")
        # WPL item 0 is the plan's home; the rest are the plan's items, identical
        assert wpl[0].command == mi.NAV_WAYPOINT and wpl[0].frame == mi.FRAME_GLOBAL
        assert (wpl[0].x, wpl[0].y, wpl[0].z) == plan.home
        assert len(wpl) - 1 == len(plan.items) == v["items"]
        for a, b in zip(wpl[1:], plan.items, strict=True):
            assert mi.differences(a, b) == []
        # MAVProxy's own reader (pymavlink's mavwp, what `wp load` uses) takes it as written
        importlib.import_module("covplan.fly._mavlink")  # MAVLink 2 before pymavlink loads
        loader = importlib.import_module("pymavlink.mavwp").MAVWPLoader()
        assert loader.load(str(out / f"{n}.waypoints")) == len(wpl)
        for k, it in enumerate(wpl):
            w = loader.wp(k)
            got = mi.MavItem(w.command, w.frame, (w.param1, w.param2, w.param3, w.param4), w.x,
                             w.y, w.z, bool(w.autocontinue))
            assert w.seq == k and mi.differences(it, got) == [], (k, w)
        cmds = [it.command for it in plan.items]
        assert cmds.count(mi.NAV_TAKEOFF) == 1 and cmds[-1] == mi.NAV_LAND  # on_finish: land
        assert mi.DO_CHANGE_SPEED in cmds
        gimbal = mi.DO_GIMBAL_MANAGER_PITCHYAW if autopilot == "px4" else mi.DO_MOUNT_CONTROL
        assert gimbal in cmds and (autopilot == "px4") != (mi.CONDITION_YAW in cmds)
        # the waypoints follow the smoothed path within the tolerance
        navs = [it for it in plan.items if it.command == mi.NAV_WAYPOINT]
        wp = lla_to_world(np.array([[it.x, it.y, geo.alt] for it in navs]), geo)
        wp[:, 2] = [it.z for it in navs]  # relative altitudes: world z
        a = traj.agents[n]
        start = next(k for k, it in enumerate(navs) if np.allclose(wp[k], a["pos"][0], atol=0.02))
        d = polyline_distance(a["pos"], wp[start:])
        assert d.max() <= man["options"]["tolerance"] + 0.01, (n, d.max())
        # the final pose: position, heading and hold
        np.testing.assert_allclose(wp[-1], a["pos"][-1], atol=0.01)
        assert navs[-1].params[0] == pytest.approx(yaml.safe_load(mission.read_text())
                                                   .get("fly", {}).get("hold", 5.0))
        want = heading_deg(a["yaw"][-1], geo)
        if autopilot == "px4":
            got = navs[-1].params[3]
        else:
            got = [it for it in plan.items if it.command == mi.CONDITION_YAW][-1].params[0]
        assert abs((got - want + 180) % 360 - 180) < 0.01
        # the fence: the planner's keep-in box
        assert len(plan.fences) == 1 and len(plan.fences[0]) == 4
        box = lla_to_world(np.array([[la, lo, geo.alt] for la, lo in plan.fences[0]]), geo)
        bounds = yaml.safe_load(mission.read_text())["planner"]["bounds"]
        np.testing.assert_allclose(box[:, :2].min(axis=0), bounds["min"][:2], atol=0.02)
        np.testing.assert_allclose(box[:, :2].max(axis=0), bounds["max"][:2], atol=0.02)
    # its altitude limit: the box's top plus export.fence_margin (2 m by default)
    top = yaml.safe_load(mission.read_text())["planner"]["bounds"]["max"][2]
    assert man["fence"]["alt_max"] == top + 2.0 and man["fence"]["margin"] == 2.0
    check_geojson(out / "fleet.geojson", traj.names)
    check_kml(out / "fleet.kml", traj.names)


def check_geojson(path, names):
    doc = json.loads(path.read_text())
    assert set(doc) == {"type", "features"} and doc["type"] == "FeatureCollection"
    kinds: dict[str, set] = {}
    for f in doc["features"]:
        assert set(f) == {"type", "properties", "geometry"} and f["type"] == "Feature"
        g = f["geometry"]
        if g["type"] == "Polygon":
            ring = g["coordinates"][0]
            assert ring[0] == ring[-1] and len(ring) >= 4
            x, y = np.array(ring)[:, 0], np.array(ring)[:, 1]
            assert np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]) > 0  # RFC 7946: exterior ccw
            continue
        coords = [g["coordinates"]] if g["type"] == "Point" else g["coordinates"]
        assert g["type"] in ("Point", "LineString")
        for lon, lat, _ in coords:
            assert -180 <= lon <= 180 and -90 <= lat <= 90
        kinds.setdefault(f["properties"]["vehicle"], set()).add(f["properties"]["kind"])
        if f["properties"]["kind"] == "final_pose":
            assert 0 <= f["properties"]["heading_deg"] < 360
    assert kinds == {n: {"path", "final_pose", "view"} for n in names}


def check_kml(path, names):
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    root = ET.fromstring(path.read_text())
    folders = root.findall("k:Document/k:Folder", ns)
    assert [f.find("k:name", ns).text for f in folders] == names
    for f in folders:
        marks = f.findall("k:Placemark", ns)
        assert len(marks) == 3
        for pm in marks:
            geom = pm.find("k:LineString", ns) or pm.find("k:Point", ns)
            assert geom is not None
            assert geom.find("k:altitudeMode", ns).text == "relativeToGround"
            for c in geom.find("k:coordinates", ns).text.split():
                lon, lat, _ = (float(x) for x in c.split(","))
                assert -180 <= lon <= 180 and -90 <= lat <= 90
    assert root.find("k:Document/k:Placemark/k:Polygon", ns) is not None


def test_the_same_input_gives_the_same_files(smoothed, tmp_path):
    export(smoothed, tmp_path / "a")
    export(smoothed, tmp_path / "b")
    for p in (tmp_path / "a").iterdir():
        assert p.read_bytes() == (tmp_path / "b" / p.name).read_bytes(), p.name


def test_a_rotated_world_frame_turns_positions_and_headings(smoothed, tmp_path):
    """geo.heading 0: the world's +x axis points north (y west), so a world point (x, y) is x m
    north and -y m east of the anchor, and every compass heading is 90 deg less."""
    import pymap3d

    name, d, _, traj_dir = smoothed
    north = geo_copy(name, tmp_path, heading=0.0)
    r = runner.invoke(app, ["export", str(traj_dir), "-m", str(north), "-o", str(tmp_path / "n"),
                            "--format", "qgc"])
    assert r.exit_code == 0, r.output
    export(smoothed, tmp_path / "e", "--format", "qgc")
    traj = read_trajectories(traj_dir)
    for n in traj.names:
        pn, pe = read_plan(tmp_path / "n" / f"{n}.plan"), read_plan(tmp_path / "e" / f"{n}.plan")
        wn = [it for it in pn.items if it.command == mi.NAV_WAYPOINT][-1]
        we = [it for it in pe.items if it.command == mi.NAV_WAYPOINT][-1]
        x, y, _ = traj.agents[n]["pos"][-1]
        e, nn, _ = pymap3d.geodetic2enu(wn.x, wn.y, GEO["alt"], GEO["lat"], GEO["lon"], GEO["alt"])
        assert abs(nn - x) < 0.01 and abs(e + y) < 0.01
        e, nn, _ = pymap3d.geodetic2enu(we.x, we.y, GEO["alt"], GEO["lat"], GEO["lon"], GEO["alt"])
        assert abs(e - x) < 0.01 and abs(nn - y) < 0.01
        assert abs((we.params[3] - wn.params[3] - 90 + 180) % 360 - 180) < 1e-6


def test_no_geo_refuses_with_a_hint(tmp_path):
    traj = tmp_path / "traj"
    write_folder(traj, {"trajectories.csv": ",".join(COLUMNS) + "\nuav1" + ",0" * 13 + "\n",
                        "smooth.yaml": "parameters: {rate: 1}\nagents: [{name: uav1}]\n"})
    r = runner.invoke(app, ["export", str(traj), "-m", str(ROOT / "missions/paper_sim.yaml"),
                            "-o", str(tmp_path / "out")])
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "no geo anchor" in lines[0] and "geo: {lat:" in lines[0]
    assert not (tmp_path / "out").exists()


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.01, 0.5))
def test_thinning_keeps_every_sample_within_the_tolerance(seed, tol):
    rng = np.random.default_rng(seed)
    P = np.cumsum(rng.normal(size=(200, 3)) * 0.05, axis=0)
    A = np.cumsum(rng.normal(size=(200, 2)) * 0.02, axis=0)
    keep = thin(P, A, tol, math.radians(10))
    assert keep[0] == 0 and keep[-1] == 199 and np.all(np.diff(keep) > 0)
    for i, j in zip(keep[:-1], keep[1:], strict=True):
        seg = P[[i, j]]
        assert polyline_distance(P[i:j + 1], seg).max() <= tol * (1 + 1e-9)


def crossing(folder):
    """Two vehicles crossing at the origin at 1.5 m: a along +x from t = 0, b along +y from
    t = 1 s, both at 1 m/s on the smoothed clock (0.71 m apart at the closest)."""
    t = np.round(np.arange(0, 8.01, 0.1), 3)
    s_a = np.clip(t, 0, 4)
    s_b = np.clip(t - 1, 0, 4)
    rows = [",".join(COLUMNS)]
    for name, s, yaw in (("a", s_a, 0.0), ("b", s_b, math.pi / 2)):
        for tk, sk in zip(t, s, strict=True):
            x, y = (sk - 2, 0.0) if name == "a" else (0.0, sk - 2)
            rows.append(",".join(str(v) for v in (name, tk, x, y, 1.5, 0, 0, 0, 0, 0, 0, yaw, 0,
                                                  0)))
    write_folder(folder, {"trajectories.csv": "\n".join(rows) + "\n",
                          "smooth.yaml": "parameters: {rate: 10}\nagents: [{name: a}, {name: b}]\n"})
    return folder


def test_the_timing_caveat_warns_with_pair_and_place_and_stagger_restores_rho(tmp_path):
    """At 0.5 m/s instead of 1 m/s the 1 s between the two crossings is half the distance:
    0.35 m < rho 0.5 m. The warning names the pair, the time and the place; the stagger it
    suggests restores rho."""
    traj = crossing(tmp_path / "traj")
    # without PX4's heading climb (test_px4_home.py), so the legs are the trajectory's own
    mission = geo_copy("paper_sim", tmp_path, export={"px4_heading_height": 0})
    r = runner.invoke(app, ["export", str(traj), "-m", str(mission), "-o", str(tmp_path / "x"),
                            "--speed", "0.5"], env={"COLUMNS": "300"})
    assert r.exit_code == 0, r.output
    assert "a and b come within 0.35 m (< rho 0.5 m)" in r.output
    assert "--stagger 0.5 restores rho" in r.output
    sep = yaml.safe_load((tmp_path / "x" / "export.yaml").read_text())["separation"]
    (c,) = sep["below_rho"]
    assert c["pair"] == ["a", "b"] and c["distance"] == pytest.approx(0.5 / math.sqrt(2), abs=0.02)
    np.testing.assert_allclose(c["where"]["world"], [0, 0, 1.5], atol=0.2)
    # climb 1.5 m at 0.5 m/s, then a reaches the origin 4 s later, b 1 s after a
    assert c["t"] == pytest.approx(3 + 4 + 0.5, abs=0.1)
    assert sep["suggested_stagger"] == 0.5
    r = runner.invoke(app, ["export", str(traj), "-m", str(mission), "-o", str(tmp_path / "y"),
                            "--speed", "0.5", "--stagger", "0.5"])
    assert r.exit_code == 0 and "warning" not in r.output, r.output
    man = yaml.safe_load((tmp_path / "y" / "export.yaml").read_text())
    assert man["separation"]["below_rho"] == [] and man["separation"]["min"] >= 0.5
    assert [v["start_delay"] for v in man["vehicles"]] == [0.0, 1.5]  # departure 1 s + stagger
    # the wait is in the mission: a held waypoint above b's launch point after its takeoff
    items = read_plan(tmp_path / "y" / "b.plan").items
    k = next(i for i, it in enumerate(items) if it.command == mi.NAV_TAKEOFF)
    wait = next(it for it in items[k + 1:] if it.command == mi.NAV_WAYPOINT)
    assert wait.params[0] == 1.5 and (wait.x, wait.y, wait.z) == (items[k].x, items[k].y,
                                                                  items[k].z)


@pytest.mark.parametrize("on_finish,last", [("rtl", mi.NAV_RETURN_TO_LAUNCH),
                                            ("hold", mi.NAV_WAYPOINT)])
def test_on_finish_picks_the_end_of_the_mission(smoothed, tmp_path, on_finish, last):
    """rtl: a NAV_RETURN_TO_LAUNCH (no coordinate, so no altitude keys in the .plan); hold:
    the mission ends on the held final pose and the vehicle loiters there."""
    name, _, _, traj = smoothed
    mission = geo_copy(name, tmp_path, fly={"on_finish": on_finish})
    r = runner.invoke(app, ["export", str(traj), "-m", str(mission), "-o", str(tmp_path / "x"),
                            "--format", "qgc", "--capture"])
    assert r.exit_code == 0, r.output
    for p in sorted((tmp_path / "x").glob("*.plan")):
        doc = json.loads(p.read_text())
        jsonschema.validate(doc, PLAN_SCHEMA)
        items = read_plan(p).items
        assert items[-1].command == last and mi.NAV_LAND not in [it.command for it in items]
        holds = [k for k, it in enumerate(items) if it.command == mi.NAV_WAYPOINT
                 and it.params[0] > 0]
        k = holds[-1]
        # the capture runs at the final pose: PX4 reaches it after arriving, before the hold
        assert items[k - 1].command == mi.IMAGE_START_CAPTURE
        if on_finish == "rtl":
            assert "Altitude" not in doc["mission"]["items"][-1]


def test_geo_from_structure_is_resolved_from_the_landmarks(tmp_path):
    """A mission anchored by its structure's CRS: export takes the anchor from the landmarks'
    recorded offset and CRS, as plan does (here UTM 32N on its central meridian: +x is east)."""
    import pyproj

    from covplan.io.landmarks import Landmarks, write_landmarks

    lm = tmp_path / "lm.ply"
    write_landmarks(lm, Landmarks(np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]]),
                                  np.array([[1.0, 0, 0], [1.0, 0, 0]]),
                                  ("offset 500000 5400200 0", "crs EPSG:25832")))
    m = tmp_path / "m.yaml"
    m.write_text(yaml.safe_dump({"landmarks": str(lm), "geo": "from-structure",
                                 "agents": [{"name": "a", "position": [-2, 0, 1.5]},
                                            {"name": "b", "position": [0, -2, 1.5]}]}))
    r = runner.invoke(app, ["export", str(crossing(tmp_path / "traj")), "-m", str(m), "-o",
                            str(tmp_path / "x"), "--format", "geojson"])
    assert r.exit_code == 0, r.output
    geo = yaml.safe_load((tmp_path / "x" / "export.yaml").read_text())["geo"]
    lon, lat = pyproj.Transformer.from_crs("EPSG:25832", "EPSG:4326",
                                           always_xy=True).transform(500000.0, 5400200.0)
    assert geo["lat"] == pytest.approx(lat, abs=1e-9) and geo["lon"] == pytest.approx(lon)
    assert geo["heading"] == pytest.approx(90.0, abs=1e-6)


def test_export_keeps_the_output_folder_rule(smoothed, tmp_path):
    name, _, mission, traj = smoothed
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    r = runner.invoke(app, ["export", str(traj), "-m", str(mission), "-o", str(foreign)])
    assert r.exit_code == 2 and "--force" in r.output, r.output
    assert (foreign / "notes.txt").read_text() == "keep me"
    r = runner.invoke(app, ["export", str(traj), "-m", str(mission), "-o", str(traj / "x"),
                            "--force"])
    assert r.exit_code == 2 and "input" in r.output, r.output
    r = runner.invoke(app, ["export", str(traj), "-m", str(mission), "-o", str(foreign), "--force"])
    assert r.exit_code == 0, r.output
    assert not (foreign / "notes.txt").exists() and (foreign / "export.yaml").exists()
