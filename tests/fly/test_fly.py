"""`covplan fly` against the simulated fleet over real UDP on loopback, faults included.

Every test picks free ports from the OS, and stops every fleet and process it starts.
"""

from __future__ import annotations

import dataclasses
import math
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import yaml
from cp_helpers import ROOT, sigint_default
from typer.testing import CliRunner

from covplan.cli import app
from covplan.cli.sim import free_udp_ports, sim_vehicles
from covplan.fly.fly import Flight, FlightError, FlyOptions
from covplan.fly.sim import SimFleet, SimOptions
from covplan.io.folders import write_folder
from covplan.smooth.folder import read_trajectories, traj_files
from covplan.smooth.smooth import SmoothOptions, smooth

runner = CliRunner()


def make_traj(folder: Path, n: int, length: float = 1.0, spacing: float = 3.0,
              pitch: float = -0.4) -> dict[str, tuple]:
    """A trajectory folder of n agents, each flying `length` m in x at 1.5 m height,
    `spacing` m apart, the camera pitching from level to `pitch` rad; returns the starts."""
    paths, starts = {}, {}
    for k in range(n):
        t = np.linspace(0, 4, 201)
        x = np.linspace(0, length, 201)
        P = np.column_stack([x, np.full(201, spacing * k), np.full(201, 1.5)])
        yaw = np.linspace(0, 0.5, 201)
        pt = np.linspace(0, pitch, 201)
        U = np.column_stack([np.cos(yaw) * np.cos(pt), np.sin(yaw) * np.cos(pt), np.sin(pt)])
        paths[f"v{k}"] = (t, P, U)
        starts[f"v{k}"] = tuple(float(x) for x in P[0])
    opt = SmoothOptions(speed=0.5, accel=1.0, yaw_rate=1.0, rate=50)
    res = smooth(list(paths), paths, set(), 0.5, np.inf, opt)
    write_folder(folder, traj_files(res, opt, folder.parent / "plan", set()))
    return starts


def make_mission(path: Path, starts: dict, ports: dict[str, int], **fly) -> Path:
    raw = {"name": "t", "agents": [{"name": n, "position": list(p)} for n, p in starts.items()],
           "fly": {"hold": 1.0, "link_timeout": 2.0, **fly,
                   "vehicles": {n: {"connection": f"udpin:127.0.0.1:{ports[n]}"} for n in starts}}}
    path.write_text(yaml.safe_dump(raw))
    return path


@contextmanager
def fleet(starts: dict, ports: dict[str, int], per: dict[str, dict] | None = None, geo=None,
          **opt):
    """A simulated fleet under the starts; per: per-vehicle SimOptions changes."""
    names = list(starts)
    base = SimOptions(**opt)
    options = {n: dataclasses.replace(base, **ch) for n, ch in (per or {}).items()}
    f = SimFleet(sim_vehicles(names, starts, [ports[n] for n in names], {}, geo, None, options),
                 base)
    f.start()
    try:
        yield f
    finally:
        f.stop()


def setup(tmp_path, n, **fly):
    starts = make_traj(tmp_path / "traj", n)
    ports = dict(zip(starts, free_udp_ports(n), strict=True))
    return starts, ports, make_mission(tmp_path / "m.yaml", starts, ports, **fly)


def check_completed(tmp_path, n):
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    assert doc["outcome"] == "completed"
    assert len(doc["vehicles"]) == n
    for v in doc["vehicles"]:
        assert v["status"] == "completed" and v["final_error"] < 0.1, v
    rows = (tmp_path / "flight" / "flight.csv").read_text().splitlines()
    assert rows[0] == "agent,t,x_ref,y_ref,z_ref,yaw_ref,pitch_ref,x,y,z,yaw,pitch"
    assert len(rows) > 50 * n
    return doc


def final_pitch_ok(f, tmp_path, tol_deg=2.0):
    """Every simulated gimbal ends within tol_deg of its planned final pitch."""
    traj = read_trajectories(tmp_path / "traj")
    for name, v in f.vehicles.items():
        want = float(traj.agents[name]["pitch"][-1])
        assert abs(math.degrees(v.gimbal.pitch - want)) < tol_deg, (name, v.gimbal.pitch, want)


def test_four_px4_vehicles_ask_for_telemetry_and_fly(tmp_path):
    """4 PX4-flavoured vehicles that stream nothing unasked, several seconds of estimator
    delay, their first arming refused for the heading; the camera pitch is flown; one vehicle
    forgets its streams mid-flight (as after a restart of its MAVLink stack) and is asked
    again. One allows a lower yaw rate than the trajectory asks: a warning before arming."""
    starts, ports, mission = setup(tmp_path, 4)
    per = {"v3": {"params": (("MC_YAWRATE_MAX", 5.0),)}}
    with fleet(starts, ports, per, autopilot="px4", ready_delay=3.0) as f:
        def forget():
            _when(lambda: f.vehicles["v2"].mode == "OFFBOARD" and abs(f.vehicles["v2"].v[1]) > 0.05)
            f.vehicles["v2"].intervals.clear()

        helper = Helper(forget)
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
        helper.check()
        assert r.exit_code == 0, r.output
        for v in f.vehicles.values():
            texts = [t for _, t in v.log]
            assert "armed" in texts and "landed and disarmed" in texts, texts
            assert "interval LOCAL_POSITION_NED 50 Hz" in texts
        assert [t for _, t in f.vehicles["v2"].log].count("interval LOCAL_POSITION_NED 50 Hz") >= 2
        final_pitch_ok(f, tmp_path)
    doc = check_completed(tmp_path, 4)
    for v in doc["vehicles"]:
        assert v["autopilot"] == "px4" and v["gimbal"] == "v2"
        assert "Preflight Fail: heading estimate not stable" in v["statustexts"]
        assert v["frame"]["source"] == "ground" and abs(v["frame"]["ground_offset"] + 0.42) < 0.01
        assert v["final_pitch_error_deg"] < 2.0
    by = {v["name"]: v for v in doc["vehicles"]}
    assert by["v2"]["stream_rerequests"] >= 1
    assert any("MC_YAWRATE_MAX 5 deg/s" in w for w in by["v3"]["warnings"])
    assert not by["v0"]["warnings"]
    assert "MC_YAWRATE_MAX 5 deg/s" in " ".join(r.output.split())
    rows = (tmp_path / "flight" / "flight.csv").read_text().splitlines()
    assert all(r.split(",")[-1] != "" for r in rows[-20:])  # the gimbal's measured pitch


