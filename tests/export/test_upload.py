"""`covplan upload` and `covplan fly --auto` against the simulated fleet over real UDP: the
mission protocol with a lost MISSION_ITEM_INT, the read-back, and the uploaded missions flown
to their final poses. Every test picks free ports and stops every fleet it starts."""

from __future__ import annotations

import time
from contextlib import contextmanager

import numpy as np
import pytest
import yaml
from export_helpers import GEO
from typer.testing import CliRunner

from covplan.cli import app
from covplan.cli.sim import attach_missions, free_udp_ports, sim_vehicles
from covplan.export.qgc import read_plan
from covplan.export.upload import mission_items
from covplan.fly.mission_protocol import on_ground
from covplan.fly.sim import SimFleet, SimOptions, SimSpawn
from covplan.io import mavitems as mi
from covplan.io.geo import Geo
from covplan.mission import load_mission
from covplan.smooth.folder import read_trajectories

runner = CliRunner()


@contextmanager
def fleet(mission_path, names, ports, autopilot, drop=()):
    m = load_mission(mission_path)
    starts = {a.name: a.position for a in m.agents}
    f = SimFleet(sim_vehicles(names, starts, [ports[n] for n in names], {}, m.geo),
                 SimOptions(autopilot=autopilot, ready_delay=0.3))
    attach_missions(f, tuple(drop))
    f.start()
    try:
        yield f
    finally:
        f.stop()


def with_vehicles(mission, folder, ports, **fly):
    raw = yaml.safe_load(mission.read_text())
    raw["fly"] = {**raw.get("fly", {}), **fly,
                  "vehicles": {n: {"connection": f"udpin:127.0.0.1:{p}"} for n, p in ports.items()}}
    path = folder / "m.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def exported(smoothed, tmp_path, autopilot, *args):
    _, _, mission, traj = smoothed
    names = read_trajectories(traj).names
    ports = dict(zip(names, free_udp_ports(len(names)), strict=True))
    m = with_vehicles(mission, tmp_path, ports, hold=1.0)
    r = runner.invoke(app, ["export", str(traj), "-m", str(m), "-o", str(tmp_path / "export"),
                            "--format", "qgc", "--autopilot", autopilot, *args])
    assert r.exit_code == 0, r.output
    return names, ports, m


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_upload_with_a_lost_item_retried_and_read_back(smoothed, tmp_path, autopilot):
    names, ports, m = exported(smoothed, tmp_path, autopilot)
    with fleet(m, names, ports, autopilot, drop=(3,)) as f:
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)],
                          env={"COLUMNS": "200"})
        assert r.exit_code == 0, r.output
        assert r.output.count("identical") == len(names)
        for n, v in f.vehicles.items():
            log = [t for _, t in v.log]
            assert "MISSION_ITEM_INT 3 lost" in log  # lost once, asked for again, stored
            plan = read_plan(tmp_path / "export" / f"{n}.plan")
            stored = v.mission.items[mi.MISSION_TYPE_MISSION]
            want = mission_items(plan)
            assert len(stored) == len(want)
            if autopilot == "px4":  # its heights on the vehicle's own ground, AMSL
                ground = round(v.lla[2], 3)
                assert f"on {ground:.2f} m AMSL" in r.output
                want = on_ground(want, ground)
            # stored as that autopilot keeps it (ArduPilot: home first, altitudes in cm, ...)
            assert all(mi.differences(mi.kept(a, autopilot), b) == []
                       for a, b in zip(want, stored, strict=True))
            fence = v.mission.items[mi.MISSION_TYPE_FENCE]
            assert [(round(x.x, 7), round(x.y, 7)) for x in fence] == \
                [tuple(p) for p in plan.fences[0]]
            alt = load_mission(m).planner.bounds.max[2] + 2.0  # the box's top + fence_margin
            param = "GF_MAX_VER_DIST" if autopilot == "px4" else "FENCE_ALT_MAX"
            assert v.mission.params[param] == alt and f"{param} {alt:g} m" in r.output
            if autopilot == "ardupilot":
                assert "Flight plan received" in r.output


