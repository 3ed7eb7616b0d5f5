"""PX4's waypoint altitude acceptance (NAV_MC_ALT_RAD): derived at export, set by `covplan
upload` and read back, and used by the built-in fleet's PX4 flavour in its "reached" test as
PX4 does (navigator/mission_block.cpp:373); and ArduPilot's MISSION_CURRENT, which the
ArduPilot flavour sends only when asked and `fly --auto` asks for. Over real UDP where a
vehicle is involved; every fleet started is stopped."""

from __future__ import annotations

import time

import numpy as np
import pytest
import yaml
from test_upload import exported, fleet
from typer.testing import CliRunner

from covplan.cli import app
from covplan.cli.sim import free_udp_ports
from covplan.errors import InputError
from covplan.export.items import ExportOptions, px4_alt_acceptance
from covplan.fly import _mavlink as mv
from covplan.fly.link import VehicleLink
from covplan.fly.sim import SimFleet, SimOptions, SimSpawn
from covplan.fly.sim_mission import SimMissionOptions, attach
from covplan.io import mavitems as mi
from covplan.io.mavitems import MavItem
from covplan.mission import parse_mission

MAV = mv.MAV
runner = CliRunner()


@pytest.mark.parametrize(("radius", "given", "want"), [
    (0.3, None, 0.3),    # the mission's own acceptance radius
    (2.0, None, 0.8),    # never above PX4's default
    (0.01, None, 0.05),  # never below PX4's least value
    (0.3, 0.5, 0.5),     # the option wins
])
def test_the_vertical_acceptance_is_derived_from_the_mission(radius, given, want):
    opt = ExportOptions(acceptance_radius=radius, px4_alt_acceptance=given)
    assert px4_alt_acceptance(opt) == want


@pytest.mark.parametrize(("value", "message"), [
    (0.01, r"export.px4_alt_acceptance: expected a number >= 0.05, got 0.01"),
    (500, r"export.px4_alt_acceptance: expected a number <= 200, got 500"),
    ("low", r"export.px4_alt_acceptance: expected a number, got"),
])
def test_a_bad_vertical_acceptance_is_one_clear_error(tmp_path, value, message):
    base = {"agents": [{"name": "a", "position": [0, 0, 1]}]}
    assert parse_mission({**base, "export": {"px4_alt_acceptance": 0.2}},
                         tmp_path).export.px4_alt_acceptance == 0.2
    with pytest.raises(InputError, match=message):
        parse_mission({**base, "export": {"px4_alt_acceptance": value}}, tmp_path)


def test_upload_sets_and_reads_back_the_vertical_acceptance_on_px4(smoothed, tmp_path):
    names, ports, m = exported(smoothed, tmp_path, "px4")
    doc = yaml.safe_load((tmp_path / "export" / "export.yaml").read_text())
    assert doc["parameters"] == {"NAV_MC_ALT_RAD": 0.3}  # frost_lab / paper_sim: radius 0.3
    with fleet(m, names, ports, "px4") as f:
        assert all(v.mission.params["NAV_MC_ALT_RAD"] == 0.8 for v in f.vehicles.values())
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)],
                          env={"COLUMNS": "250"})
        assert r.exit_code == 0, r.output
        assert r.output.count("NAV_MC_ALT_RAD 0.3") == len(names)
        for v in f.vehicles.values():
            assert v.mission.params["NAV_MC_ALT_RAD"] == pytest.approx(0.3)
            assert "param NAV_MC_ALT_RAD = 0.3" in [t for _, t in v.log]


def test_an_ardupilot_export_sets_no_px4_parameter(smoothed, tmp_path):
    exported(smoothed, tmp_path, "ardupilot")
    doc = yaml.safe_load((tmp_path / "export" / "export.yaml").read_text())
    assert doc["parameters"] == {}


def test_a_bad_parameter_in_the_export_is_refused_before_anything_is_sent(smoothed, tmp_path):
    names, ports, m = exported(smoothed, tmp_path, "px4")
    man = tmp_path / "export" / "export.yaml"
    doc = yaml.safe_load(man.read_text())
    doc["parameters"] = {"NAV_MC_ALT_RAD": "high"}
    man.write_text(yaml.safe_dump(doc))
    r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)],
                      env={"COLUMNS": "250"})
    assert r.exit_code != 0
    assert "export.yaml: parameters.NAV_MC_ALT_RAD: expected a finite number, got 'high'" \
        in r.output
    assert "Traceback" not in r.output