def test_two_ardupilot_vehicles_after_a_40_s_estimator(tmp_path):
    """2 ArduPilot-flavoured vehicles whose local position starts after 40 s; one is an old
    firmware (SET_MESSAGE_INTERVAL UNSUPPORTED: REQUEST_DATA_STREAM) with a mount instead of a
    gimbal manager. Both fly, point their cameras and trigger them during the hold."""
    starts, ports, mission = setup(tmp_path, 2, capture=True, ready_timeout=60)
    per = {"v1": {"intervals": False, "gimbal": "mount"}}
    with fleet(starts, ports, per, autopilot="ardupilot", ready_delay=40.0) as f:
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
        assert r.exit_code == 0, r.output
        for v in f.vehicles.values():
            texts = [t for _, t in v.log]
            assert any(t.startswith("takeoff to") for t in texts)
            assert v.captures == 1, texts
            t_armed = next(t for t, text in v.log if text == "armed")
            assert t_armed >= 40.0
        assert any(t.startswith("data stream") for _, t in f.vehicles["v1"].log)
        final_pitch_ok(f, tmp_path)
    doc = check_completed(tmp_path, 2)
    by = {v["name"]: v for v in doc["vehicles"]}
    assert by["v0"]["gimbal"] == "v2" and by["v1"]["gimbal"] == "mount"
    assert "LOCAL_POSITION_NED" in by["v1"]["fallback_streams"] and not by["v0"]["fallback_streams"]
    assert by["v1"]["gimbal_limits_deg"] == [-90.0, 30.0]
    assert all(v["captures"] == ["DO_DIGICAM_CONTROL ACCEPTED"] for v in doc["vehicles"])
    assert any(t.startswith("PreArm") for t in by["v0"]["statustexts"])
    assert "EKF3 IMU0 is using GPS" in by["v0"]["statustexts"]


def test_geo_anchored_mission_with_vehicles_booted_apart(tmp_path):
    """A geo mission (+x at heading 60 deg) flown by a PX4 and an ArduPilot vehicle that
    booted 12 m apart, each with its own EKF origin: every final pose, taken from the
    simulator's truth and converted to the world frame independently, is the plan's."""
    import pymap3d

    from covplan.io.geo import Geo, lla_to_world

    geo = Geo(47.3977, 8.5456, 500.0, 60.0)
    starts = make_traj(tmp_path / "traj", 2, spacing=12.0)
    ports = dict(zip(starts, free_udp_ports(2), strict=True))
    mission = make_mission(tmp_path / "m.yaml", starts, ports)
    raw = yaml.safe_load(mission.read_text())
    raw["geo"] = {"lat": geo.lat, "lon": geo.lon, "alt": geo.alt, "heading": geo.heading}
    mission.write_text(yaml.safe_dump(raw))
    per = {"v1": {"autopilot": "ardupilot"}}
    with fleet(starts, ports, per, geo=geo, autopilot="px4", ready_delay=3.0) as f:
        v0, v1 = f.vehicles["v0"], f.vehicles["v1"]
        assert v0.lla != v1.lla and np.all(v0.p == 0) and np.all(v1.p == 0)
        d = np.linalg.norm(pymap3d.geodetic2enu(*v1.lla, *v0.lla))
        assert d >= 10.0
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
        assert r.exit_code == 0, r.output
        traj = read_trajectories(tmp_path / "traj")
        for name, v in f.vehicles.items():
            # the vehicle's true position (local NED -> WGS84 -> world), at the end of the hold
            final = v.at_mode["LAND"]
            e, n, u = final[1], final[0], -final[2]
            lla = pymap3d.enu2geodetic(e, n, u, *v.origin_lla())
            world = lla_to_world(np.array([lla]), geo)[0]
            want = traj.agents[name]["pos"][-1]
            assert np.linalg.norm(world - want) < 0.1, (name, world, want)
            yaw_world = math.pi / 2 - final[3] + math.radians(geo.heading - 90.0)
            dyaw = (yaw_world - traj.agents[name]["yaw"][-1] + math.pi) % (2 * math.pi) - math.pi
            assert abs(dyaw) < 0.05, (name, yaw_world)
    doc = check_completed(tmp_path, 2)
    for v in doc["vehicles"]:
        assert v["frame"]["source"] == "geo" and abs(v["frame"]["yaw_deg"] + 30.0) < 1e-6
        assert not v["warnings"]


def test_dry_run_arms_nothing(tmp_path):
    starts, ports, mission = setup(tmp_path, 2)
    with fleet(starts, ports) as f:
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "--dry-run"],
                          env={"COLUMNS": "200"})
        assert r.exit_code == 0, r.output
        assert "reachable" in r.output and "px4" in r.output and "yes" in r.output
        assert not any(v.armed for v in f.vehicles.values())
        assert all("armed" not in [t for _, t in v.log] for v in f.vehicles.values())