def test_an_export_for_the_other_autopilot_is_refused(smoothed, tmp_path):
    names, ports, m = exported(smoothed, tmp_path, "px4")
    with fleet(m, names, ports, "ardupilot") as f:
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)])
        assert r.exit_code == 4
        assert "runs ardupilot, but" in r.output and "--autopilot ardupilot" in r.output
        assert all(not v.mission.items[mi.MISSION_TYPE_MISSION] for v in f.vehicles.values())


def test_a_far_and_an_airborne_vehicle_are_refused(smoothed, tmp_path):
    """The first vehicle boots 1.1 km north of its start (fly.max_transit 100 m), the second
    is already flying: upload refuses both, one line each, and sends them nothing."""
    import numpy as np

    from covplan.io.geo import world_to_lla

    names, ports, m = exported(smoothed, tmp_path, "px4")
    mission = load_mission(m)
    starts = {a.name: a.position for a in mission.agents}
    x, y, _ = starts[names[0]]
    lla = world_to_lla(np.array([[x, y, 0.0]]), mission.geo)[0]
    far = {names[0]: (float(lla[0]) + 0.01, float(lla[1]), float(lla[2]))}
    f = SimFleet(sim_vehicles(names, starts, [ports[n] for n in names], {}, mission.geo, far),
                 SimOptions(autopilot="px4", ready_delay=0.3))
    attach_missions(f, ())
    f.start()
    try:
        v1 = f.vehicles[names[1]]
        with v1.lock:
            v1.p = v1.p + np.array([0.0, 0.0, -3.0])
            v1.armed, v1.mode = True, "LOITER"
            v1.hold_at = v1.p.copy()
        time.sleep(1.0)  # the estimators ready, homes set
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)],
                          env={"COLUMNS": "200"})
        assert r.exit_code == 4, r.output
        assert "upload refused" in r.output
        assert f"vehicle '{names[0]}': the plan's home is 11" in r.output, r.output
        assert f"vehicle '{names[1]}': not landed (in the air" in r.output, r.output
        for n in names[:2]:
            assert not f.vehicles[n].mission.items[mi.MISSION_TYPE_MISSION]
    finally:
        f.stop()


def test_a_vehicle_that_refuses_an_item_fails_the_upload(smoothed, tmp_path):
    """PX4 takes DO items only in MAV_FRAME_MISSION: one in a global frame is refused and
    the upload says so."""
    names, ports, m = exported(smoothed, tmp_path, "px4")
    plan_path = tmp_path / "export" / f"{names[0]}.plan"
    doc = plan_path.read_text().replace('"frame": 2', '"frame": 3', 1)
    plan_path.write_text(doc)
    with fleet(m, names, ports, "px4"):
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)])
    assert r.exit_code == 4
    assert "upload rejected: MAV_MISSION_UNSUPPORTED" in r.output


def test_an_uploaded_mission_flown_to_its_final_poses(smoothed, tmp_path):
    """paper_sim's four vehicles on PX4, frost_lab's two on ArduPilot (one flight per
    autopilot keeps the suite fast)."""
    name, _, _, traj = smoothed
    autopilot = {"paper_sim": "px4", "frost_lab": "ardupilot"}[name]
    names, ports, m = exported(smoothed, tmp_path, autopilot, "--speed", "1.0")
    with fleet(m, names, ports, autopilot) as f:
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)])
        assert r.exit_code == 0, r.output
        r = runner.invoke(app, ["fly", str(traj), "-m", str(m), "-o", str(tmp_path / "flight"),
                                "--auto"])
        assert r.exit_code == 0, r.output
        for v in f.vehicles.values():
            log = [t for _, t in v.log]
            assert "mission started" in log and "landed and disarmed" in log, log
            assert not v.armed
            if autopilot == "ardupilot":  # it streams MISSION_CURRENT only when asked
                assert "interval MISSION_CURRENT 2 Hz" in log and v.mission.current_hz == 2.0
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    assert doc["outcome"] == "completed"
    for v in doc["vehicles"]:
        assert v["status"] == "completed" and v["final_error"] < 0.5, v
        assert v["autopilot"] == autopilot
    # the flown track is logged beside the references
    rows = (tmp_path / "flight" / "flight.csv").read_text().splitlines()
    assert len(rows) > 50 * len(names)


