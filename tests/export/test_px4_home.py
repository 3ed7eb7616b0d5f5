"""PX4's moving home on the built-in fleet's PX4 flavour, over real UDP: for 120 s after takeoff
PX4 moves its home altitude by a metre or more (commander/HomePosition.cpp:369-403), a relative
item takes the home of the moment, and GF_MAX_VER_DIST is measured from it. A relative mission
with its fence at the box's top follows the home up and trips the fence, as on stock SIH; the
default export (heights AMSL on the vehicle's own ground, the fence 2 m above the box) flies
through the same jumps. Every test picks free ports and stops every fleet it starts."""

from __future__ import annotations

import math
import time
from contextlib import contextmanager

import numpy as np
import pytest
import yaml
from test_upload import with_vehicles
from typer.testing import CliRunner

from covplan.cli import app
from covplan.cli.sim import free_udp_ports, sim_vehicles
from covplan.fly.sim import SimFleet, SimOptions
from covplan.fly.sim_mission import SimMissionOptions, attach
from covplan.io import mavitems as mi
from covplan.mission import load_mission
from covplan.smooth.folder import read_trajectories

runner = CliRunner()
# what stock SIH's home did (0.5 m white GPS altitude noise): up, then down under the vehicle
JUMPS = ((1.0, 1.2), (3.0, -1.6))
frost = pytest.mark.parametrize("smoothed", ["frost_lab"], indirect=True)


def exported(smoothed, tmp_path, heading=None, **export):
    """The mission with these export keys (and the world's +x at ``heading`` deg from
    north), exported for PX4."""
    _, _, mission, traj = smoothed
    names = read_trajectories(traj).names
    ports = dict(zip(names, free_udp_ports(len(names)), strict=True))
    m = with_vehicles(mission, tmp_path, ports, hold=1.0)
    raw = yaml.safe_load(m.read_text())
    raw["export"] = {**raw.get("export", {}), **export}
    if heading is not None:
        raw["geo"]["heading"] = heading
    m.write_text(yaml.safe_dump(raw, sort_keys=False))
    r = runner.invoke(app, ["export", str(traj), "-m", str(m), "-o", str(tmp_path / "export"),
                            "--format", "qgc", "--autopilot", "px4"])
    assert r.exit_code == 0, r.output
    return names, ports, m


@contextmanager
def px4_fleet(mission_path, names, ports, jumps=JUMPS):
    m = load_mission(mission_path)
    starts = {a.name: a.position for a in m.agents}
    f = SimFleet(sim_vehicles(names, starts, [ports[n] for n in names], {}, m.geo),
                 SimOptions(autopilot="px4", ready_delay=0.3))
    attach(f, SimMissionOptions(home_jumps=jumps))
    f.start()
    try:
        yield f
    finally:
        f.stop()


def heights(f, name):
    """m, the vehicle's heights along the fleet's track (a copy: the fleet appends to it)."""
    return [-float(p[name][2]) for _, p in list(f.track)]


@frost
def test_a_relative_mission_follows_the_moving_home_into_the_fence(smoothed, tmp_path):
    """The old export (heights above home, the fence at the box's top): the items started
    after the home went up 1.2 m take the vehicles 1.2 m higher, and when it drops 1.6 m
    under them they are above GF_MAX_VER_DIST: PX4 says so and holds, and the flight aborts."""
    _, _, _, traj = smoothed
    names, ports, m = exported(smoothed, tmp_path, px4_altitude="relative", fence_margin=0)
    top = load_mission(m).planner.bounds.max[2]
    with px4_fleet(m, names, ports) as f:
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)],
                          env={"COLUMNS": "200"})
        assert r.exit_code == 0, r.output
        assert r.output.count("above home") == len(names) and f"GF_MAX_VER_DIST {top:g} m" \
            in r.output
        r = runner.invoke(app, ["fly", str(traj), "-m", str(m), "-o", str(tmp_path / "flight"),
                                "--auto"], env={"COLUMNS": "200"})
        assert r.exit_code == 4, r.output
        assert "Geofence: exceeding maximum altitude above Home" in r.output, r.output
        assert "LOITER" in r.output
        # the takeoff climbs to 2 m (px4_heading_height) and the waypoints are lower: they
        # followed the home up
        assert max(max(heights(f, n)) for n in names) > 2.6
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    assert doc["outcome"] != "completed"