def test_an_ardupilot_without_a_mount_is_not_asked_for_mount_status(tmp_path):
    """ArduCopter SITL with no mount: no gimbal manager answers, so fly takes the mount path;
    it took GIMBAL_DEVICE_ATTITUDE_STATUS's interval, so fly does not also ask for
    MOUNT_STATUS, which today's ArduPilot no longer has (DENIED, and SITL's "No ap_message for
    mavlink id (158)" in the operator's view, seen on ArduCopter SITL)."""
    starts, ports, mission = setup(tmp_path, 1)
    with fleet(starts, ports, {"v0": {"gimbal": "none"}}, autopilot="ardupilot",
               ready_delay=1.0):
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")], env={"COLUMNS": "200"})
        assert r.exit_code == 0, r.output
        assert "No ap_message" not in r.output
    doc = check_completed(tmp_path, 1)
    assert doc["vehicles"][0]["gimbal"] == "mount"
    assert not [t for t in doc["vehicles"][0]["statustexts"] if "No ap_message" in t]


def test_arming_refused_for_a_while_then_accepted(tmp_path):
    starts, ports, mission = setup(tmp_path, 1)
    with fleet(starts, ports, autopilot="ardupilot", ready_delay=3.0):
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
        assert r.exit_code == 0, r.output
    doc = check_completed(tmp_path, 1)
    assert any("PreArm" in t for t in doc["vehicles"][0]["statustexts"])
    # the refusals are in the log, but the completed flight's summary does not end on them:
    # they are counted as resolved by the accepted retry, the later texts listed with times
    assert "v0: 1 earlier text(s) before an accepted retry" in r.output or \
        "earlier text(s) before an accepted retry" in r.output, r.output
    assert "PreArm" not in r.output.split("earlier text(s)")[1], r.output


def test_a_vehicle_that_never_answers(tmp_path):
    starts, ports, mission = setup(tmp_path, 2)
    traj = read_trajectories(tmp_path / "traj")
    dead = free_udp_ports(1)[0]
    with fleet({"v0": starts["v0"]}, ports) as f:
        conns = {"v0": f"udpin:127.0.0.1:{ports['v0']}", "v1": f"udpin:127.0.0.1:{dead}"}
        flight = Flight(traj, conns, FlyOptions(connect_timeout=1.5))
        with pytest.raises(FlightError, match=rf"vehicle 'v1': no heartbeat on 'udpin:127.0.0.1:"
                                              rf"{dead}' within"):
            flight.run()
        flight.close()
        time.sleep(0.3)
        assert not f.vehicles["v0"].armed
        assert "arm requested" not in [t for _, t in f.vehicles["v0"].log]


def _when(cond, timeout=120.0, what=""):  # generous: a loaded machine is slow to start
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"condition not reached within {timeout:g} s"
                                 f"{': ' + what if what else ''}")
        time.sleep(0.05)


class Helper:
    """A test's helper thread (it waits for the vehicles, then acts on them): started at
    once; ``check()`` (call it where the test goes on from what it did) waits for it and
    re-raises its failure there, so that a helper that died shows as its own cause."""

    def __init__(self, fn, timeout: float = 600.0) -> None:
        self.error: BaseException | None = None
        self.timeout = timeout
        self.thread = threading.Thread(target=self._run, args=(fn,), daemon=True,
                                       name=f"helper-{fn.__name__}")
        self.thread.start()

    def _run(self, fn) -> None:
        try:
            fn()
        except BaseException as exc:  # re-raised in the test by check()
            self.error = exc

    def check(self) -> None:
        self.thread.join(self.timeout)
        assert not self.thread.is_alive(), f"{self.thread.name} still running"
        if self.error is not None:
            raise AssertionError(f"{self.thread.name} failed: {self.error}") from self.error


def test_heartbeat_lost_mid_flight_sends_everybody_to_on_abort(tmp_path):
    starts, ports, mission = setup(tmp_path, 3)
    with fleet(starts, ports, ready_delay=0.2) as f:
        def kill():
            _when(lambda: all(v.mode == "OFFBOARD" and v.p[2] < -1.0 and
                              abs(v.v[1]) > 0.05 for v in f.vehicles.values()))
            f.vehicles["v1"].muted = True

        helper = Helper(kill)
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
        helper.check()
        assert r.exit_code == 4, r.output
        assert "vehicle 'v1' lost" in r.output
        time.sleep(0.3)
        for name in ("v0", "v2"):
            assert f.vehicles[name].mode == "LOITER"  # on_abort: hold
            assert "mode LOITER" in [t for _, t in f.vehicles[name].log]
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    assert doc["outcome"] == "aborted" and "v1" in doc["reason"]
    assert {v["status"] for v in doc["vehicles"]} == {"aborted"}
    assert len((tmp_path / "flight" / "flight.csv").read_text().splitlines()) > 1


def setpoint_gap_until(v, t_end: float, span: float = 3.0) -> float:
    """The longest time (s) simulated vehicle v went without a setpoint in the span s before
    t_end (its time), t_end included."""
    rx = [t for t in v.sp_rx if t_end - span <= t <= t_end] + [t_end]
    return float(np.max(np.diff([t_end - span] + rx)))


