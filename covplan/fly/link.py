"""A vehicle's link: the MAVLink session with one vehicle.

:class:`VehicleLink` is the one place that reads a vehicle's datagrams: its reader thread
parses every message, keeps what ``fly`` watches (heartbeat, mode, position, estimator flags,
battery, gimbal, parameters, STATUSTEXT, command answers) and drops what does not come from
the vehicle's own system id (the first autopilot heartbeat heard names it); other readers
(the mission protocol, ``fly --auto``) get the vehicle's messages through ``listeners``. Its
methods are the session's requests: setpoints, commands (sent, or sent and answered),
message intervals and data streams, parameter reads.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly.options import FlightError

MAV = mv.MAV


class VehicleLink:
    """A MAVLink connection to one vehicle, its reader thread and what it has heard."""

    def __init__(self, name: str, conn: str, gcs_sysid: int,
                 gcs_compid: int = MAV.MAV_COMP_ID_MISSIONPLANNER) -> None:
        self.name = name
        self.conn_str = conn
        try:
            self.conn = mv.connect(conn, gcs_sysid, gcs_compid)
        except Exception as exc:  # pymavlink raises many kinds on a bad device string
            raise FlightError(f"vehicle '{name}': cannot open connection '{conn}' ({exc})",
                              2) from None
        self.lock = threading.Lock()
        self.acks: dict[int, tuple[int, float]] = {}
        self.ack_cv = threading.Condition()
        self.sysid: int | None = None
        self.compid = 1
        self.autopilot = ""
        self.custom_mode = 0
        self.armed = False
        self.system_status = 0  # HEARTBEAT.system_status (MAV_STATE)
        self.last_hb = -1.0
        self.pos_ned: np.ndarray | None = None
        self.vel_ned = np.zeros(3)
        self.yaw_ned = 0.0
        self.landed_state = 0
        self.statustexts: list[str] = []
        # further readers of this vehicle's messages (the mission protocol, fly --auto)
        self.listeners: list[Callable[[object], None]] = []
        self.seen: dict[int, float] = {}  # message id -> monotonic time last heard
        self.origin_lla: tuple[float, float, float] | None = None  # GPS_GLOBAL_ORIGIN
        self.home_lla: tuple[float, float, float] | None = None  # HOME_POSITION
        self.home_ned: np.ndarray | None = None
        self.params: dict[str, float] = {}
        self.gimbal_limits: tuple[float, float] | None = None  # rad, GIMBAL_MANAGER_INFORMATION
        self.gimbal_pitch = float("nan")  # rad, measured
        self.ekf_flags: int | None = None  # ESTIMATOR_STATUS / EKF_STATUS_REPORT flags
        self.ekf_good_since: float | None = None  # monotonic s since the flags were usable
        self.battery = float("nan")  # % remaining (BATTERY_STATUS of battery 0, else SYS_STATUS)
        self.battery_from = ""  # the message it came from
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name=f"mav-{name}", daemon=True)
        self._thread.start()

    @property
    def mode(self) -> str:
        return mv.mode_name(self.autopilot, self.custom_mode) if self.autopilot else ""

    def heartbeat_age(self) -> float:
        return np.inf if self.last_hb < 0 else time.monotonic() - self.last_hb

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except Exception:  # a closed socket while stopping
                if self._stop.is_set():
                    return
                continue
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            src = msg.get_srcSystem()
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                if msg.type == MAV.MAV_TYPE_GCS or msg.autopilot == MAV.MAV_AUTOPILOT_INVALID:
                    continue
                if self.sysid is None:
                    self.sysid, self.compid = src, msg.get_srcComponent()
                if src != self.sysid:
                    continue
                self.autopilot = mv.AUTOPILOT_NAMES.get(msg.autopilot, f"autopilot{msg.autopilot}")
                self.custom_mode = int(msg.custom_mode)
                self.armed = bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
                self.system_status = int(msg.system_status)
                self.last_hb = time.monotonic()
                continue
            if self.sysid is None or src != self.sysid:
                continue  # filtered by system id
            self.seen[msg.get_msgId()] = time.monotonic()
            for listen in self.listeners:
                listen(msg)
            if kind == "LOCAL_POSITION_NED":
                self.pos_ned = np.array([msg.x, msg.y, msg.z], dtype=float)
                self.vel_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
            elif kind == "ATTITUDE":
                self.yaw_ned = float(msg.yaw)
            elif kind == "EXTENDED_SYS_STATE":
                self.landed_state = int(msg.landed_state)
            elif kind == "GPS_GLOBAL_ORIGIN":
                self.origin_lla = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            elif kind == "HOME_POSITION":
                self.home_lla = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
                self.home_ned = np.array([msg.x, msg.y, msg.z], dtype=float)
            elif kind == "PARAM_VALUE":
                pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
                self.params[pid.rstrip("\x00")] = float(msg.param_value)
            elif kind == "GIMBAL_MANAGER_INFORMATION":
                self.gimbal_limits = (float(msg.pitch_min), float(msg.pitch_max))
            elif kind == "GIMBAL_DEVICE_ATTITUDE_STATUS":
                w, x, y, z = (float(c) for c in msg.q)
                self.gimbal_pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
            elif kind in ("ESTIMATOR_STATUS", "EKF_STATUS_REPORT"):
                self.ekf_flags = int(msg.flags)
                bad = mv.EKF_BAD_PX4 if kind == "ESTIMATOR_STATUS" else mv.EKF_BAD
                good = (self.ekf_flags & mv.EKF_USABLE) == mv.EKF_USABLE and \
                    not self.ekf_flags & bad
                if not good:
                    self.ekf_good_since = None
                elif self.ekf_good_since is None:
                    self.ekf_good_since = time.monotonic()
            elif kind == "BATTERY_STATUS":
                if int(msg.id) == 0 and int(msg.battery_remaining) >= 0:
                    self.battery = float(msg.battery_remaining)
                    self.battery_from = "BATTERY_STATUS"
            elif kind == "SYS_STATUS":
                if int(msg.battery_remaining) >= 0 and self.battery_from != "BATTERY_STATUS":
                    self.battery = float(msg.battery_remaining)
                    self.battery_from = "SYS_STATUS"
            elif kind == "MOUNT_STATUS":
                self.gimbal_pitch = math.radians(msg.pointing_a / 100.0)
            elif kind == "STATUSTEXT":
                text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
                self.statustexts.append(text.rstrip("\x00"))
            elif kind == "COMMAND_ACK":
                with self.ack_cv:
                    self.acks[int(msg.command)] = (int(msg.result), time.monotonic())
                    self.ack_cv.notify_all()

    def wait_heartbeat(self, timeout: float) -> None:
        end = time.monotonic() + timeout
        while self.last_hb < 0:
            if time.monotonic() > end:
                raise FlightError(f"vehicle '{self.name}': no heartbeat on '{self.conn_str}' within "
                                  f"{timeout:g} s (is it powered and is the connection right?)")
            time.sleep(0.02)

    def send(self, fn: Callable[..., None], *args: object) -> None:
        with self.lock:
            fn(*args)

    def gcs_heartbeat(self) -> None:
        self.send(self.conn.mav.heartbeat_send, MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0,
                  MAV.MAV_STATE_ACTIVE)

    def setpoint(self, p_ned: np.ndarray, v_ned: np.ndarray, yaw_ned: float,
                 a_ned: np.ndarray | None = None, yaw_rate_ned: float = 0.0) -> None:
        mask = mv.TYPE_MASK_PVY if a_ned is None else mv.TYPE_MASK_PVAY
        a = np.zeros(3) if a_ned is None else a_ned
        ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        self.send(self.conn.mav.set_position_target_local_ned_send, ms, self.sysid or 1,
                  self.compid, MAV.MAV_FRAME_LOCAL_NED, mask, *map(float, p_ned),
                  *map(float, v_ned), *map(float, a), float(yaw_ned), float(yaw_rate_ned))

    def command_nowait(self, cmd: int, params: tuple[float, ...]) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.conn.mav.command_long_send, self.sysid or 1, self.compid, cmd, 0, *p)

    def command(self, cmd: int, params: tuple[float, ...], timeout: float) -> int | None:
        """Send COMMAND_LONG and wait for the COMMAND_ACK of that command; None: no answer."""
        with self.ack_cv:
            self.acks.pop(cmd, None)
        sent = time.monotonic()
        self.command_nowait(cmd, params)
        with self.ack_cv:
            while True:
                got = self.acks.get(cmd)
                if got is not None and got[1] >= sent:
                    return got[0]
                left = sent + timeout - time.monotonic()
                if left <= 0:
                    return None
                self.ack_cv.wait(left)

    def request_interval(self, mid: int, hz: float, timeout: float) -> int | None:
        return self.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), 1e6 / hz), timeout)

    def request_data_stream(self, stream: int, hz: float) -> None:
        self.send(self.conn.mav.request_data_stream_send, self.sysid or 1, self.compid, stream,
                  max(1, int(round(hz))), 1)

    def read_params(self, names: list[str], timeout: float) -> None:
        """PARAM_REQUEST_READ each name (twice, UDP may drop) and wait for the answers."""
        end = time.monotonic() + timeout
        for attempt in range(2):
            for n in names:
                if n not in self.params:
                    self.send(self.conn.mav.param_request_read_send, self.sysid or 1, self.compid,
                              n.encode(), -1)
            half = time.monotonic() + timeout / 2 if attempt == 0 else end
            while time.monotonic() < half and not all(n in self.params for n in names):
                time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        with contextlib.suppress(Exception):
            self.conn.close()
