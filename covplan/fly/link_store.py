"""What a vehicle's link keeps of each message of its pinned vehicle (cut out of
:mod:`covplan.fly.link`): positions through its :class:`~covplan.fly.telemetry.PositionGate`,
attitude, landed state, origin and home, parameters, gimbal, estimator flags, battery, texts
and command answers, each on the link's attributes."""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from covplan.fly import _mavlink as mv


def store(link: Any, kind: str, msg: Any) -> bool:
    """Keep what ``fly`` watches of one message of the pinned vehicle; False for a position
    refused as a jump (covplan.fly.telemetry), which the listeners must not see either."""
    if kind == "LOCAL_POSITION_NED":
        p = link.gate.admit(np.array([msg.x, msg.y, msg.z], dtype=float), time.monotonic())
        if p is None:  # a jump, a fault
            return False
        link.pos_ned = p
        link.vel_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
    elif kind == "ATTITUDE":
        link.yaw_ned = float(msg.yaw)
    elif kind == "EXTENDED_SYS_STATE":
        link.landed_state = int(msg.landed_state)
    elif kind == "GPS_GLOBAL_ORIGIN":
        link.origin_lla = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
    elif kind == "HOME_POSITION":
        link.home_lla = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        link.home_ned = np.array([msg.x, msg.y, msg.z], dtype=float)
    elif kind == "PARAM_VALUE":
        pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        link.params[pid.rstrip("\x00")] = float(msg.param_value)
    elif kind == "GIMBAL_MANAGER_INFORMATION":
        link.gimbal_limits = (float(msg.pitch_min), float(msg.pitch_max))
    elif kind == "GIMBAL_DEVICE_ATTITUDE_STATUS":
        w, x, y, z = (float(c) for c in msg.q)
        link.gimbal_pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    elif kind in ("ESTIMATOR_STATUS", "EKF_STATUS_REPORT"):
        link.ekf_flags = int(msg.flags)
        bad = mv.EKF_BAD_PX4 if kind == "ESTIMATOR_STATUS" else mv.EKF_BAD
        good = (link.ekf_flags & mv.EKF_USABLE) == mv.EKF_USABLE and \
            not link.ekf_flags & bad
        if not good:
            link.ekf_good_since = None
        elif link.ekf_good_since is None:
            link.ekf_good_since = time.monotonic()
    elif kind == "BATTERY_STATUS":
        if int(msg.id) == 0 and int(msg.battery_remaining) >= 0:
            link.battery = float(msg.battery_remaining)
            link.battery_from = "BATTERY_STATUS"
    elif kind == "SYS_STATUS":
        if int(msg.battery_remaining) >= 0 and link.battery_from != "BATTERY_STATUS":
            link.battery = float(msg.battery_remaining)
            link.battery_from = "SYS_STATUS"
    elif kind == "MOUNT_STATUS":
        link.gimbal_pitch = math.radians(msg.pointing_a / 100.0)
    elif kind == "STATUSTEXT":
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        link.statustexts.append(text.rstrip("\x00"))
    elif kind == "COMMAND_ACK":
        with link.ack_cv:
            link.acks[int(msg.command)] = (int(msg.result), time.monotonic())
            link.ack_cv.notify_all()
    return True
