"""What each autopilot keeps of a mission item (covplan.io.mavitems.kept, read from PX4's and
ArduPilot's source), and the built-in fleet's flavours over real UDP: they store and return
items as the real autopilots do, and the PX4 flavour starts a mission as PX4's commander and
navigator do. Every test picks free ports and stops every fleet it starts."""

from __future__ import annotations

import math
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from covplan.cli.sim import free_udp_ports
from covplan.fly import _mavlink as mv
from covplan.fly.mission_protocol import MissionClient, ProtocolOptions, compare
from covplan.fly.sim import SimFleet, SimOptions, SimSpawn
from covplan.io import mavitems as mi
from covplan.io.mavitems import MavItem, kept

MAV = mv.MAV
LAT, LON = 47.397743, 8.545594
FENCE = [MavItem(mi.NAV_FENCE_POLYGON_VERTEX_INCLUSION, mi.FRAME_GLOBAL, (4.0, 0.0, 0.0, 0.0),
                 LAT + dy, LON + dx, 0.0) for dy, dx in ((0, 0), (1e-4, 0), (1e-4, 1e-4), (0, 1e-4))]


def wp(z: float, hold: float = 0.0, yaw: float = 90.0) -> MavItem:
    return MavItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL_RELATIVE_ALT, (hold, 0.3, 0.0, yaw),
                   LAT, LON, z)


# ---------------------------------------------------------------------- kept, by hand from source
def test_px4_keeps_no_autocontinue_for_a_fence_vertex():
    """mission_fence_point_s has no autocontinue (mavlink_mission.cpp:1188-1212): it reads
    back 0, in MAV_FRAME_GLOBAL, with the vertex count in param1 and nothing else."""
    k = kept(FENCE[0], "px4", mi.MISSION_TYPE_FENCE)
    assert k.autocontinue is False and k.frame == mi.FRAME_GLOBAL
    assert k.params == (4.0, 0.0, 0.0, 0.0) and (k.x, k.y) == (FENCE[0].x, FENCE[0].y)
    # the mission items themselves keep it, and a waypoint its hold, radius and heading
    w = kept(wp(0.811, 5.0, 274.434), "px4")
    assert w.autocontinue is True and w.z == pytest.approx(0.811, abs=1e-7)
    assert w.params[:3] == (5.0, pytest.approx(0.3), 0.0)
    assert w.params[3] == pytest.approx(274.434, abs=1e-4)
    # a heading is kept as radians in [0, 2 pi): -90 reads back as 270
    assert kept(wp(1.0, yaw=-90.0), "px4").params[3] == pytest.approx(270.0, abs=1e-4)


def test_ardupilot_returns_frame_0_and_whole_centimetres():
    """mission_cmd_to_mavlink_int starts from {seq, command, autocontinue 1}: an item without
    a position reads back in frame 0 with x = y = 0; a position's altitude is int32 cm."""
    speed = MavItem(mi.DO_CHANGE_SPEED, mi.FRAME_MISSION, (1.0, 0.43, -1.0, 0.0))
    yaw = MavItem(mi.CONDITION_YAW, mi.FRAME_MISSION, (329.736, 0.0, 0.0, 0.0))
    mount = MavItem(mi.DO_MOUNT_CONTROL, mi.FRAME_MISSION, (-30.0, 0.0, 0.0, 0.0), 0, 0, 2.0)
    for it in (speed, yaw, mount):
        k = kept(it, "ardupilot")
        assert k.frame == 0 and (k.x, k.y) == (0.0, 0.0) and k.autocontinue is True
        assert mi.differences(it, k) == [f"frame 0 != {mi.FRAME_MISSION}"]  # the issue's
    assert kept(mount, "ardupilot").z == 2.0  # MAV_MOUNT_MODE_MAVLINK_TARGETING, always
    w = kept(wp(0.811, 2.7), "ardupilot")
    assert w.z == pytest.approx(0.81, abs=1e-7)  # 81.1 cm truncated to 81
    assert w.params == (2.0, 0.0, 0.0, 0.0)  # Copter keeps the delay (uint16 s) only
    assert kept(wp(0.29), "ardupilot").z == pytest.approx(0.29, abs=1e-7)
    land = MavItem(mi.NAV_LAND, mi.FRAME_GLOBAL_RELATIVE_ALT, (0.0, 0.0, 0.0, 274.0), LAT, LON)
    assert kept(land, "ardupilot").params == (0.0, 0.0, 0.0, 1.0)
    rtl = kept(MavItem(mi.NAV_RETURN_TO_LAUNCH, mi.FRAME_MISSION, (0.0,) * 4), "ardupilot")
    assert rtl.frame == 0 and rtl.params == (0.0,) * 4
    f = kept(FENCE[1], "ardupilot", mi.MISSION_TYPE_FENCE)
    assert f.autocontinue is False and f.frame == 0 and f.params == (4.0, 0.0, 0.0, 0.0)


