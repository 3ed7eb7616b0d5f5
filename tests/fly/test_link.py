"""The vehicle link admits one vehicle: rogue peers over real UDP on loopback.

Every peer here is a plain UDP socket on a free port speaking MAVLink through pymavlink's
encoder; every link and socket is closed at the end of its test.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from covplan.cli.sim import free_udp_ports
from covplan.fly import _mavlink as mv
from covplan.fly.link import SetpointGuard, VehicleLink
from covplan.fly.options import FlightError

MAV = mv.MAV


class Peer:
    """A UDP socket on a free loopback port that sends MAVLink as (sysid, compid) to target."""

    def __init__(self, target: int, sysid: int = 1, compid: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.target = ("127.0.0.1", target)
        self.mav = MAV.MAVLink(self, srcSystem=sysid, srcComponent=compid)

    def write(self, buf: bytes) -> None:  # the encoder's file
        self.sock.sendto(buf, self.target)

    def raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.target)

    def heartbeat(self, autopilot: int = MAV.MAV_AUTOPILOT_PX4,
                  vtype: int = MAV.MAV_TYPE_QUADROTOR, custom_mode: int = 0,
                  base_mode: int = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) -> None:
        self.mav.heartbeat_send(vtype, autopilot, base_mode, custom_mode, MAV.MAV_STATE_STANDBY)

    def position(self, x: float) -> None:
        self.mav.local_position_ned_send(0, x, 0.0, 0.0, 0.0, 0.0, 0.0)

    def received(self, wait: float = 0.3) -> list:
        """The MAVLink messages sent to this socket within wait s."""
        parser = MAV.MAVLink(None)
        out, end = [], time.monotonic() + wait
        while time.monotonic() < end:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            out += parser.parse_buffer(data) or []
        return [m for m in out if m.get_type() != "BAD_DATA"]

    def close(self) -> None:
        self.sock.close()


@contextmanager
def link_and_peers(*peers: tuple[int, int]) -> Iterator[tuple[VehicleLink, list[Peer], int]]:
    port = free_udp_ports(1)[0]
    link = VehicleLink("v0", f"udpin:127.0.0.1:{port}", 255, 190)
    made = [Peer(port, s, c) for s, c in peers]
    try:
        yield link, made, port
    finally:
        link.close()
        for p in made:
            p.close()


def _until(cond, timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def test_a_junk_byte_never_eats_the_next_datagram():
    """A stream of single 0xFD bytes between the vehicle's datagrams: every position arrives
    (pymavlink's own udpin, one byte stream across datagrams, loses most of them)."""
    with link_and_peers((1, 1), (1, 1)) as (link, (vehicle, rogue), port):
        got: list[float] = []
        link.listeners.append(lambda m: got.append(m.x) if m.get_type() ==
                              "LOCAL_POSITION_NED" else None)
        vehicle.heartbeat()
        assert _until(lambda: link.pin is not None)
        for k in range(40):
            rogue.raw(b"\xfd")
            vehicle.position(float(k))
            time.sleep(0.003)
        assert _until(lambda: len(got) == 40), len(got)
        assert got == [float(k) for k in range(40)]
        assert link.others == {}  # a lone magic byte is no message, of anybody
    # the same datagrams into pymavlink's parser as one stream lose positions
    parser = MAV.MAVLink(None)
    parser.robust_parsing = True  # as mavutil sets it
    enc = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    stream = bytearray()
    for k in range(40):
        stream += b"\xfd" + MAV.MAVLink_local_position_ned_message(0, k, 0, 0, 0, 0, 0).pack(enc)
    lost = [m for m in parser.parse_buffer(bytes(stream)) or []
            if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(lost) < 30


def test_the_link_is_pinned_to_its_first_autopilot():
    """A companion computer's heartbeat (same sysid, compid 191, ONBOARD_CONTROLLER, claiming
    ArduPilot) and a GCS's never pin nor change the autopilot; a rogue autopilot heartbeat
    with the vehicle's system id from another address is ignored, counted, and an error at
    wait_heartbeat naming both; positions from it never become the vehicle's."""
    with link_and_peers((1, 191), (1, 1), (1, 1), (9, 1)) as (link, peers, port):
        companion, vehicle, rogue, other = peers
        companion.heartbeat(MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, MAV.MAV_TYPE_ONBOARD_CONTROLLER)
        companion.heartbeat(MAV.MAV_AUTOPILOT_INVALID, MAV.MAV_TYPE_GCS)
        time.sleep(0.2)
        assert link.pin is None and link.last_hb < 0
        vehicle.heartbeat(custom_mode=mv.px4_custom_mode("POSCTL"))
        link.wait_heartbeat(3.0)
        assert link.autopilot == "px4" and link.mode == "POSCTL"
        assert link.pin.addr == vehicle.sock.getsockname() and link.pin.compid == 1
        vehicle.position(0.5)
        assert _until(lambda: link.pos_ned is not None)
        companion.heartbeat(MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, MAV.MAV_TYPE_ONBOARD_CONTROLLER,
                            custom_mode=1)
        # the same vehicle claiming ArduPilot: not the pinned (autopilot, type)
        vehicle.heartbeat(MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode=5)
        time.sleep(0.1)
        assert link.rival is not None
        link.rival = None  # the vehicle itself; now a rogue at another address
        rogue.heartbeat(custom_mode=mv.px4_custom_mode("LOITER"),
                        base_mode=MAV.MAV_MODE_FLAG_SAFETY_ARMED)
        for _ in range(5):
            rogue.position(30.0)
            other.position(30.0)
        other.heartbeat()
        time.sleep(0.3)
        assert link.autopilot == "px4" and link.mode == "POSCTL" and not link.armed
        assert link.pos_ned[0] == pytest.approx(0.5)
        assert link.ignored >= 13
        with pytest.raises(FlightError) as err:
            link.wait_heartbeat(0.0)
        msg = str(err.value)
        assert "\n" not in msg and "two autopilots" in msg
        assert f"{vehicle.sock.getsockname()[1]}" in msg and f"{rogue.sock.getsockname()[1]}" in msg


def test_a_rogue_before_the_vehicle_is_an_error_once_the_vehicle_is_heard():
    with link_and_peers((7, 1), (1, 1)) as (link, (rogue, vehicle), port):
        rogue.heartbeat()
        assert _until(lambda: link.pin is not None)
        vehicle.heartbeat()
        assert _until(lambda: link.rival is not None)
        with pytest.raises(FlightError, match="two autopilots.*sysid 7.*sysid 1"):
            link.wait_heartbeat(1.0)


def test_two_links_with_one_system_id_are_refused():
    with link_and_peers((3, 1)) as (a, (va,), _), link_and_peers((3, 1)) as (b, (vb,), _):
        va.heartbeat()
        a.wait_heartbeat(3.0)
        vb.heartbeat()
        with pytest.raises(FlightError, match="same system id 3") as err:
            b.wait_heartbeat(3.0)
        assert "\n" not in str(err.value)


def test_setpoints_and_commands_go_to_the_pinned_address_only():
    """An eavesdropper that sends to the port (before and after the vehicle) hears nothing."""
    with link_and_peers((1, 1), (5, 1)) as (link, (vehicle, spy), port):
        spy.heartbeat(MAV.MAV_AUTOPILOT_INVALID, MAV.MAV_TYPE_GCS)
        link.gcs_heartbeat()  # nobody pinned: sent to nobody
        assert spy.received(0.2) == []
        vehicle.heartbeat()
        link.wait_heartbeat(3.0)
        spy.raw(b"hello")
        time.sleep(0.05)
        for _ in range(5):
            link.setpoint(np.zeros(3), np.zeros(3), 0.0)
            link.command_nowait(MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
        got = vehicle.received()
        assert sum(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in got) == 5
        assert sum(m.get_type() == "COMMAND_LONG" for m in got) == 5
        assert spy.received(0.1) == []


def test_the_port_is_bound_exclusively():
    """A second link, or any socket (even with SO_REUSEADDR), on the port is refused; and a
    link on a port another socket holds says so in one line."""
    port = free_udp_ports(1)[0]
    link = VehicleLink("v0", f"udpin:127.0.0.1:{port}", 255, 190)
    try:
        with pytest.raises(FlightError) as err:
            VehicleLink("v1", f"udpin:127.0.0.1:{port}", 255, 190)
        assert "in use" in str(err.value) and "\n" not in str(err.value)
        for host in ("127.0.0.1", "0.0.0.0"):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                with pytest.raises(OSError):
                    s.bind((host, port))
            finally:
                s.close()
    finally:
        link.close()
    # free again once closed
    VehicleLink("v2", f"udpin:127.0.0.1:{port}", 255, 190).close()


def test_setpoints_not_finite_or_outside_the_bounds_are_never_sent():
    from covplan.io.geo import LocalFrame
    from covplan.mission import Bounds

    with link_and_peers((1, 1)) as (link, (vehicle,), port):
        vehicle.heartbeat()
        link.wait_heartbeat(3.0)
        frame = LocalFrame(origin=(1.0, 0.0, 0.0), yaw=0.0)
        link.set_bounds(Bounds((0.0, 0.0, 0.3), (2.0, 2.0, 2.0)), lambda: frame)
        z = np.zeros(3)
        link.setpoint(np.array([1.0, 0.5, -1.0]), z, 0.3)  # world (1.5, 1, 1): inside
        link.setpoint(np.array([1.0, 0.5, 0.0]), z, 0.3)  # on the ground below the box
        link.setpoint(np.array([1.0, 0.5, -1.0]), z, float("nan"))  # NaN yaw
        link.setpoint(np.array([1.0, 0.5, -1.0]), np.array([0, np.inf, 0]), 0.3)
        link.setpoint(np.array([1.0, 0.5, -1.0]), z, 0.3, a_ned=np.array([0, 0, np.nan]))
        link.setpoint(np.array([1.0, 0.5, -1.0]), z, 0.3, yaw_rate_ned=np.nan)
        link.setpoint(np.array([1.0, 1.5, -1.0]), z, 0.3)  # world x 2.5: outside
        link.setpoint(np.array([1.0, 0.5, 0.5]), z, 0.3)  # 0.5 m under the ground
        link.setpoint(np.array([1.0, 0.5, -2.5]), z, 0.3)  # above the box
        got = [m for m in vehicle.received() if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert [(m.x, m.y, m.z) for m in got] == [(1.0, 0.5, -1.0), (1.0, 0.5, 0.0)]
        assert all(np.isfinite([m.yaw, m.vx, m.vy, m.vz, m.afz, m.yaw_rate]).all() for m in got)
        assert sum(n for k, n in link.refused.items() if "finite" in k) == 4
        assert sum(n for k, n in link.refused.items() if "outside planner.bounds" in k) == 3


def test_telemetry_that_is_not_a_number_is_not_stored():
    """A NaN yaw or a NaN gimbal quaternion leaves the last measured value (no +90 deg pitch
    from a clamped NaN); a finite one after it is stored."""
    with link_and_peers((1, 1)) as (link, (vehicle,), port):
        vehicle.heartbeat()
        link.wait_heartbeat(3.0)
        vehicle.mav.attitude_send(0, 0.0, 0.0, 0.7, 0.0, 0.0, 0.0)
        assert _until(lambda: link.yaw_ned == pytest.approx(0.7))
        nan = float("nan")
        vehicle.mav.attitude_send(0, 0.0, 0.0, nan, 0.0, 0.0, 0.0)
        vehicle.mav.gimbal_device_attitude_status_send(1, 1, 0, 0, [nan, nan, nan, nan],
                                                       0, 0, 0, 0)
        assert _until(lambda: sum(link.nonfinite.values()) == 2)
        assert link.yaw_ned == pytest.approx(0.7) and np.isnan(link.gimbal_pitch)
        assert MAV.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS not in link.seen
        q = [math.cos(-0.2), 0.0, math.sin(-0.2), 0.0]  # pitch -0.4 rad
        vehicle.mav.gimbal_device_attitude_status_send(1, 1, 0, 0, q, 0, 0, 0, 0)
        assert _until(lambda: np.isfinite(link.gimbal_pitch))
        assert link.gimbal_pitch == pytest.approx(-0.4, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(st.floats(-3.0, 3.0), st.tuples(*[st.floats(-5.0, 5.0)] * 3),
       st.tuples(*[st.floats(0.0, 1.0)] * 3))
def test_outside_agrees_with_the_world_box(yaw, origin, frac):
    """A point inside planner.bounds in the world, seen from any vehicle frame, is inside;
    the same point pushed 1 cm past a face is outside."""
    from covplan.fly.frames import enu_to_ned
    from covplan.io.geo import LocalFrame
    from covplan.mission import Bounds

    lo, hi = np.array([-2.0, -1.0, 0.5]), np.array([3.0, 2.0, 4.0])
    frame = LocalFrame(origin=origin, yaw=yaw)
    link = SetpointGuard("v0")  # the check alone, no connection
    link.bounds, link.frame_of = Bounds(tuple(lo), tuple(hi)), lambda: frame
    w = lo + np.array(frac) * (hi - lo)
    assert link.outside(enu_to_ned(frame.to_local(w))) == ""
    out = w.copy()
    out[0] = hi[0] + 0.01
    assert "outside planner.bounds" in link.outside(enu_to_ned(frame.to_local(out)))


def test_a_second_fly_on_a_port_in_use_is_refused(tmp_path):
    """`covplan fly --dry-run` on a mission whose port another process holds: one line,
    exit 2, nothing flown."""
    from test_fly import make_mission, make_traj
    from typer.testing import CliRunner

    from covplan.cli import app

    starts = make_traj(tmp_path / "traj", 1)
    port = free_udp_ports(1)[0]
    mission = make_mission(tmp_path / "mission.yaml", starts, {"v0": port})
    holder = VehicleLink("other", f"udpin:127.0.0.1:{port}", 255, 190)
    try:
        r = CliRunner().invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission),
                                     "-o", str(tmp_path / "flight"), "--dry-run"])
    finally:
        holder.close()
    assert r.exit_code == 2, r.output
    assert "in use by another process" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "flight").exists()


def test_a_vehicle_that_is_not_a_multirotor_is_refused_before_arming(tmp_path):
    """The built-in fleet with a fixed wing (HEARTBEAT.type 1) beside a quadrotor: `fly
    --dry-run`, `fly` and `upload` each refuse it, one line naming it and its type, and
    nothing is armed or uploaded."""
    import yaml
    from test_fly import fleet, make_mission, make_traj
    from typer.testing import CliRunner

    from covplan.cli import app
    from covplan.cli.sim import attach_missions
    from covplan.io import mavitems as mi

    runner = CliRunner()
    starts = make_traj(tmp_path / "traj", 2)
    ports = dict(zip(starts, free_udp_ports(2), strict=True))
    mission = make_mission(tmp_path / "m.yaml", starts, ports)
    raw = yaml.safe_load(mission.read_text())
    raw["geo"] = {"lat": 47.397742, "lon": 8.545594, "alt": 488.0, "heading": 0.0}
    mission.write_text(yaml.safe_dump(raw))
    r = runner.invoke(app, ["export", str(tmp_path / "traj"), "-m", str(mission), "-o",
                            str(tmp_path / "export"), "--format", "qgc", "--autopilot", "px4"])
    assert r.exit_code == 0, r.output
    line = f"vehicle 'v1' on 'udpin:127.0.0.1:{ports['v1']}' is a fixed wing (MAV_TYPE 1); " \
        "covplan flies multirotors"
    with fleet(starts, ports, {"v1": {"vehicle_type": MAV.MAV_TYPE_FIXED_WING}},
               ready_delay=0.2) as f:
        attach_missions(f, ())
        dry = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission),
                                  "--dry-run"], env={"COLUMNS": "250"})
        flown = runner.invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o",
                                    str(tmp_path / "flight")], env={"COLUMNS": "250"})
        up = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(mission)],
                           env={"COLUMNS": "250"})
        for r in (dry, flown, up):
            assert r.exit_code != 0 and line in " ".join(r.output.split()), r.output
            assert "Traceback" not in r.output and "v0' on" not in r.output
        for v in f.vehicles.values():
            assert "arm requested" not in [t for _, t in v.log] and not v.armed
        assert not f.vehicles["v1"].mission.items[mi.MISSION_TYPE_MISSION]
