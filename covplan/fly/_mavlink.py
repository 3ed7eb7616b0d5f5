"""The one place covplan imports pymavlink: connections, mode tables, message helpers.

Both ends use it: `covplan fly` (a ground station, system 255 by default) and `covplan sim`
(simulated autopilots). Mode numbers are the autopilots' own: PX4 custom_mode =
main << 16 | sub << 24; ArduPilot Copter custom_mode = its mode number.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import socket
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

MAV = mavutil.mavlink

AUTOPILOT_PX4 = MAV.MAV_AUTOPILOT_PX4  # 12
AUTOPILOT_ARDUPILOT = MAV.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
AUTOPILOT_NAMES = {AUTOPILOT_PX4: "px4", AUTOPILOT_ARDUPILOT: "ardupilot"}

PX4_MODES = {  # name: (main, sub)
    "MANUAL": (1, 0), "POSCTL": (3, 0), "TAKEOFF": (4, 2), "LOITER": (4, 3), "MISSION": (4, 4),
    "RTL": (4, 5), "LAND": (4, 6), "OFFBOARD": (6, 0),
}
ARDU_MODES = {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17}
# the safe actions of a mission (fly.on_abort / fly.on_finish) per autopilot
SAFE_MODE = {"px4": {"hold": "LOITER", "land": "LAND", "rtl": "RTL"},
             "ardupilot": {"hold": "LOITER", "land": "LAND", "rtl": "RTL"}}

RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
                4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}

# SET_POSITION_TARGET_LOCAL_NED type masks: position + velocity + yaw + yaw rate (ignore
# acceleration), and the same with acceleration feed-forward (nothing ignored). PX4 passes every
# field that is not ignored to its position controller as a feed-forward (mavlink_receiver.cpp,
# handle_message_set_position_target_local_ned); its yaw controller adds the yaw rate as one.
TYPE_MASK_PVY = 448
TYPE_MASK_PVAY = 0

# What `covplan fly` reads, by message id: asked for with MAV_CMD_SET_MESSAGE_INTERVAL after the
# first heartbeat (ArduPilot sends none of them unasked; PX4's default rates on a GCS link are
# too low, e.g. LOCAL_POSITION_NED at 1 Hz).
MSG_LOCAL_POSITION_NED = MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_ATTITUDE = MAV.MAVLINK_MSG_ID_ATTITUDE
MSG_EXTENDED_SYS_STATE = MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
MSG_HOME_POSITION = MAV.MAVLINK_MSG_ID_HOME_POSITION
MSG_GPS_GLOBAL_ORIGIN = MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
MSG_GIMBAL_DEVICE_ATTITUDE_STATUS = MAV.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS
MSG_GIMBAL_MANAGER_INFORMATION = MAV.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION
MSG_MOUNT_STATUS = MAV.MAVLINK_MSG_ID_MOUNT_STATUS
MSG_ESTIMATOR_STATUS = MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS  # PX4's EKF solution flags
MSG_EKF_STATUS_REPORT = MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT  # ArduPilot's EKF flags
MSG_BATTERY_STATUS = MAV.MAVLINK_MSG_ID_BATTERY_STATUS  # battery_remaining %, per battery
MSG_SYS_STATUS = MAV.MAVLINK_MSG_ID_SYS_STATUS  # battery_remaining % of the main battery
MSG_MISSION_CURRENT = MAV.MAVLINK_MSG_ID_MISSION_CURRENT  # the mission item being flown
MSG_GLOBAL_POSITION_INT = MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT  # the estimate's alt, mm AMSL
# the estimator flags (ESTIMATOR_STATUS_FLAGS, EKF_STATUS_FLAGS: same bits) that make a local
# position usable, and those that make it unusable
EKF_USABLE = 1 | 2 | 4 | 8 | 32  # attitude, horizontal and vertical velocity, rel. pos, height
EKF_BAD = 128 | 1024  # constant position mode; EKF uninitialised (ESTIMATOR_GPS_GLITCH on PX4)
# PX4 sets 128 (const_pos_mode) whenever the vehicle is at rest (ekf_helper.cpp: fake_pos ||
# valid_fake_pos || vehicle_at_rest): on the ground it says nothing against the estimate
EKF_BAD_PX4 = 1024  # ESTIMATOR_GPS_GLITCH
MSG_NAMES = {MSG_LOCAL_POSITION_NED: "LOCAL_POSITION_NED", MSG_ATTITUDE: "ATTITUDE",
             MSG_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE", MSG_HOME_POSITION: "HOME_POSITION",
             MSG_GPS_GLOBAL_ORIGIN: "GPS_GLOBAL_ORIGIN",
             MSG_GIMBAL_DEVICE_ATTITUDE_STATUS: "GIMBAL_DEVICE_ATTITUDE_STATUS",
             MSG_MOUNT_STATUS: "MOUNT_STATUS", MSG_ESTIMATOR_STATUS: "ESTIMATOR_STATUS",
             MSG_EKF_STATUS_REPORT: "EKF_STATUS_REPORT", MSG_BATTERY_STATUS: "BATTERY_STATUS",
             MSG_SYS_STATUS: "SYS_STATUS", MSG_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT"}
# REQUEST_DATA_STREAM groups (ArduPilot, GCS_MAVLink_Parameters.cpp): the group that carries a
# message, for vehicles that answer SET_MESSAGE_INTERVAL UNSUPPORTED or not at all.
DATA_STREAM_OF = {MSG_LOCAL_POSITION_NED: MAV.MAV_DATA_STREAM_POSITION,
                  MSG_ATTITUDE: MAV.MAV_DATA_STREAM_EXTRA1,
                  MSG_GIMBAL_DEVICE_ATTITUDE_STATUS: MAV.MAV_DATA_STREAM_EXTRA3,
                  MSG_MOUNT_STATUS: MAV.MAV_DATA_STREAM_EXTRA3,
                  MSG_BATTERY_STATUS: MAV.MAV_DATA_STREAM_EXTRA3,
                  MSG_SYS_STATUS: MAV.MAV_DATA_STREAM_EXTENDED_STATUS,
                  MSG_MISSION_CURRENT: MAV.MAV_DATA_STREAM_EXTENDED_STATUS}

# The limits of each autopilot's position control that a trajectory must respect, by name:
# (parameter, meaning, scale to SI). PX4 in offboard: MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN bound
# the velocity setpoint (PositionControl::_positionControl), MPC_TILTMAX_AIR bounds the
# horizontal acceleration (g tan(tilt)), MC_YAWRATE_MAX the yaw rate. ArduPilot: AC_WPNav's
# WPNAV_SPEED*, WPNAV_ACCEL* (cm/s, cm/s^2).
LIMIT_PARAMS = {
    "px4": {"speed_xy": ("MPC_XY_VEL_MAX", 1.0), "speed_up": ("MPC_Z_VEL_MAX_UP", 1.0),
            "speed_down": ("MPC_Z_VEL_MAX_DN", 1.0), "tilt": ("MPC_TILTMAX_AIR", 1.0),
            "yaw_rate": ("MC_YAWRATE_MAX", 1.0)},
    "ardupilot": {"speed_xy": ("WPNAV_SPEED", 0.01), "speed_up": ("WPNAV_SPEED_UP", 0.01),
                  "speed_down": ("WPNAV_SPEED_DN", 0.01), "accel_xy": ("WPNAV_ACCEL", 0.01),
                  "accel_z": ("WPNAV_ACCEL_Z", 0.01)},
}
MOUNT_PITCH_PARAMS = ("MNT1_PITCH_MIN", "MNT1_PITCH_MAX")  # deg, ArduPilot's mount


def px4_custom_mode(name: str) -> int:
    main, sub = PX4_MODES[name]
    return (main << 16) | (sub << 24)


def mode_name(autopilot: str, custom_mode: int) -> str:
    if autopilot == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        for name, (m, s) in PX4_MODES.items():
            if m == main and (s == sub or m != 4):
                return name
        return f"PX4({main},{sub})"
    for name, num in ARDU_MODES.items():
        if num == custom_mode:
            return name
    return f"MODE{custom_mode}"


def mode_command_params(autopilot: str, name: str) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE params 1-3 for a mode."""
    flag = float(MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    if autopilot == "px4":
        main, sub = PX4_MODES[name]
        return flag, float(main), float(sub)
    return flag, float(ARDU_MODES[name]), 0.0


def connect(conn: str, source_system: int, source_component: int) -> Any:
    """A pymavlink connection (udpin:, udpout:, udp:, tcp:, tcpin:, serial device)."""
    return mavutil.mavlink_connection(conn, source_system=source_system,
                                      source_component=source_component, autoreconnect=True)



# Components of a system that send heartbeats but are not its autopilot: their heartbeats never
# name or change a link's vehicle.
NOT_AUTOPILOT_TYPES = frozenset({
    MAV.MAV_TYPE_GCS, MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_TYPE_GIMBAL, MAV.MAV_TYPE_CAMERA,
    MAV.MAV_TYPE_ADSB, MAV.MAV_TYPE_ANTENNA_TRACKER, MAV.MAV_TYPE_FLARM, MAV.MAV_TYPE_SERVO,
    MAV.MAV_TYPE_ODID, MAV.MAV_TYPE_BATTERY, MAV.MAV_TYPE_CHARGING_STATION,
    MAV.MAV_TYPE_LOG, MAV.MAV_TYPE_OSD, MAV.MAV_TYPE_IMU, MAV.MAV_TYPE_GPS,
    MAV.MAV_TYPE_WINCH, MAV.MAV_TYPE_GENERIC, MAV.MAV_TYPE_PARACHUTE})


def is_autopilot_heartbeat(msg: Any) -> bool:
    """A HEARTBEAT from a vehicle's autopilot: a real autopilot type, a vehicle type, and the
    autopilot's component id (MAV_COMP_ID_AUTOPILOT1, as PX4 and ArduPilot send it)."""
    return (msg.get_type() == "HEARTBEAT" and msg.autopilot != MAV.MAV_AUTOPILOT_INVALID
            and msg.type not in NOT_AUTOPILOT_TYPES
            and msg.get_srcComponent() == MAV.MAV_COMP_ID_AUTOPILOT1)


class PortInUse(OSError):
    """The UDP port of a udpin: connection is bound by another socket."""


class UdpIn(mavutil.mavfile):
    """A ``udpin:HOST:PORT`` connection that admits one peer.

    pymavlink's own (mavutil.mavudp) sets SO_REUSEADDR, so a second process can bind the
    port and take the datagrams; it parses UDP as one byte stream, so a datagram cut short
    (one 0xFD byte) swallows the bytes of the next ones; and it sends to every address it ever
    heard from. Here the port is bound exclusively (no SO_REUSEADDR; SO_EXCLUSIVEADDRUSE
    where the platform has it), every datagram is parsed on its own (what is left of it is
    dropped with it), and what is sent goes to ``peer`` only (nothing before it is set).

    With a ``verifier`` (covplan.fly.signing.Verifier) every outgoing message is signed with
    its key and every incoming one must be signed with it (signature first, then timestamp;
    RADIO_STATUS excepted, as the autopilots do); the others are counted in ``refused``
    (reason -> count) and dropped.
    """

    def __init__(self, host: str, port: int, source_system: int, source_component: int,
                 verifier: Any = None) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if hasattr(socket, "SO_EXCLUSIVEADDRUSE"):  # Windows
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_EXCLUSIVEADDRUSE, 1)
        try:
            sock.bind((host, port))
        except OSError as exc:
            sock.close()
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                raise PortInUse(exc.errno, f"port {port} is in use") from None
            raise
        sock.setblocking(False)
        self.sock = sock
        self.peer: tuple[str, int] | None = None
        self._pending: list[tuple[tuple[str, int], Any]] = []
        mavutil.mavfile.__init__(self, sock.fileno(), f"udpin:{host}:{port}",
                                 source_system=source_system, source_component=source_component)
        self._parser = MAV.MAVLink(None)  # no key: the signature is checked by the verifier
        self._parser.robust_parsing = True
        self.verifier = verifier
        self.refused: dict[str, int] = {}
        if verifier is not None:
            sg = self.mav.signing
            sg.secret_key, sg.sign_outgoing, sg.link_id = verifier.key, True, 0
            sg.timestamp = verifier.timestamp
            plain_send = self.mav.send

            def send(mavmsg: Any, force_mavlink1: bool = False) -> None:
                # the clock moves on; never behind what we verified (nor earlier runs)
                sg.timestamp = max(sg.timestamp, verifier.timestamp, _now_stamp())
                plain_send(mavmsg, force_mavlink1=False)

            self.mav.send = send  # type: ignore[method-assign]

    def close(self) -> None:
        self.sock.close()

    def write(self, buf: bytes) -> None:
        if self.peer is None:
            return
        with contextlib.suppress(OSError):
            self.sock.sendto(buf, self.peer)

    def _reset_parser(self) -> None:
        m = self._parser
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = mavutil.mavlink.HEADER_LEN_V1 + 2
        m.have_prefix_error = False

    def parse_datagram(self, data: bytes) -> list[Any]:
        """The messages of one datagram (BAD_DATA left out); a partial message is dropped."""
        self._reset_parser()
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:  # a malformed packet the parser does not turn into BAD_DATA
            msgs = []
        self._reset_parser()
        msgs = [m for m in msgs if m.get_type() != "BAD_DATA"]
        if self.verifier is None:
            return msgs
        kept = []
        for m in msgs:
            why = self.verifier.check(m.get_msgbuf())
            if why == "unsigned" and m.get_type() == "RADIO_STATUS":
                why = ""
            if why:
                self.refused[why] = self.refused.get(why, 0) + 1
            else:
                kept.append(m)
        return kept

    def recv_datagram(self, timeout: float) -> tuple[tuple[str, int], list[Any]] | None:
        """Wait up to timeout s for one datagram: (its sender's address, its messages)."""
        ready, _, _ = select.select([self.sock], [], [], timeout)
        if not ready:
            return None
        try:
            data, addr = self.sock.recvfrom(65535)
        except OSError:  # ECONNREFUSED from an earlier send, EAGAIN
            return None
        return addr, self.parse_datagram(data)

    def recv_msg(self) -> Any:  # for recv_match: one message at a time, datagram by datagram
        if not self._pending:
            got = self.recv_datagram(0.0)
            if got is None:
                return None
            self._pending = [(got[0], m) for m in got[1]]
            if not self._pending:
                return None
        return self._pending.pop(0)[1]


def _now_stamp() -> int:
    """MAVLink's signing clock: 10 us units since 2015-01-01 UTC."""
    return int((time.time() - 1420070400) * 100_000)


class SigningUnsupported(ValueError):
    """A signing key for a connection that is not udpin:."""


def connect_vehicle(conn: str, source_system: int, source_component: int,
                    verifier: Any = None) -> Any:
    """The connection of a vehicle link: :class:`UdpIn` for ``udpin:``/``udp:`` (raises
    :class:`PortInUse`), pymavlink's own for the others (no signing there: raises
    :class:`SigningUnsupported` with a verifier)."""
    kind, _, rest = conn.partition(":")
    if kind in ("udpin", "udp") and rest.count(":") == 1:
        host, port = rest.split(":")
        return UdpIn(host, int(port), source_system, source_component, verifier)
    if verifier is not None:
        raise SigningUnsupported("signing is supported on udpin: connections only")
    return connect(conn, source_system, source_component)