@settings(max_examples=60, deadline=None)
@given(z=st.floats(-500.0, 5000.0, allow_nan=False), ap=st.sampled_from(["px4", "ardupilot"]))
def test_kept_is_what_it_keeps(z, ap):
    """PX4's keeping is idempotent (a read-back uploaded again reads back the same); an
    ArduPilot altitude is up to 1 cm nearer zero than the one sent, and so is a read-back
    uploaded again (``alt * 0.01f`` then ``z * 100.0f`` can land just under a whole cm)."""
    once = kept(wp(z, 3.0), ap)
    twice = kept(once, ap)
    if ap == "px4":
        assert twice == once
    else:
        # z goes back as MISSION_ITEM_INT's float32: one float32 step (4.9e-4 m at 4 km) on top
        tol = 1e-4 + float(np.spacing(np.float32(abs(z))))
        assert abs(once.z) <= abs(z) + tol and abs(z - once.z) < 0.01 + tol
        assert twice.params == once.params and abs(twice.z - once.z) < 0.01 + tol


# ---------------------------------------------------------------------- the flavours over UDP
@contextmanager
def one_vehicle(autopilot: str):
    from covplan.fly.fly import VehicleLink
    from covplan.fly.sim_mission import SimMissionOptions, attach

    port = free_udp_ports(1)[0]
    f = SimFleet([SimSpawn("v", 1, f"127.0.0.1:{port}", lla=(LAT, LON, 488.0))],
                 SimOptions(autopilot=autopilot, ready_delay=0.1))
    attach(f, SimMissionOptions())
    f.start()
    link = VehicleLink("v", f"udpin:127.0.0.1:{port}", 255)
    stop = threading.Event()

    def gcs() -> None:  # PX4 sends STATUSTEXT only to a link with a GCS heartbeat
        while not stop.wait(0.3):
            link.gcs_heartbeat()

    beat = threading.Thread(target=gcs, daemon=True)
    try:
        link.wait_heartbeat(5.0)
        link.gcs_heartbeat()
        beat.start()
        v = f.vehicles["v"]
        end = time.monotonic() + 5.0
        while not v.ready and time.monotonic() < end:
            time.sleep(0.02)
        yield v, link
    finally:
        stop.set()
        if beat.is_alive():
            beat.join()
        link.close()
        f.stop()


MISSION = [MavItem(mi.DO_CHANGE_SPEED, mi.FRAME_MISSION, (1.0, 0.43, -1.0, 0.0)),
           MavItem(mi.NAV_TAKEOFF, mi.FRAME_GLOBAL_RELATIVE_ALT, (0.0, 0.0, 0.0, 0.0),
                   LAT, LON, 1.0),
           wp(0.811, 1.0)]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_read_back_is_what_the_autopilot_keeps(autopilot):
    """Upload a mission and a fence to the flavour, download both: the read-back differs
    from what was sent exactly where the real autopilot's does (PX4: fence autocontinue;
    ArduPilot: frame 0 of DO items, altitudes in cm, fence autocontinue), and compare()
    with that autopilot's keeping finds nothing."""
    home = [MavItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL, (0.0,) * 4, LAT, LON, 488.0)]
    items = (home if autopilot == "ardupilot" else []) + MISSION
    with one_vehicle(autopilot) as (v, link):
        c = MissionClient(link, 255, ProtocolOptions(timeout=0.5, retries=4))
        c.upload(items, mi.MISSION_TYPE_MISSION)
        c.upload(FENCE, mi.MISSION_TYPE_FENCE)
        got = c.download(mi.MISSION_TYPE_MISSION)
        fence = c.download(mi.MISSION_TYPE_FENCE)
    ap = autopilot == "ardupilot"
    assert compare(items, got, ap, autopilot, mi.MISSION_TYPE_MISSION) == []
    assert compare(FENCE, fence, False, autopilot, mi.MISSION_TYPE_FENCE) == []
    assert all(not f.autocontinue for f in fence)
    # what the upload reported, item by item, without the autopilot's keeping
    naive = [d for a, b in zip(FENCE, fence, strict=True) for d in mi.differences(a, b)]
    assert naive == ["autocontinue False != True"] * 4
    if ap:
        assert got[1].frame == 0 and mi.differences(items[1], got[1]) == ["frame 0 != 2"]
        assert got[3].z == pytest.approx(0.81, abs=1e-7)
    else:
        assert [mi.differences(a, b) for a, b in zip(items, got, strict=True)] == [[]] * 3