def test_an_abort_reaches_every_vehicle_before_its_offboard_loss_failsafe(tmp_path):
    """A plain link loss of the middle vehicle of three: on_abort goes to the others at once,
    and each keeps getting hold setpoints at the stream rate until its mode change is
    acknowledged, so none falls into PX4's offboard-loss RTL (COM_OF_LOSS_T 1 s) first, even
    though the lost one never answers (3 tries of 0.5 s)."""
    starts = make_traj(tmp_path / "traj", 3, length=4.0)
    ports = dict(zip(starts, free_udp_ports(3), strict=True))
    mission = make_mission(tmp_path / "m.yaml", starts, ports)
    with fleet(starts, ports, ready_delay=0.2) as f:
        def kill():
            _when(lambda: all(v.mode == "OFFBOARD" and abs(v.v[1]) > 0.05
                              for v in f.vehicles.values()), 60)
            f.vehicles["v1"].muted = True

        helper = Helper(kill)
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
        helper.check()
        assert r.exit_code == 4, r.output
        assert "lost" in r.output  # v1 (or, on a stalled machine, another first)
        time.sleep(0.5)
        gaps = {}
        for name in ("v0", "v2"):
            v = f.vehicles[name]
            modes = [(t, text) for t, text in v.log if text.startswith("mode ")]
            assert modes[-1][1] == "mode LOITER", modes  # on_abort: hold, no RTL before it
            assert "mode RTL" not in [text for _, text in modes], modes
            gaps[name] = setpoint_gap_until(v, modes[-1][0])
        print("setpoint gap before the abort's mode change (s):", gaps)
        for name, gap in gaps.items():
            assert gap < f.vehicles[name].params["COM_OF_LOSS_T"], gaps


def test_a_far_start_and_an_airborne_vehicle_are_refused_before_arming(tmp_path):
    """v0 rests 150 m from its start (fly.max_transit 100 m), v1 is already hovering (armed,
    EXTENDED_SYS_STATE in the air), v2 is fine: fly and its dry run refuse, one line for each
    refused vehicle, and nothing is armed or commanded; with v1's airborne_start only v0 is
    refused; a vehicle that does not answer is named by the dry run too."""
    starts = make_traj(tmp_path / "traj", 3)
    ports = dict(zip(starts, free_udp_ports(3), strict=True))
    mission = make_mission(tmp_path / "m.yaml", starts, ports, ready_timeout=60.0)
    spawn = dict(starts, v0=(starts["v0"][0] + 150.0, *starts["v0"][1:]))
    with fleet(spawn, ports, ready_delay=0.2) as f:
        v1 = f.vehicles["v1"]
        with v1.lock:
            v1.p = np.array([0.0, 0.0, -3.0])
            v1.armed, v1.mode = True, "LOITER"
            v1.hold_at = v1.p.copy()
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
        assert r.exit_code == 4, r.output
        assert "refused before arming" in r.output, r.output
        assert "vehicle 'v0': its start is 150.0 m from where it rests" in r.output, r.output
        assert "vehicle 'v1': not landed (in the air" in r.output, r.output
        assert "vehicle 'v2'" not in r.output.split("refused before arming")[1].split(
            "nothing was armed")[0]
        for name in ("v0", "v2"):
            assert not f.vehicles[name].armed
            assert "armed" not in [t for _, t in f.vehicles[name].log]
        assert v1.mode == "LOITER" and not [t for _, t in v1.log if t.startswith("mode")]
        doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
        assert doc["outcome"] == "aborted" and "refused" in doc["reason"]
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "--dry-run"])
        assert r.exit_code == 4, r.output
        assert "vehicle 'v0': its start is" in r.output and "vehicle 'v1': not landed" in r.output

        raw = yaml.safe_load(mission.read_text())
        raw["fly"]["vehicles"]["v1"]["airborne_start"] = True
        raw["fly"]["vehicles"]["v2"]["connection"] = f"udpin:127.0.0.1:{free_udp_ports(1)[0]}"
        raw["fly"]["vehicles"]["v2"]["autopilot"] = "ardupilot"
        mission.write_text(yaml.safe_dump(raw))
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "--dry-run"])
        assert r.exit_code == 4, r.output
        assert "vehicle 'v0': its start is" in r.output
        assert "vehicle 'v1'" not in r.output.split("not every vehicle may fly")[1]
        assert "vehicle 'v2': no heartbeat on" in r.output and "within 10 s" in r.output


def test_a_vehicle_of_another_autopilot_is_refused(tmp_path):
    starts, ports, mission = setup(tmp_path, 1)
    raw = yaml.safe_load(mission.read_text())
    raw["fly"]["vehicles"]["v0"]["autopilot"] = "ardupilot"
    mission.write_text(yaml.safe_dump(raw))
    with fleet(starts, ports, ready_delay=0.2) as f:
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "--dry-run"])
        assert r.exit_code == 4, r.output
        assert "vehicle 'v0': its autopilot is px4, the mission says ardupilot" in r.output
        assert not f.vehicles["v0"].armed


def test_texts_from_the_vehicle_are_data(tmp_path):
    """A STATUSTEXT with rich markup ([/]), one with terminal escapes, then a flood of 400:
    the flight completes and its folder is written, every text is shown and kept escaped,
    and no more than the bound is kept (the rest counted)."""
    from covplan.fly.state import TEXTS_KEPT

    starts, ports, mission = setup(tmp_path, 1)
    with fleet(starts, ports, ready_delay=0.2) as f:
        v = f.vehicles["v0"]

        def talk():
            _when(lambda: v.mode == "OFFBOARD" and v.armed, 120)
            v.statustext("[/] closing [bold]nothing")
            v.statustext("\x1b]0;pwned\x07\x1b[2J\rgone")
            for k in range(400):
                v.statustext(f"flood {k}")
                time.sleep(0.002)

        helper = Helper(talk)
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
        helper.check()
    assert r.exit_code == 0, r.output
    assert "MarkupError" not in r.output and "\x1b" not in r.output
    assert ": [/] closing [bold]nothing" in r.output
    assert ": \\x1b]0;pwned\\x07\\x1b[2J\\rgone" in r.output
    assert r.output.count("flood 7\n") == 1  # each text once, with its mission time
    assert re.search(r"v0 at -?\d+\.\d s: flood 7", r.output), r.output
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    texts = doc["vehicles"][0]["statustexts"]
    assert "[/] closing [bold]nothing" in texts
    assert "\\x1b]0;pwned\\x07\\x1b[2J\\rgone" in texts
    assert len(texts) == TEXTS_KEPT and doc["vehicles"][0]["statustexts_not_kept"] > 100
    assert "more texts (not kept)" in r.output


