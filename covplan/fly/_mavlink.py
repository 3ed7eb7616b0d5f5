"""The one place covplan imports pymavlink: connections, mode tables, message helpers.

Both ends use it: `covplan fly` (a ground station, system 255 by default) and `covplan sim`
(simulated autopilots). Mode numbers are the autopilots' own: PX4 custom_mode =
main << 16 | sub << 24; ArduPilot Copter custom_mode = its mode number.
"""

from __future__ import annotations

import os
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

# SET_POSITION_TARGET_LOCAL_NED type masks: position + velocity + yaw (ignore acceleration
# and yaw rate), and the same with acceleration feed-forward.
TYPE_MASK_PVY = 2496
TYPE_MASK_PVAY = 2048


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