def test_fly_auto_without_a_mission_is_a_clear_error(smoothed, tmp_path):
    _, _, _, traj = smoothed
    names, ports, m = exported(smoothed, tmp_path, "px4")
    with fleet(m, names, ports, "px4") as f:
        r = runner.invoke(app, ["fly", str(traj), "-m", str(m), "-o", str(tmp_path / "flight"),
                                "--auto"])
        assert r.exit_code == 4
        assert "has no mission (upload one with `covplan upload`)" in r.output
        assert not any(v.armed for v in f.vehicles.values())


def test_the_sim_places_its_vehicles_by_the_missions_geo(smoothed, tmp_path):
    """A vehicle's home (seq 0 on ArduPilot) is the launch point under its start, on Earth."""
    import pymap3d

    _, _, mission, _ = smoothed
    m = load_mission(mission)
    names = [a.name for a in m.agents]
    ports = dict(zip(names, free_udp_ports(len(names)), strict=True))
    with fleet(mission, names, ports, "ardupilot") as f:
        for a in m.agents:
            h = f.vehicles[a.name].mission.home_item()
            e, n, u = pymap3d.geodetic2enu(h.x, h.y, h.z, GEO["lat"], GEO["lon"], GEO["alt"])
            np.testing.assert_allclose([e, n, u], [a.position[0], a.position[1], 0.0], atol=0.01)
    assert Geo(**GEO).heading == 90.0


@contextmanager
def one_vehicle(autopilot, **opt):
    from covplan.fly.fly import VehicleLink
    from covplan.fly.sim_mission import SimMissionOptions, attach

    port = free_udp_ports(1)[0]
    f = SimFleet([SimSpawn("v", 1, f"127.0.0.1:{port}")],
                 SimOptions(autopilot=autopilot, ready_delay=0.1))
    attach(f, SimMissionOptions(**opt))
    f.start()
    link = VehicleLink("v", f"udpin:127.0.0.1:{port}", 255)
    try:
        link.wait_heartbeat(5.0)
        yield f.vehicles["v"], link
    finally:
        link.close()
        f.stop()


ITEMS = [mi.MavItem(mi.NAV_TAKEOFF, mi.FRAME_GLOBAL_RELATIVE_ALT, (0.0, 0.0, 0.0, 0.0),
                    47.3977, 8.5456, 2.0),
         mi.MavItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL_RELATIVE_ALT, (1.0, 0.3, 0.0, 90.0),
                    47.39771, 8.5456, 2.0)]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_the_ground_side_sends_again_what_brings_no_answer(autopilot):
    """Two MISSION_COUNTs lost: the client sends it a third time and the upload goes through;
    a vehicle that never answers is a clear error after the retries."""
    from covplan.fly.mission_protocol import MissionClient, MissionError, ProtocolOptions

    items = ([ITEMS[0]] if autopilot == "ardupilot" else []) + ITEMS  # ArduPilot: seq 0 home
    with one_vehicle(autopilot, ignore_counts=2) as (v, link):
        client = MissionClient(link, 255, ProtocolOptions(timeout=0.3, retries=3))
        stats = client.upload(items)
        assert stats.resent == 2 and [t for _, t in v.log].count("MISSION_COUNT lost") == 2
        stored = v.mission.items[mi.MISSION_TYPE_MISSION]
        assert len(stored) == len(items)
        assert all(mi.differences(mi.kept(a, autopilot), b) == []
                   for a, b in zip(items, stored, strict=True))
    with one_vehicle(autopilot, ignore_counts=99) as (v, link):
        client = MissionClient(link, 255, ProtocolOptions(timeout=0.2, retries=2))
        with pytest.raises(MissionError, match="mission upload: no answer to MISSION_COUNT "
                                               "after 2 retries"):
            client.upload(items)