def test_arm_denied_is_a_clear_error(tmp_path):
    starts, ports, mission = setup(tmp_path, 2)
    with fleet(starts, ports, deny_arm=True):
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
    assert r.exit_code == 4, r.output
    assert "arming DENIED" in r.output and "safety switch" in r.output
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    assert doc["outcome"] == "aborted"


def test_sigint_during_streaming(tmp_path):
    # 4 m at 0.5 m/s: about 9 s of streaming, so that on a loaded machine the signal still
    # lands while the references stream (with 1 m the flight could end before it was sent).
    starts = make_traj(tmp_path / "traj", 2, length=4.0)
    ports = dict(zip(starts, free_udp_ports(2), strict=True))
    mission = make_mission(tmp_path / "m.yaml", starts, ports)
    with fleet(starts, ports, ready_delay=0.2) as f:
        proc = subprocess.Popen([sys.executable, "-m", "covplan.cli", "fly",
                                 str(tmp_path / "traj"), "-m", str(mission), "-o",
                                 str(tmp_path / "flight")], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, preexec_fn=sigint_default)
        try:
            _when(lambda: all(v.mode == "OFFBOARD" and abs(v.v[1]) > 0.05
                              for v in f.vehicles.values()))
            proc.send_signal(signal.SIGINT)
            _, stderr = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 130, stderr
        assert stderr.count("interrupted") == 1, stderr  # one message, not the error and a line
        time.sleep(0.3)
        for v in f.vehicles.values():
            assert v.mode == "LOITER", v.log
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    assert doc["outcome"] == "aborted"


PHASES = {  # what the simulated fleet shows in each phase of `fly`
    "wait": lambda v: v.gcs_seen > 0 and not v.ready,  # connected, its estimator not ready
    "takeoff": lambda v: v.armed and v.mode == "OFFBOARD" and v.v[2] < -0.05,
    "stream": lambda v: v.mode == "OFFBOARD" and abs(v.v[1]) > 0.05,
}


@pytest.mark.parametrize("signame,phase", [("SIGTERM", "wait"), ("SIGHUP", "takeoff"),
                                           ("SIGTERM", "stream"), ("SIGHUP", "stream")])