def test_the_export_cli_refuses_a_bad_vertical_acceptance(smoothed, tmp_path):
    _, _, mission, traj = smoothed
    raw = yaml.safe_load(mission.read_text())
    raw["export"] = {**raw.get("export", {}), "px4_alt_acceptance": 0}
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(raw, sort_keys=False))
    r = runner.invoke(app, ["export", str(traj), "-m", str(bad), "-o", str(tmp_path / "e"),
                            "--format", "qgc"])
    assert r.exit_code != 0
    assert "export.px4_alt_acceptance: expected a number >= 0.05, got 0" in r.output
    assert not (tmp_path / "e").exists()


def _one_px4_vehicle():
    port = free_udp_ports(1)[0]
    f = SimFleet([SimSpawn("a", 1, f"127.0.0.1:{port}")], SimOptions(autopilot="px4"))
    attach(f, SimMissionOptions())
    return f, f.vehicles["a"]


@pytest.mark.parametrize(("alt_rad", "below", "reached"), [
    (0.8, 0.5, True),    # PX4's default accepts a waypoint 0.5 m under it
    (0.3, 0.5, False),   # the mission's scale does not
    (0.3, 0.2, True),
])
def test_the_px4_flavour_reaches_a_waypoint_within_nav_mc_alt_rad(alt_rad, below, reached):
    """PX4: dist_xy <= param 2 and dist_z <= NAV_MC_ALT_RAD (mission_block.cpp:373), not one
    3D radius. The fleet is built, not run: the test steps the navigator itself."""
    f, v = _one_px4_vehicle()
    try:
        ms = v.mission
        ms.params["NAV_MC_ALT_RAD"] = alt_rad
        lat, lon, _ = v.lla
        ms.items[mi.MISSION_TYPE_MISSION] = [
            MavItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL_RELATIVE_ALT, (0.0, 0.3, 0.0, float("nan")),
                    lat, lon, 1.0)]
        v.armed = True
        ms.started = True
        ms._activate(0)
        leg = ms.leg
        leg["s"] = float(np.linalg.norm(leg["b"] - leg["a"]))  # at the end of its leg
        v.p = leg["b"] + np.array([0.25, 0.0, below])  # 0.25 m across (param 2: 0.3), below
        ms._goal()
        assert (leg["arrived"] is not None) == reached
    finally:
        for veh in f.vehicles.values():
            veh.conn.close()


def _mission_current_rate(link: VehicleLink, secs: float) -> int:
    """How many MISSION_CURRENT arrive within secs (by the link's last-seen time)."""
    last = link.seen.get(MAV.MAVLINK_MSG_ID_MISSION_CURRENT)  # heard before: not counted
    n = 0
    end = time.monotonic() + secs
    while time.monotonic() < end:
        t = link.seen.get(MAV.MAVLINK_MSG_ID_MISSION_CURRENT)
        if t is not None and t != last:
            n, last = n + 1, t
        time.sleep(0.02)
    return n


def test_the_ardupilot_flavour_sends_mission_current_only_when_asked(smoothed, tmp_path):
    names, ports, m = exported(smoothed, tmp_path, "ardupilot")
    with fleet(m, names, ports, "ardupilot"):
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)])
        assert r.exit_code == 0, r.output
        link = VehicleLink(names[0], f"udpin:127.0.0.1:{ports[names[0]]}", 255)
        try:
            end = time.monotonic() + 5
            while link.last_hb < 0 and time.monotonic() < end:
                link.gcs_heartbeat()
                time.sleep(0.05)
            assert link.last_hb >= 0
            assert _mission_current_rate(link, 1.5) == 0  # a mission, but nobody asked
            mid = float(MAV.MAVLINK_MSG_ID_MISSION_CURRENT)
            assert link.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, 1e6 / 4, 1.0), 1.0) \
                == MAV.MAV_RESULT_DENIED  # param3 set: ArduPilot denies (GCS_Common.cpp:3161)
            assert link.request_interval(MAV.MAVLINK_MSG_ID_MISSION_CURRENT, 4.0, 1.0) \
                == MAV.MAV_RESULT_ACCEPTED
            assert _mission_current_rate(link, 1.5) >= 4  # about 4 Hz
            assert link.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, -1.0), 1.0) \
                == MAV.MAV_RESULT_ACCEPTED
            time.sleep(0.5)
            assert _mission_current_rate(link, 1.5) == 0  # -1: stopped
        finally:
            link.close()
