"""MAVLink mission items as mission files and the mission protocol carry them.

One :class:`MavItem` is one MISSION_ITEM(_INT): a command (MAV_CMD), a frame (MAV_FRAME), four
parameters and a position (x, y, z: latitude deg, longitude deg and altitude m in the global
frames; param5-7 otherwise). The export writes them (QGroundControl .plan, QGC WPL 110), the
upload sends them, the simulated fleet stores and flies them: one type for all, so what was
written is what is compared after a read-back.

The numbers are MAVLink's (common.xml); they are spelled out here, not imported from
pymavlink, because files are written and read without a MAVLink connection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

# MAV_FRAME
FRAME_GLOBAL = 0  # altitude AMSL
FRAME_MISSION = 2  # no position: the item's x, y, z are param5-7
FRAME_GLOBAL_RELATIVE_ALT = 3  # altitude above the home position
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
INT_FRAMES = {FRAME_GLOBAL: FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT: FRAME_GLOBAL_RELATIVE_ALT_INT}
GLOBAL_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT,
                 FRAME_GLOBAL_RELATIVE_ALT_INT)

# MAV_CMD
NAV_WAYPOINT = 16  # p1 hold s, p2 acceptance radius m, p4 yaw deg (PX4)
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21  # p4 yaw deg
NAV_TAKEOFF = 22  # p4 yaw deg, z altitude
CONDITION_YAW = 115  # p1 heading deg, p2 rate deg/s, p3 direction, p4 0 = absolute
DO_CHANGE_SPEED = 178  # p1 speed type (1 = ground), p2 m/s, p3 throttle (-1 = no change)
DO_MOUNT_CONTROL = 205  # p1 pitch deg, p2 roll deg, p3 yaw deg, z mount mode
MISSION_START = 300  # a command (COMMAND_LONG), not an item: start AUTO (ArduPilot)
DO_GIMBAL_MANAGER_PITCHYAW = 1000  # p1 pitch deg, p2 yaw deg, p3/p4 rates, x flags, z device
IMAGE_START_CAPTURE = 2000  # p2 interval s, p3 total images
NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001  # p1 vertex count, x lat, y lon

NAV_COMMANDS = {NAV_WAYPOINT, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF}
COMMAND_NAMES = {NAV_WAYPOINT: "NAV_WAYPOINT", NAV_RETURN_TO_LAUNCH: "NAV_RETURN_TO_LAUNCH",
                 NAV_LAND: "NAV_LAND", NAV_TAKEOFF: "NAV_TAKEOFF", CONDITION_YAW: "CONDITION_YAW",
                 DO_CHANGE_SPEED: "DO_CHANGE_SPEED", DO_MOUNT_CONTROL: "DO_MOUNT_CONTROL",
                 DO_GIMBAL_MANAGER_PITCHYAW: "DO_GIMBAL_MANAGER_PITCHYAW",
                 IMAGE_START_CAPTURE: "IMAGE_START_CAPTURE",
                 NAV_FENCE_POLYGON_VERTEX_INCLUSION: "NAV_FENCE_POLYGON_VERTEX_INCLUSION"}

# MAV_MISSION_TYPE
MISSION_TYPE_MISSION = 0
MISSION_TYPE_FENCE = 1

MOUNT_MODE_MAVLINK_TARGETING = 2


@dataclass(frozen=True)
class MavItem:
    """One mission item. params: (p1, p2, p3, p4), NaN allowed where MAVLink allows it ("no
    change"). x, y, z: lat deg, lon deg, altitude m for the global frames (altitude above home
    in FRAME_GLOBAL_RELATIVE_ALT, AMSL in FRAME_GLOBAL); param5-7 for FRAME_MISSION."""

    command: int
    frame: int
    params: tuple[float, float, float, float]
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: bool = True

    @property
    def name(self) -> str:
        return COMMAND_NAMES.get(self.command, f"MAV_CMD {self.command}")

    @property
    def is_global(self) -> bool:
        return self.frame in GLOBAL_FRAMES

    def wire(self, int_frames: bool = True) -> tuple[int, int, int, float]:
        """The MISSION_ITEM_INT encoding of frame, x, y, z: global frames become their _INT
        variant (unless ``int_frames`` is False: ArduPilot names the plain frame in its
        MISSION_ITEM_INT) with degrees * 1e7 as integers; other frames keep x, y as integers."""
        if self.is_global:
            frame = INT_FRAMES.get(self.frame, self.frame) if int_frames else self.frame
            return frame, int(round(self.x * 1e7)), int(round(self.y * 1e7)), float(self.z)
        return self.frame, int(round(self.x)), int(round(self.y)), float(self.z)


def from_wire(command: int, frame: int, params: tuple[float, float, float, float], x: int,
              y: int, z: float, autocontinue: int) -> MavItem:
    """The item a MISSION_ITEM_INT carries (its _INT frame named by the plain one)."""
    plain = {v: k for k, v in INT_FRAMES.items()}.get(frame, frame)
    scale = 1e-7 if plain in GLOBAL_FRAMES else 1.0
    return MavItem(int(command), int(plain), tuple(float(p) for p in params),  # type: ignore[arg-type]
                   x * scale, y * scale, float(z), bool(autocontinue))


def _same(a: float, b: float, tol: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= tol * max(1.0, abs(a))


def differences(want: MavItem, got: MavItem) -> list[str]:
    """What differs between an item and its read-back, at the precision of MISSION_ITEM_INT
    (params and z are float32; lat/lon 1e-7 deg). Empty when they match."""
    out = []
    if want.command != got.command:
        out.append(f"command {got.command} != {want.command}")
    frames = {v: k for k, v in INT_FRAMES.items()}
    if frames.get(want.frame, want.frame) != frames.get(got.frame, got.frame):
        out.append(f"frame {got.frame} != {want.frame}")
    for k, (a, b) in enumerate(zip(want.params, got.params, strict=True)):
        if not _same(a, b, 1e-6):
            out.append(f"param{k + 1} {b!r} != {a!r}")
    xy_tol = 1.5e-7 if want.is_global else 0.5
    for label, a, b in (("x", want.x, got.x), ("y", want.y, got.y)):
        if not (abs(a - b) <= xy_tol):
            out.append(f"{label} {b!r} != {a!r}")
    if not _same(want.z, got.z, 1e-6):
        out.append(f"z {got.z!r} != {want.z!r}")
    if want.autocontinue != got.autocontinue:
        out.append(f"autocontinue {got.autocontinue} != {want.autocontinue}")
    return out


# ---------------------------------------------------------------------- what each autopilot keeps
# An autopilot does not store a mission item as it came: it converts it to its own record and
# converts that back on a download. ``kept`` is that round trip, read from the autopilots'
# source (PX4 at 02e73e3b6f, ArduPilot Copter at 2598e9d4b2), for the items covplan writes;
# an upload's read-back is compared with ``kept(sent)``, and the simulated fleet stores
# ``kept(received)``, so it answers a download as the real autopilot does.

def _f32(x: float) -> float:
    return float(np.float32(x))


def _int(x: float, bits: int, signed: bool) -> float:
    """A C float -> (u)intN_t conversion (truncation toward zero, then the width's wrap; NaN
    is undefined in C and taken as 0)."""
    if not math.isfinite(x):
        return 0.0
    v = int(math.trunc(x)) % (1 << bits)
    if signed and v >= 1 << (bits - 1):
        v -= 1 << bits
    return float(v)


def _px4_yaw(deg: float) -> float:
    """PX4 keeps a yaw as float radians wrapped to [0, 2 pi) (wrap_2pi(radians(p4)),
    mavlink_mission.cpp:1443) and returns math::degrees of it (:1780)."""
    if not math.isfinite(deg):
        return deg
    r = np.float32(math.radians(deg))
    two_pi = np.float32(2 * math.pi)
    r = np.float32(r - two_pi * np.float32(math.floor(r / two_pi)))
    return _f32(np.float32(r) * np.float32(180.0 / math.pi))


def _ap_alt(z: float) -> float:
    """ArduPilot keeps an altitude as int32 centimetres: ``packet.z * 100.0f`` truncated
    (AP_Mission.cpp:1479, Location.alt), returned as ``alt * 0.01f`` (AP_Mission.cpp:1984)."""
    cm = int(np.float32(z) * np.float32(100.0))
    return _f32(np.float32(cm) * np.float32(0.01))


def _kept_px4(it: MavItem, mission_type: int) -> MavItem:
    p1, p2, p3, p4 = it.params
    if mission_type == MISSION_TYPE_FENCE:
        # mission_fence_point_s keeps nav_cmd, frame, lat, lon, alt and vertex_count only
        # (mavlink_mission.cpp:1188-1212); a download builds a mission_item_s{} from it
        # (:330-346), so autocontinue is 0 and the frame follows altitude_is_relative (false):
        # MAV_FRAME_GLOBAL(_INT) (:1667-1772), param1 the vertex count (:1819-1822).
        count = float(int(_f32(p1) + 0.5)) if it.command == NAV_FENCE_POLYGON_VERTEX_INCLUSION \
            else _f32(p1)
        return MavItem(it.command, FRAME_GLOBAL, (count, 0.0, 0.0, 0.0), it.x, it.y, _f32(it.z),
                       False)
    if not it.is_global:  # MAV_FRAME_MISSION: params[0..6] as sent (:1556-1580, :1675-1700)
        return replace(it, params=tuple(_f32(p) for p in it.params),  # type: ignore[arg-type]
                       x=float(round(it.x)), y=float(round(it.y)), z=_f32(it.z))
    # a position item: lat/lon as double, altitude float, the frame's relative flag
    # (:1399-1434); only some params survive (:1436-1472 in, :1775-1803 out)
    if it.command == NAV_WAYPOINT:
        params = (_f32(p1), _f32(p2), 0.0, _px4_yaw(p4))
    elif it.command == NAV_LAND:
        params = (0.0, _f32(p2), 0.0, _px4_yaw(p4))
    elif it.command == NAV_TAKEOFF:
        params = (0.0, 0.0, 0.0, _px4_yaw(p4))
    else:
        params = tuple(_f32(p) for p in it.params)  # type: ignore[assignment]
    rel = it.frame in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT)
    return MavItem(it.command, FRAME_GLOBAL_RELATIVE_ALT if rel else FRAME_GLOBAL,
                   params, it.x, it.y, _f32(it.z), it.autocontinue)  # type: ignore[arg-type]


def _kept_ardupilot(it: MavItem, mission_type: int) -> MavItem:
    p1, p2, p3, p4 = it.params
    if mission_type == MISSION_TYPE_FENCE:
        # AC_PolyFenceItem: type, loc (lat/lon int32) and vertex_count; a download fills
        # param1, x, y, seq, command, mission_type only (MissionItemProtocol_Fence.cpp:27-76):
        # frame 0, autocontinue 0, z 0
        return MavItem(it.command, FRAME_GLOBAL, (_int(p1, 8, False), 0.0, 0.0, 0.0), it.x,
                       it.y, 0.0, False)
    # mission_cmd_to_mavlink_int starts from {seq, command, autocontinue: 1}: frame 0, every
    # other field 0 (AP_Mission.cpp:1600-1610), then fills what its Mission_Command keeps
    c = it.command
    x = y = z = 0.0
    if c in (NAV_WAYPOINT, NAV_TAKEOFF):
        # Copter keeps p1 (uint16) only: the waypoint's delay s (:1081-1100, :1617-1628), the
        # takeoff's minimum pitch (:1152, :1669)
        params = (_int(p1, 16, False), 0.0, 0.0, 0.0)
    elif c == NAV_LAND:  # p1 (uint16) abort altitude; p4 the sign of the yaw direction
        params = (_int(p1, 16, False), 0.0, 0.0, -1.0 if p4 < 0 else 1.0)  # (:1145, :1664)
    elif c == CONDITION_YAW:  # float, float, int8, uint8 (AP_Mission.h Yaw_Command)
        params = (_f32(p1), _f32(p2), _int(p3, 8, True), _int(p4, 8, False))
    elif c == DO_CHANGE_SPEED:  # uint8, float, float (Change_Speed_Command)
        params = (_int(p1, 8, False), _f32(p2), _f32(p3), 0.0)
    elif c == DO_MOUNT_CONTROL:  # pitch, roll, yaw floats; z always MAVLINK_TARGETING (:1796)
        params = (_f32(p1), _f32(p2), _f32(p3), 0.0)
        z = float(MOUNT_MODE_MAVLINK_TARGETING)
    elif c == DO_GIMBAL_MANAGER_PITCHYAW:  # int8, int16, int8, int8; x flags, z gimbal id
        params = (_int(p1, 8, True), _int(p2, 16, True), _int(p3, 8, True), _int(p4, 8, True))
        x, z = _int(it.x, 8, False), _int(it.z, 8, False)
    elif c == IMAGE_START_CAPTURE:  # uint8, float, uint16, uint16 (image_start_capture_Command)
        params = (_int(p1, 8, False), _f32(p2), _int(p3, 16, False), _int(p4, 16, False))
    else:  # NAV_RETURN_TO_LAUNCH and anything else: nothing kept (:1661)
        params = (0.0, 0.0, 0.0, 0.0)
    if c in (NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND):  # stored_in_location (:897-925)
        rel = it.frame in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT)
        return MavItem(c, FRAME_GLOBAL_RELATIVE_ALT if rel else FRAME_GLOBAL, params,  # type: ignore[arg-type]
                       it.x, it.y, _ap_alt(it.z), True)
    return MavItem(c, FRAME_GLOBAL, params, x, y, z, True)  # type: ignore[arg-type]


def kept(it: MavItem, autopilot: str, mission_type: int = MISSION_TYPE_MISSION) -> MavItem:
    """The item as ``autopilot`` ("px4" or "ardupilot") stores it and returns it on a
    download (see the comments above: the source lines of both)."""
    if autopilot == "ardupilot":
        return _kept_ardupilot(it, mission_type)
    return _kept_px4(it, mission_type)