def test_sigterm_and_sighup_abort_as_ctrl_c_does(tmp_path, signame, phase):
    """A service manager's SIGTERM or a closed session's SIGHUP: on_abort to every vehicle in
    the air, the flight folder written, exit 128 + the signal's number, one message; a second
    signal sent at once does not cut the abort short."""
    sig = getattr(signal, signame)
    starts = make_traj(tmp_path / "traj", 2, length=4.0)
    ports = dict(zip(starts, free_udp_ports(2), strict=True))
    mission = make_mission(tmp_path / "m.yaml", starts, ports, ready_timeout=120.0)
    with fleet(starts, ports, ready_delay=60.0 if phase == "wait" else 0.2) as f:
        proc = subprocess.Popen([sys.executable, "-m", "covplan.cli", "fly",
                                 str(tmp_path / "traj"), "-m", str(mission), "-o",
                                 str(tmp_path / "flight")], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            _when(lambda: all(PHASES[phase](v) for v in f.vehicles.values()), 90)
            proc.send_signal(sig)
            time.sleep(0.05)
            proc.send_signal(sig)  # ignored until the abort commands are sent
            _, stderr = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 128 + sig, stderr
        assert stderr.count("interrupted") == 1, stderr
        assert f"interrupted ({signame})" in stderr, stderr
        assert "Traceback" not in stderr, stderr
        time.sleep(0.3)
        for v in f.vehicles.values():
            if phase == "wait":
                assert not v.armed and "armed" not in [t for _, t in v.log], v.log
            else:
                assert v.mode == "LOITER", v.log  # on_abort: hold
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    assert doc["outcome"] == "aborted" and signame in doc["reason"], doc["reason"]
    want = {"not flown"} if phase == "wait" else {"aborted"}
    assert {v["status"] for v in doc["vehicles"]} == want


MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")


def test_through_a_mavlink_router(tmp_path):
    """sim -> MAVProxy (one router per vehicle) -> covplan, all on loopback."""
    assert Path(MAVPROXY).exists(), "MAVProxy is a test dependency (pip install MAVProxy)"
    starts = make_traj(tmp_path / "traj", 2)
    p = free_udp_ports(4)
    sim_ports = {"v0": p[0], "v1": p[1]}  # the routers' masters: the sim sends here
    gcs_ports = {"v0": p[2], "v1": p[3]}  # covplan listens here
    mission = make_mission(tmp_path / "m.yaml", starts, gcs_ports)
    procs = []
    try:
        for n in starts:
            procs.append(subprocess.Popen(
                [sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{sim_ports[n]}",
                 f"--out=udpout:127.0.0.1:{gcs_ports[n]}", "--daemon", "--non-interactive",
                 "--nowait", f"--state-basedir={tmp_path}"],
                cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with fleet(starts, sim_ports, autopilot="px4", ready_delay=0.5):
            r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                    str(tmp_path / "flight")])
            assert r.exit_code == 0, r.output
        check_completed(tmp_path, 2)
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def test_a_leaving_agent_lands_when_its_references_end(tmp_path):
    """Agent v1's references end 2 s early (it leaves): it lands while v0 still flies."""
    starts = make_traj(tmp_path / "traj", 2)
    csv_path = tmp_path / "traj" / "trajectories.csv"
    lines = csv_path.read_text().splitlines()
    rows_v1 = [ln for ln in lines[1:] if ln.startswith("v1,")]
    keep_v1 = set(rows_v1[: len(rows_v1) - 100])  # 2 s at 50 Hz
    csv_path.write_text("\n".join([lines[0]] + [ln for ln in lines[1:] if not ln.startswith("v1,")
                                                or ln in keep_v1]) + "\n")
    ports = dict(zip(starts, free_udp_ports(2), strict=True))
    mission = make_mission(tmp_path / "m.yaml", starts, ports)
    with fleet(starts, ports, ready_delay=0.2) as f:
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
        assert r.exit_code == 0, r.output
        t_land = {n: next(t for t, text in v.log if text == "mode LAND")
                  for n, v in f.vehicles.items()}
    assert t_land["v0"] - t_land["v1"] > 2.0  # v1 landed on its own end, v0 after its hold


def test_sim_command_runs_until_stopped(tmp_path):
    """`covplan sim` speaks MAVLink on loopback with one system id per vehicle, ArduPilot's
    fields when asked, and stops cleanly on SIGTERM."""
    from covplan.fly import _mavlink as mv

    base = free_udp_ports(1)[0]
    listeners = [mv.connect(f"udpin:127.0.0.1:{base + k}", 255, 190) for k in range(2)]
    proc = subprocess.Popen([sys.executable, "-m", "covplan.cli", "sim", "--vehicles", "2",
                             "--base-port", str(base), "--autopilot", "ardupilot"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen = {}
        for link in listeners:
            hb = link.recv_match(type="HEARTBEAT", blocking=True, timeout=20)
            assert hb is not None, "no heartbeat from the simulated fleet"
            seen[hb.get_srcSystem()] = hb.autopilot
        assert seen == {1: mv.AUTOPILOT_ARDUPILOT, 2: mv.AUTOPILOT_ARDUPILOT}
        # nothing but HEARTBEAT and STATUSTEXT until asked, as ArduPilot (and its EKF origin
        # and home once, when set)
        kinds = set()
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            m = listeners[0].recv_match(blocking=True, timeout=0.2)
            if m is not None:
                kinds.add(m.get_type())
        assert kinds <= {"HEARTBEAT", "STATUSTEXT", "GPS_GLOBAL_ORIGIN", "HOME_POSITION"}, kinds
        link = listeners[0]
        link.mav.command_long_send(1, 1, mv.MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                   mv.MSG_LOCAL_POSITION_NED, 50000, 0, 0, 0, 0, 0)
        ack = link.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.result == mv.MAV.MAV_RESULT_ACCEPTED
        link.mav.command_long_send(1, 1, mv.MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 99999, 50000,
                                   0, 0, 0, 0, 0)  # no such message: ArduPilot DENIES
        ack = link.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.result == mv.MAV.MAV_RESULT_DENIED
        pos = link.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=10)
        assert pos is not None and abs(pos.z) < 1e-6  # on the ground (after its ready delay)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for link in listeners:
            link.close()
    assert proc.returncode == 0
    assert "uav1: sysid 1, ardupilot" in out and "uav2" in out


def test_sim_boots_a_from_structure_mission_under_its_starts(tmp_path):
    """`covplan sim --mission` with `geo: from-structure`: the anchor comes from the
    landmarks' recorded offset and CRS, and each vehicle's EKF origin and home are under its
    start (the GPS_GLOBAL_ORIGIN / HOME_POSITION it sends), not at the simulator's default."""
    from covplan.cli.extract import mission_with_geo
    from covplan.fly import _mavlink as mv
    from covplan.io.geo import world_to_lla
    from covplan.io.landmarks import Landmarks, read_landmarks, write_landmarks
    from covplan.mission import load_mission

    lm = tmp_path / "lm.ply"
    write_landmarks(lm, Landmarks(np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]]),
                                  np.array([[1.0, 0, 0], [1.0, 0, 0]]),
                                  ("offset 500300 5400200 0", "crs EPSG:25832")))
    ports = free_udp_ports(2)
    starts = {"a": [-5.0, -8.0, 3.0], "b": [5.0, 40.0, 5.0]}
    m = tmp_path / "m.yaml"
    m.write_text(yaml.safe_dump({
        "landmarks": str(lm), "geo": "from-structure",
        "agents": [{"name": n, "position": p} for n, p in starts.items()],
        "fly": {"vehicles": {n: {"connection": f"udpin:127.0.0.1:{port}"}
                             for n, port in zip(starts, ports, strict=True)}}}))
    geo = mission_with_geo(load_mission(m), read_landmarks(lm), str(lm)).geo
    listeners = [mv.connect(f"udpin:127.0.0.1:{port}", 255, 190) for port in ports]
    proc = subprocess.Popen([sys.executable, "-m", "covplan.cli", "sim", "--mission", str(m),
                             "--autopilot", "ardupilot", "--ready-delay", "0.5"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for name, link in zip(starts, listeners, strict=True):
            want = world_to_lla(np.array([[starts[name][0], starts[name][1], 0.0]]), geo)[0]
            for kind in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
                msg = link.recv_match(type=kind, blocking=True, timeout=30)
                assert msg is not None, (name, kind, proc.poll())
                assert msg.latitude * 1e-7 == pytest.approx(want[0], abs=2e-7), (name, kind)
                assert msg.longitude * 1e-7 == pytest.approx(want[1], abs=2e-7), (name, kind)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for link in listeners:
            link.close()
    assert proc.returncode == 0


def test_bad_references_are_refused_before_anything_flies(tmp_path):
    """A NaN in trajectories.csv, an agent the mission names but the folder lacks, and a
    reference outside planner.bounds: exit 2 naming the file, line and column or the value."""
    starts = make_traj(tmp_path / "traj", 2)
    ports = dict(zip(starts, free_udp_ports(2), strict=True))
    mission = make_mission(tmp_path / "m.yaml", starts, ports)
    csv_path = tmp_path / "traj" / "trajectories.csv"
    good = csv_path.read_text()
    lines = good.splitlines()
    cells = lines[5].split(",")
    cells[3] = "nan"  # y of line 6
    csv_path.write_text("\n".join(lines[:5] + [",".join(cells)] + lines[6:]) + "\n")
    r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                            str(tmp_path / "flight")])
    assert r.exit_code == 2, r.output
    assert "trajectories.csv: line 6: column 'y': expected a finite number" in r.output
    csv_path.write_text("\n".join([lines[0]] + [ln for ln in lines[1:] if ln.startswith("v0,")])
                        + "\n")
    r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "--dry-run"])
    assert r.exit_code == 2 and "'v1'" in r.output and "has no rows" in r.output, r.output
    csv_path.write_text(good)
    raw = yaml.safe_load(mission.read_text())
    raw["planner"] = {"bounds": {"min": [-1.0, -1.0, 0.3], "max": [0.5, 10.0, 3.0]}}
    mission.write_text(yaml.safe_dump(raw))
    r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                            str(tmp_path / "flight")])
    assert r.exit_code == 2 and "outside planner.bounds" in r.output, r.output
    assert not (tmp_path / "flight").exists()