def test_the_sim_command_loses_an_item_and_upload_repairs_it(smoothed, tmp_path):
    """`covplan sim --drop-mission-item` in its own process, `covplan upload` against it."""
    import os
    import signal
    import subprocess
    import sys

    from cp_helpers import ROOT

    names, ports, m = exported(smoothed, tmp_path, "px4")
    proc = subprocess.Popen([sys.executable, "-m", "covplan.cli", "sim", "--mission", str(m),
                             "--drop-mission-item", "2", "--ready-delay", "0.2"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "COLUMNS": "300"})
    try:
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)],
                          env={"COLUMNS": "200"})
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert r.exit_code == 0, r.output
    assert r.output.count("identical") == len(names)
    for n in names:
        line = next(ln for ln in out.splitlines() if ln.startswith(f"{n}: ") and "lost" in ln)
        assert "MISSION_ITEM_INT 2 lost" in line and "items stored" in line


def test_export_keys_are_checked_like_every_mission_key(tmp_path):
    from covplan.errors import InputError
    from covplan.mission import parse_mission

    base = {"agents": [{"name": "a", "position": [0, 0, 1]}]}
    m = parse_mission({**base, "export": {"autopilot": "ardupilot", "stagger": 2}}, tmp_path)
    assert m.export.autopilot == "ardupilot" and m.export.stagger == 2.0
    with pytest.raises(InputError, match=r"export.tolerence: unknown key \(did you mean "
                                         r"'tolerance'\?\)"):
        parse_mission({**base, "export": {"tolerence": 0.1}}, tmp_path)
    with pytest.raises(InputError, match=r"export.autopilot: expected one of px4, ardupilot"):
        parse_mission({**base, "export": {"autopilot": "inav"}}, tmp_path)
    with pytest.raises(InputError, match=r"export.tolerance: expected a number > 0"):
        parse_mission({**base, "export": {"tolerance": 0}}, tmp_path)


def test_an_rtl_mission_returns_home_and_lands(tmp_path):
    """fly.on_finish rtl: after the final hold the vehicles return to their launch points and
    land, and fly --auto lets the mode change to RTL happen (it is the mission's own)."""
    import math

    from test_export import crossing

    traj = crossing(tmp_path / "traj")
    ports = dict(zip(["a", "b"], free_udp_ports(2), strict=True))
    raw = {"name": "crossing", "agents": [{"name": "a", "position": [-2, 0, 1.5]},
                                          {"name": "b", "position": [0, -2, 1.5]}],
           "geo": GEO, "collision": {"rho": 0.5},
           "fly": {"hold": 1.0, "on_finish": "rtl",
                   "vehicles": {n: {"connection": f"udpin:127.0.0.1:{p}"}
                                for n, p in ports.items()}}}
    m = tmp_path / "m.yaml"
    m.write_text(yaml.safe_dump(raw))
    r = runner.invoke(app, ["export", str(traj), "-m", str(m), "-o", str(tmp_path / "export"),
                            "--format", "qgc", "--speed", "1.0"])
    assert r.exit_code == 0, r.output
    with fleet(m, ["a", "b"], ports, "px4") as f:
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)])
        assert r.exit_code == 0, r.output
        r = runner.invoke(app, ["fly", str(traj), "-m", str(m), "-o", str(tmp_path / "flight"),
                                "--auto"])
        assert r.exit_code == 0, r.output
        for v in f.vehicles.values():
            assert "mode RTL" in [t for _, t in v.log] and not v.armed
            assert math.dist(v.p[:2], v.home[:2]) < 0.5 and v.p[2] == 0.0  # 4 m from the end
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    assert doc["outcome"] == "completed"
    assert all(v["final_error"] < 0.5 for v in doc["vehicles"])
