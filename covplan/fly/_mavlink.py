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
             MSG_EKF_STATUS_REPORT: "EKF_STATUS_REPORT"}
# REQUEST_DATA_STREAM groups (ArduPilot, GCS_MAVLink_Parameters.cpp): the group that carries a
# message, for vehicles that answer SET_MESSAGE_INTERVAL UNSUPPORTED or not at all.
DATA_STREAM_OF = {MSG_LOCAL_POSITION_NED: MAV.MAV_DATA_STREAM_POSITION,
                  MSG_ATTITUDE: MAV.MAV_DATA_STREAM_EXTRA1,
                  MSG_GIMBAL_DEVICE_ATTITUDE_STATUS: MAV.MAV_DATA_STREAM_EXTRA3,
                  MSG_MOUNT_STATUS: MAV.MAV_DATA_STREAM_EXTRA3}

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