def mode_params(name: str) -> tuple[float, ...]:
    return mv.mode_command_params("px4", name)


def test_px4_flavour_starts_a_mission_as_px4_does():
    """No mission: MISSION is taken while disarmed (UserModeIntention.cpp:54-55), arming in
    it is refused TEMPORARILY_REJECTED with commander's text (Commander.cpp:647-652), and
    MISSION_START is DENIED (Commander.cpp:1176-1199). With a mission: arming in MISSION
    starts it ("Executing Mission", navigator/mission_base.cpp:442) and the vehicle climbs."""
    with one_vehicle("px4") as (v, link):
        assert link.command(MAV.MAV_CMD_DO_SET_MODE, mode_params("MISSION"), 2.0) == \
            MAV.MAV_RESULT_ACCEPTED
        assert v.mode == "MISSION"
        assert link.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), 2.0) == \
            MAV.MAV_RESULT_TEMPORARILY_REJECTED
        assert link.command(mi.MISSION_START, (0.0, 0.0), 2.0) == MAV.MAV_RESULT_DENIED
        time.sleep(0.3)
        texts = " | ".join(link.statustexts)
        # (a STATUSTEXT carries 50 characters: the sim's one message holds the first 50)
        assert "Arming denied: Resolve system health failures first"[:50] in texts
        assert "Mission start denied! No valid mission" in texts
        assert "Auto Mission" not in texts  # no such text in PX4's source
        assert not v.armed
        MissionClient(link, 255).upload(MISSION, mi.MISSION_TYPE_MISSION)
        for _ in range(6):  # the flavour's preflight refusals of a first arming, as PX4's
            res = link.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), 2.0)
            if res != MAV.MAV_RESULT_TEMPORARILY_REJECTED:
                break
            time.sleep(0.3)
        assert res == MAV.MAV_RESULT_ACCEPTED
        end = time.monotonic() + 5.0
        while -v.local[2] < 0.5 and time.monotonic() < end:
            time.sleep(0.05)
        assert v.armed and -v.local[2] >= 0.5, v.local  # climbing to its takeoff altitude
        assert "Executing Mission" in " | ".join(link.statustexts)


def test_px4_flavour_rejects_an_unexpected_request_as_px4_does():
    """A download's MISSION_REQUEST_INT for an item out of sequence (or beyond the count) ends
    the transfer with MISSION_ACK ERROR and "WPM: REJ. CMD: Req. WP was unexpected"
    (mavlink_mission.cpp:826-871); the same request with no download going on is ignored
    silently (:873-877)."""
    with one_vehicle("px4") as (v, link):
        c = MissionClient(link, 255, ProtocolOptions(timeout=0.5, retries=2))
        c.upload(MISSION, mi.MISSION_TYPE_MISSION)
        acks = []
        link.listeners.append(lambda m: acks.append(int(m.type))
                              if m.get_type() == "MISSION_ACK" else None)
        link.send(link.conn.mav.mission_request_int_send, 1, 1, 1, 0)  # idle: ignored
        time.sleep(0.3)
        assert acks == [] and not any("unexpected" in t for t in link.statustexts)
        link.send(link.conn.mav.mission_request_list_send, 1, 1, 0)
        time.sleep(0.2)
        link.send(link.conn.mav.mission_request_int_send, 1, 1, 2, 0)  # seq 0 expected
        end = time.monotonic() + 2.0
        while not acks and time.monotonic() < end:
            time.sleep(0.02)
        assert acks == [MAV.MAV_MISSION_ERROR]
        assert any("WPM: REJ. CMD: Req. WP was unexpected" in t for t in link.statustexts)
        assert len(c.download(mi.MISSION_TYPE_MISSION)) == 3  # and the next download works