def test_a_vehicle_that_never_gets_a_position(tmp_path):
    """An estimator that never converges: the dry run says what it waits for, the flight
    stops cleanly after fly.ready_timeout, nothing armed."""
    starts, ports, mission = setup(tmp_path, 2, ready_timeout=3.0)
    per = {"v1": {"ready_delay": 1e6}}
    with fleet(starts, ports, per, ready_delay=0.5) as f:
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "--dry-run"],
                          env={"COLUMNS": "250"})
        assert r.exit_code == 0, r.output
        assert "waiting for position" in r.output.replace("\n", " ") or "position (estimator" in \
            r.output, r.output
        assert "nothing (ready)" in r.output  # v0
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
        assert r.exit_code == 4, r.output
        assert "vehicle 'v1': no usable position" in r.output and "ready_timeout" in r.output
        assert not any(v.armed for v in f.vehicles.values())
        assert "arm requested" not in [t for _, t in f.vehicles["v1"].log]
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    assert doc["outcome"] == "aborted"


def test_a_position_that_is_not_a_number_is_a_lost_vehicle(tmp_path):
    starts, ports, mission = setup(tmp_path, 2)
    with fleet(starts, ports, ready_delay=0.5) as f:
        def corrupt():
            _when(lambda: all(v.mode == "OFFBOARD" and abs(v.v[1]) > 0.05
                              for v in f.vehicles.values()))
            f.vehicles["v0"].corrupt = True

        helper = Helper(corrupt)
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
        helper.check()
        assert r.exit_code == 4, r.output
        assert "vehicle 'v0' lost (its local position is not a number" in r.output
        time.sleep(0.3)
        assert f.vehicles["v1"].mode == "LOITER"


def test_px4_resting_off_zero_flies_frost_lab_to_its_final_poses(tmp_path):
    """frost_lab, planned and smoothed, on two PX4-flavoured vehicles whose local z reads
    -0.42 m at rest (and -0.2 m): the world's z = 0 is put at the ground under each, and every
    true final pose is the plan's within 0.1 m; tracking stays within 0.3 m."""
    frost = ROOT / "missions" / "frost_lab.yaml"
    traj_dir = tmp_path / "traj"
    r = runner.invoke(app, ["plan", str(frost), "-o", str(tmp_path / "plan")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["smooth", str(tmp_path / "plan"), "-o", str(traj_dir), "--mission",
                            str(frost)])
    assert r.exit_code == 0, r.output
    traj = read_trajectories(traj_dir)
    starts = {n: tuple(float(x) for x in a["pos"][0]) for n, a in traj.agents.items()}
    ports = dict(zip(starts, free_udp_ports(2), strict=True))
    mission = make_mission(tmp_path / "m.yaml", starts, ports)
    # neo2 as a PX4 without GNSS booted in Hold: its heartbeat stays UNINIT, so it is ready by
    # its ESTIMATOR_STATUS flags, which carry const_pos_mode at rest as PX4's do
    per = {"neo2": {"rest_z": -0.2, "standby": False}}
    with fleet(starts, ports, per, autopilot="px4", ready_delay=2.0) as f:
        r = runner.invoke(app, ["fly", str(traj_dir), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
        assert r.exit_code == 0, r.output
        for name, v in f.vehicles.items():
            x, y, z, yaw = v.at_mode["LAND"]
            world = np.array([y, x, -(z - v.rest_z)])  # NED, ground at local rest_z -> world
            want = traj.agents[name]["pos"][-1]
            assert np.linalg.norm(world - want) < 0.1, (name, world, want)
    doc = check_completed(tmp_path, 2)
    by = {v["name"]: v for v in doc["vehicles"]}
    assert abs(by["neo1"]["frame"]["ground_offset"] + 0.42) < 0.01
    assert abs(by["neo2"]["frame"]["ground_offset"] + 0.2) < 0.01
    for v in doc["vehicles"]:
        assert v["max_error"] < 0.3, v
        assert "Preflight Fail: heading estimate not stable" in v["statustexts"]


def test_a_start_that_cannot_be_reached_is_a_clear_error(tmp_path):
    """A vehicle booted 4 m from its start whose PX4 allows 0.05 m/s: the transit gives up
    after the planned time + fly.start_timeout, naming the vehicle, its distance and the time."""
    from covplan.fly.sim import SimSpawn

    starts, ports, mission = setup(tmp_path, 1, start_timeout=2.0)
    slow = SimOptions(ready_delay=0.5, params=(("MPC_XY_VEL_MAX", 0.05),))
    x, y, _ = starts["v0"]
    f = SimFleet([SimSpawn("v0", 1, f"127.0.0.1:{ports['v0']}", (y + 4.0, x, 0.0))], slow).start()
    try:
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                str(tmp_path / "flight")])
    finally:
        f.stop()
    assert r.exit_code == 4, r.output
    out = " ".join(r.output.split())
    assert "vehicle 'v0': did not reach its start:" in out and "m away" in out, out
    assert "fly.start_timeout 2 s" in out


def test_dry_run_reports_a_trajectory_faster_than_the_vehicle(tmp_path):
    starts, ports, mission = setup(tmp_path, 2)
    per = {"v1": {"params": (("MPC_XY_VEL_MAX", 0.1), ("MC_YAWRATE_MAX", 5.0))}}
    with fleet(starts, ports, per) as f:
        r = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "--dry-run"],
                          env={"COLUMNS": "250"})
        assert r.exit_code == 0, r.output
        out = " ".join(r.output.split())
        assert "vehicle 'v1': the trajectory asks more than its position controller allows" in out
        assert "> MPC_XY_VEL_MAX 0.1" in out and "> MC_YAWRATE_MAX 5 deg/s" in out
        assert "vehicle 'v0': the trajectory asks" not in out
        assert not any(v.armed for v in f.vehicles.values())


