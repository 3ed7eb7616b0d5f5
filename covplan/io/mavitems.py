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
from dataclasses import dataclass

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

    def wire(self) -> tuple[int, int, int, float]:
        """The MISSION_ITEM_INT encoding of frame, x, y, z: global frames become their _INT
        variant with degrees * 1e7 as integers; other frames keep x, y as integers."""
        if self.is_global:
            frame = INT_FRAMES.get(self.frame, self.frame)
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