@frost
def test_heights_on_the_vehicles_ground_fly_through_the_moving_home(smoothed, tmp_path):
    """The default export: upload puts every height on the vehicle's own ground altitude
    (GLOBAL_POSITION_INT, MAV_FRAME_GLOBAL) and the fence 2 m above the box; the same home
    jumps move neither the targets nor trip the fence, and the vehicles end at their final
    poses."""
    _, _, _, traj = smoothed
    names, ports, m = exported(smoothed, tmp_path)
    mission = load_mission(m)
    top = mission.planner.bounds.max[2]
    doc = yaml.safe_load((tmp_path / "export" / "export.yaml").read_text())
    assert doc["fence"]["alt_max"] == top + 2.0 and doc["px4_altitude"] == "ground"
    with px4_fleet(m, names, ports) as f:
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)],
                          env={"COLUMNS": "200"})
        assert r.exit_code == 0, r.output
        assert f"GF_MAX_VER_DIST {top + 2.0:g} m" in r.output
        for v in f.vehicles.values():
            ground = v.lla[2]
            assert f"on {ground:.2f} m AMSL" in r.output, r.output
            stored = v.mission.items[mi.MISSION_TYPE_MISSION]
            nav = [it for it in stored if it.is_global]
            assert nav and all(it.frame == mi.FRAME_GLOBAL for it in nav)
            # the takeoff climbs 2 m above that ground (px4_heading_height) and waits there
            assert abs(nav[0].z - ground - 2.0) < 2e-3, (nav[0], ground)
            assert nav[1].z == nav[0].z and nav[1].params[0] >= 1.5
        r = runner.invoke(app, ["fly", str(traj), "-m", str(m), "-o", str(tmp_path / "flight"),
                                "--auto"], env={"COLUMNS": "200"})
        assert r.exit_code == 0, r.output
        assert "Geofence" not in r.output
        for n, v in f.vehicles.items():
            assert any("home altitude -1.6 m" in t for _, t in v.log)  # the jumps happened
            assert max(heights(f, n)) < 2.0 + 0.3  # the takeoff height, never the home's
        # the climb aligned the heading, so the final heading is the mission's
        finals = {v["name"]: v["final"]["heading_deg"] for v in doc["vehicles"]}
        for n, v in f.vehicles.items():
            assert heading_off(v, finals[n]) < 10.0, (n, v.yaw, finals[n])
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    assert doc["outcome"] == "completed"
    for v in doc["vehicles"]:
        assert v["status"] == "completed" and v["final_error"] < 0.5, v


def heading_off(v, heading_deg):
    """deg between a sim vehicle's heading (NED yaw) and a compass heading."""
    return abs((math.degrees(v.yaw) - heading_deg + 180.0) % 360.0 - 180.0)


@frost
def test_a_px4_mission_below_1_5_m_keeps_the_heading_it_armed_with(smoothed, tmp_path):
    """Without the climb (px4_heading_height 0) frost_lab's vehicles never fly above 1.5 m,
    PX4 never aligns its heading in flight, and the mission's headings are not flown."""
    _, _, _, traj = smoothed
    # world +x north: frost_lab's final headings are then 274 and 93 deg, the vehicles arm at 0
    names, ports, m = exported(smoothed, tmp_path, heading=0.0, px4_heading_height=0)
    doc = yaml.safe_load((tmp_path / "export" / "export.yaml").read_text())
    finals = {v["name"]: v["final"]["heading_deg"] for v in doc["vehicles"]}
    assert all(heading_off_deg(0.0, h) > 45.0 for h in finals.values())  # they must turn
    with px4_fleet(m, names, ports, jumps=()) as f:
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)])
        assert r.exit_code == 0, r.output
        r = runner.invoke(app, ["fly", str(traj), "-m", str(m), "-o", str(tmp_path / "flight"),
                                "--auto"], env={"COLUMNS": "200"})
        assert r.exit_code == 0, r.output
        for n, v in f.vehicles.items():
            assert max(heights(f, n)) < 1.5
            assert heading_off(v, finals[n]) > 45.0 and abs(math.degrees(v.yaw)) < 1.0


def heading_off_deg(a, b):
    return abs((a - b + 180.0) % 360.0 - 180.0)


@frost
def test_fly_auto_refuses_a_vehicle_whose_ground_moved_since_the_upload(smoothed, tmp_path):
    """Its estimate of the ground 1 m higher than when the heights were put on it: every
    height would be 1 m off, so fly --auto refuses before arming anybody."""
    _, _, _, traj = smoothed
    names, ports, m = exported(smoothed, tmp_path)
    with px4_fleet(m, names, ports, jumps=()) as f:
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)])
        assert r.exit_code == 0, r.output
        v = f.vehicles[names[0]]
        v.lla = (v.lla[0], v.lla[1], v.lla[2] + 1.0)
        r = runner.invoke(app, ["fly", str(traj), "-m", str(m), "-o", str(tmp_path / "flight"),
                                "--auto"], env={"COLUMNS": "200"})
        assert r.exit_code == 4, r.output
        assert f"vehicle '{names[0]}': its ground altitude is" in r.output
        assert "+1.00 m from the" in r.output and "upload again" in r.output
        assert not any(x.armed for x in f.vehicles.values())


@frost
def test_an_airborne_start_puts_the_heights_on_its_home(smoothed, tmp_path):
    """A vehicle already flying (fly.vehicles.<name>.airborne_start) is not at rest: its
    GLOBAL_POSITION_INT is 3 m up, so the heights go on the altitude of its home."""
    names, ports, m = exported(smoothed, tmp_path)
    raw = yaml.safe_load(m.read_text())
    raw["fly"]["vehicles"][names[1]]["airborne_start"] = True
    m.write_text(yaml.safe_dump(raw, sort_keys=False))
    with px4_fleet(m, names, ports, jumps=()) as f:
        v = f.vehicles[names[1]]
        time.sleep(1.0)  # the estimator ready, the home set on the ground
        with v.lock:
            v.p = v.p + np.array([0.0, 0.0, -3.0])
            v.armed, v.mode = True, "LOITER"
            v.hold_at = v.p.copy()
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)],
                          env={"COLUMNS": "200"})
        assert r.exit_code == 0, r.output
        assert r.output.count(f"on {v.lla[2]:.2f} m AMSL") == len(names), r.output
        nav = [it for it in v.mission.items[mi.MISSION_TYPE_MISSION] if it.is_global]
        assert abs(nav[0].z - v.lla[2] - 2.0) < 2e-3