def test_ardupilot_flavour_refuses_a_nan_param_as_ardupilot_does():
    """AP_Mission::sanity_check_params: NaN only in param4 of a nav item (INVALID_PARAMn)."""
    from covplan.fly.mission_protocol import MissionError

    home = MavItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL, (0.0,) * 4, LAT, LON, 488.0)
    ok = MavItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL_RELATIVE_ALT, (0.0, 0.0, 0.0, math.nan),
                 LAT, LON, 1.0)
    bad = MavItem(mi.DO_GIMBAL_MANAGER_PITCHYAW, mi.FRAME_MISSION,
                  (0.0, 0.0, math.nan, math.nan))
    with one_vehicle("ardupilot") as (v, link):
        c = MissionClient(link, 255, ProtocolOptions(timeout=0.5, retries=2))
        c.upload([home, ok])
        with pytest.raises(MissionError, match="MAV_MISSION_INVALID_PARAM3"):
            c.upload([home, ok, bad])


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_held_waypoint_is_reported_reached_as_each_autopilot_does(autopilot):
    """Both autopilots report MISSION_ITEM_REACHED once the hold (param1) is over, with the next
    item made current at once: PX4's "reached" includes the time inside
    (navigator/mission_block.cpp:418-427, :505) and only then sets seq_reached and advances
    (mission_base.cpp:336-346); ArduPilot Copter's verify_nav_wp waits out the delay
    (ArduCopter/mode_auto.cpp:2230-2254). The hold is the ``hold`` s before the report."""
    home = [MavItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL, (0.0,) * 4, LAT, LON, 488.0)]
    hold = 2.0
    items = (home if autopilot == "ardupilot" else []) + [
        MavItem(mi.NAV_TAKEOFF, mi.FRAME_GLOBAL_RELATIVE_ALT, (0.0,) * 4, LAT, LON, 0.5),
        wp(0.5, hold, 0.0), wp(0.6, 0.0, 0.0)]
    held = len(items) - 2
    with one_vehicle(autopilot) as (v, link):
        c = MissionClient(link, 255, ProtocolOptions(timeout=0.5, retries=4))
        c.upload(items)
        current_at: dict[int, float] = {}
        link.listeners.append(lambda m: current_at.setdefault(int(m.seq), time.monotonic())
                              if m.get_type() == "MISSION_CURRENT" else None)
        px4 = autopilot == "px4"
        if not px4:
            # ArduCopter streams MISSION_CURRENT only when asked (as fly --auto asks)
            assert link.request_interval(MAV.MAVLINK_MSG_ID_MISSION_CURRENT, 20.0, 2.0) == \
                MAV.MAV_RESULT_ACCEPTED
            link.command(MAV.MAV_CMD_DO_SET_MODE, mv.mode_command_params(autopilot, "GUIDED"), 2)
        else:
            link.command(MAV.MAV_CMD_DO_SET_MODE, mode_params("MISSION"), 2.0)
        for _ in range(8):
            if link.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), 2.0) == \
                    MAV.MAV_RESULT_ACCEPTED:
                break
            time.sleep(0.3)
        if not px4:
            link.command(MAV.MAV_CMD_DO_SET_MODE, mv.mode_command_params(autopilot, "AUTO"), 2)
            assert link.command(mi.MISSION_START, (0.0, 0.0), 2.0) == MAV.MAV_RESULT_ACCEPTED
        end = time.monotonic() + 20.0
        while held + 1 not in current_at and time.monotonic() < end:
            time.sleep(0.05)
    reached = c.reached_at.get(held)
    assert reached is not None and held in current_at and held + 1 in current_at, \
        (c.reached_at, current_at)
    assert abs(current_at[held + 1] - reached) < 0.5, (current_at, reached)
    # the report comes a hold after the item became current (and the vehicle was there: the
    # waypoint is 0 m from the takeoff's point)
    assert reached - current_at[held] >= hold - 0.1, (current_at, reached)