def test_vehicle_frames_and_limits():
    """The pure helpers: a mocap origin wins, geo rotates and aligns the ground (warning on a
    disagreement), otherwise the ground under the vehicle is z = 0; limits in SI."""
    from covplan.fly.fly import limit_violations, vehicle_frame
    from covplan.io.geo import Geo, world_to_lla
    from covplan.mission import Vehicle

    rest = np.array([1.0, 2.0, -0.42])
    fc = vehicle_frame("a", rest, Vehicle("x", (5.0, 0.0, 1.0)), None, None, False, 0.5)
    assert fc.source == "origin" and fc.frame.origin == (5.0, 0.0, 1.0)
    fc = vehicle_frame("a", rest, None, None, None, False, 0.5)
    assert fc.source == "ground" and fc.frame.to_world(np.array([2.0, 1.0, 0.42]))[2] == 0.0
    assert vehicle_frame("a", rest, Vehicle("x", ground="none"), None, None, False,
                         0.5).ground_offset == 0.0
    geo = Geo(47.0, 8.0, 400.0, 0.0)  # +x north
    lla = world_to_lla(np.array([[10.0, 0.0, 3.0]]), geo)[0]  # EKF origin 3 m above the ground
    fc = vehicle_frame("a", np.array([0.0, 0.0, 0.0]), None, geo, tuple(lla), False, 0.5)
    assert fc.source == "geo" and abs(fc.ground_offset + 3.0) < 1e-6 and "a" in fc.warning
    w = fc.frame.to_world(np.array([0.0, 1.0, 0.0]))  # 1 m north of the origin: world +x
    assert np.allclose(w, [11.0, 0.0, 0.0], atol=1e-6)
    fc = vehicle_frame("a", np.array([0.0, 0.0, 3.0]), None, geo, tuple(lla), False, 0.5)
    assert not fc.warning and abs(fc.ground_offset) < 1e-6
    demands = {"speed_xy": 2.0, "speed_up": 0.5, "speed_down": 0.5, "accel_xy": 12.0,
               "accel_z": 1.0, "yaw_rate": 0.1}
    v = limit_violations("px4", {"MPC_XY_VEL_MAX": 1.5, "MPC_TILTMAX_AIR": 45.0}, demands)
    assert len(v) == 2 and v[0].startswith("horizontal speed 2.00 m/s > MPC_XY_VEL_MAX 1.5")
    assert "9.81 m/s^2" in v[1]
    v = limit_violations("ardupilot", {"WPNAV_SPEED": 150.0, "WPNAV_SPEED_UP": 100.0}, demands)
    assert v == ["horizontal speed 2.00 m/s > WPNAV_SPEED 150"]


def test_the_latest_text_with_its_age_and_a_moot_refusal_cleared():
    """The live table's "autopilot says": the latest text with its age, control characters
    escaped; none once a retry was accepted, until the autopilot says something new."""
    from types import SimpleNamespace

    from covplan.fly.state import VehicleRun

    link = SimpleNamespace(statustexts=["PreArm: AHRS: waiting for home"])
    run = VehicleRun("v0", link, None, {})  # type: ignore[arg-type]
    run.note_texts()
    run.text_times[0] -= 7.0  # heard 7 s ago
    assert run.last_text(with_age=True) == "PreArm: AHRS: waiting for home (7 s ago)"
    run.resolve_texts()  # the arming was accepted
    assert run.last_text(with_age=True) == ""
    link.statustexts.append("EKF3 IMU0 is using GPS\x1b[2J")
    run.note_texts()
    assert run.last_text(with_age=True) == "EKF3 IMU0 is using GPS\\x1b[2J (0 s ago)"
