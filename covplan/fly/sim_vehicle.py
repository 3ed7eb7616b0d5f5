"""The simulated vehicle (covplan.fly.sim): its options, its state and the vehicle model,
a multirotor's motion under each autopilot flavour's position controller (PX4's cascade, on
an airframe with SIH's first-order drag, or ArduPilot's stiff PD with bounded acceleration and
speed), its modes' targets and the gimbal's
pitch. Its MAVLink side is covplan.fly.sim_link, its autopilot's own behaviour
covplan.fly.sim_autopilot (both mixins of :class:`SimVehicle`).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly.frames import wrap_pi
from covplan.fly.sim_autopilot import SimAutopilot
from covplan.fly.sim_link import SimLink

MAV = mv.MAV
G = 9.80665
DEFAULT_LLA = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (deg, deg, m AMSL)

PX4_PARAMS = {"MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
              "MPC_TILTMAX_AIR": 45.0, "MC_YAWRATE_MAX": 200.0, "MPC_XY_P": 0.95,
              "MPC_Z_P": 1.0, "MPC_XY_VEL_P_ACC": 1.8, "MPC_Z_VEL_P_ACC": 4.0,
              "MPC_XY_VEL_I_ACC": 0.4, "MPC_Z_VEL_I_ACC": 2.0, "MC_YAW_P": 2.8,
              "MPC_XY_VEL_D_ACC": 0.2, "MPC_Z_VEL_D_ACC": 0.0, "MPC_VELD_LP": 5.0,
              "SIH_KDV": 1.0, "SIH_MASS": 1.0,
              "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0, "NAV_RCL_ACT": 2.0,
              "BAT_LOW_THR": 0.15, "BAT_CRIT_THR": 0.07,
              "BAT_EMERGEN_THR": 0.05, "COM_LOW_BAT_ACT": 0.0}
ARDU_PARAMS = {"WPNAV_SPEED": 1000.0, "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0,
               "WPNAV_ACCEL": 250.0, "WPNAV_ACCEL_Z": 100.0, "MNT1_PITCH_MIN": -90.0,
               "MNT1_PITCH_MAX": 20.0, "BATT_CAPACITY": 3300.0, "BATT_LOW_MAH": 0.0,
               "BATT_CRT_MAH": 0.0, "BATT_FS_LOW_ACT": 0.0, "BATT_FS_CRT_ACT": 0.0,
               "GUID_TIMEOUT": 3.0}
# PX4's default rates on a normal (GCS) link, mavlink_main.cpp MAVLINK_MODE_NORMAL (Hz)
PX4_UNASKED = {mv.MSG_LOCAL_POSITION_NED: 1.0, mv.MSG_ATTITUDE: 15.0,
               mv.MSG_EXTENDED_SYS_STATE: 1.0, mv.MSG_GIMBAL_DEVICE_ATTITUDE_STATUS: 5.0,
               mv.MSG_GPS_GLOBAL_ORIGIN: 1.0, mv.MSG_HOME_POSITION: 0.5}


@dataclass(frozen=True)
class SimOptions:
    """autopilot: px4 | ardupilot. origin_delay s: when the EKF origin is set (None: half of
    ready_delay); ready_delay s: when the local position starts. rest_z m: local NED z at rest on
    the ground (None: -0.42 on PX4, 0 on ArduPilot). heading_refusals: first arming attempts
    after ready refused (PX4: the heading estimate; ArduPilot: "AHRS: waiting for home"). accel m/s^2, speed
    m/s: bounds of the ArduPilot-flavoured controller. yaw_rate rad/s (ArduPilot flavour).
    deny_arm: answer every arm command DENIED (a safety switch). rate Hz of the physics.
    unasked: PX4 flavour streams at PX4's default GCS-link rates before being asked.
    intervals: SET_MESSAGE_INTERVAL supported (else UNSUPPORTED). gimbal: v2 | mount | none
    (None: v2); gimbal_pitch deg (min, max); gimbal_rate deg/s. lag s: the PX4 flavour's
    attitude-loop time constant (it reports MC_ROLL_P and MC_PITCH_P 1 / lag). params:
    overrides of the autopilot's parameters. standby: the
    PX4 flavour's heartbeat says STANDBY once ready (False: UNINIT until armed, as a PX4 without
    GNSS, e.g. on motion capture, booted in Hold, whose preflight checks fail for Hold).
    battery %: the charge at boot; battery_drain %/s while armed (0.05: about 30 min of
    flight). vehicle_type: its HEARTBEAT.type (MAV_TYPE; 2, a quadrotor)."""

    autopilot: str = "px4"
    ready_delay: float = 1.0
    origin_delay: float | None = None
    rest_z: float | None = None
    heading_refusals: int | None = None
    accel: float = 4.0
    speed: float = 3.0
    yaw_rate: float = 2.0
    deny_arm: bool = False
    rate: float = 100.0
    land_speed: float = 0.8
    rtl_altitude: float = 3.0
    unasked: bool = False
    intervals: bool = True
    gimbal: str | None = None
    gimbal_pitch: tuple[float, float] = (-90.0, 30.0)
    gimbal_rate: float = 90.0
    lag: float = 0.08
    params: tuple[tuple[str, float], ...] = ()
    standby: bool = True
    battery: float = 100.0
    battery_drain: float = 0.05
    vehicle_type: int = MAV.MAV_TYPE_QUADROTOR


@dataclass
class Gimbal:
    """pitch rad (up positive, relative to the horizon), limits rad, rate rad/s."""

    kind: str
    lo: float
    hi: float
    rate: float
    pitch: float = 0.0
    target: float = 0.0
    primary: tuple[int, int] = (0, 0)  # the gimbal manager's primary control (sysid, compid)

    def step(self, dt: float) -> None:
        err = self.target - self.pitch
        self.pitch += float(np.clip(err, -self.rate * dt, self.rate * dt))

    def aim(self, pitch_deg: float) -> None:
        self.target = float(np.clip(math.radians(pitch_deg), self.lo, self.hi))


@dataclass
class SimVehicle(SimLink, SimAutopilot):
    """One simulated multirotor. p, v: m, m/s, NED, ground under its spawn at z = 0 (its local
    frame reads p + (0, 0, rest_z)); yaw NED (rad)."""

    name: str
    sysid: int
    target: str  # where it sends: "host:port" (a ground station listening with udpin)
    opt: SimOptions
    p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    lla: tuple[float, float, float] = DEFAULT_LLA
    yaw: float = 0.0
    armed: bool = False
    mode: str = ""
    log: list = field(default_factory=list)
    muted: bool = False  # stop sending (a vehicle whose link dies)
    corrupt: bool = False  # report a NaN position (a failing estimator)

    def __post_init__(self) -> None:
        o = self.opt
        self.autopilot = o.autopilot
        self.px4 = self.autopilot == "px4"
        self.mode = "LOITER" if self.px4 else "STABILIZE"
        self.rest_z = (-0.42 if self.px4 else 0.0) if o.rest_z is None else o.rest_z
        self.refusals = 1 if o.heading_refusals is None else o.heading_refusals
        self.origin_delay = o.ready_delay / 2 if o.origin_delay is None else o.origin_delay
        # the PX4 flavour's attitude loop: a P loop of gain 1 / lag
        att = {"MC_ROLL_P": 1.0 / o.lag, "MC_PITCH_P": 1.0 / o.lag} if self.px4 else {}
        self.params = {**(PX4_PARAMS if self.px4 else ARDU_PARAMS), **att, **dict(o.params)}
        kind = o.gimbal or "v2"
        self.gimbal = None if kind == "none" else Gimbal(
            kind, math.radians(o.gimbal_pitch[0]), math.radians(o.gimbal_pitch[1]),
            math.radians(o.gimbal_rate))
        if self.gimbal is not None and kind == "mount":
            self.params["MNT1_PITCH_MIN"], self.params["MNT1_PITCH_MAX"] = o.gimbal_pitch
        self.booted = time.monotonic()
        self.conn = mv.connect(f"udpout:{self.target}", self.sysid, 1)
        self.sp_pos: np.ndarray | None = None
        self.sp_vel = np.zeros(3)
        self.sp_acc = np.zeros(3)
        self.sp_yaw: float | None = None
        self.sp_yaw_rate = 0.0
        self.sp_time = -1e9
        self.hold_at = self.p.copy()
        self.home = self.p.copy()
        self.takeoff_alt: float | None = None
        self.rtl_stage = 0
        self.lock = threading.Lock()
        self.acc = np.zeros(3)  # the PX4 flavour's produced acceleration (lagging its setpoint)
        self.vel_int = np.zeros(3)
        self.vel_dot = np.zeros(3)  # the PX4 flavour's low-passed velocity derivative
        self.v_prev = np.zeros(3)
        self.yaw_speed = 0.0
        self.intervals: dict[int, float] = dict(PX4_UNASKED) if (o.unasked and self.px4) else {}
        self.due: dict[int, float] = {}
        self.origin_set = False
        self.ready = False
        self.home_set = False
        self.captures = 0
        self.gcs_seen = -1e9
        self.settling = 0.3 if self.px4 else 0.0
        self.at_mode: dict[str, tuple[float, float, float, float]] = {}
        self.failsafe: str | None = None  # PX4: the mode its offboard-loss fallback took
        self.guided_stopped = False  # ArduPilot: GUID_TIMEOUT passed without a target
        self.mission: Any = None  # covplan.fly.sim_mission.attach: mission protocol and AUTO
        self.battery = float(o.battery)  # % remaining
        self.battery_drain = float(o.battery_drain)  # %/s while armed
        self.battery_level = 0  # the failsafe level reached: PX4 0-3, ArduPilot 0-2
        self.battery_level_at_arming = 0
        # when each SET_POSITION_TARGET_LOCAL_NED arrived (s; the last 20 min at 50 Hz)
        self.sp_rx: deque[float] = deque(maxlen=60000)
        # when each was sent (s, this vehicle's clock): its time_boot_ms, which covplan stamps
        # with its monotonic clock (the same host's as this fleet's in tests), so that a test
        # tells the ground's stream from this simulator's own late rounds
        self.sp_sent: deque[float] = deque(maxlen=60000)

    @property
    def landed(self) -> bool:
        return self.p[2] >= -0.02 and abs(self.v[2]) < 0.05

    @property
    def local(self) -> np.ndarray:
        """Position in the vehicle's local NED frame (what LOCAL_POSITION_NED reports). The PX4
        flavour reports it before its estimator is ready, its height still off by
        ``settling`` m (PX4 SITL sends LOCAL_POSITION_NED from 1.6 s, usable from ~5.5 s)."""
        off = 0.0 if self.ready else self.settling
        return self.p + np.array([0.0, 0.0, self.rest_z + off])

    def now(self) -> float:
        return time.monotonic() - self.booted

    def note(self, text: str) -> None:
        self.log.append((round(self.now(), 3), text))

    def custom_mode(self) -> int:
        if self.px4:
            return mv.px4_custom_mode(self.mode)
        return mv.ARDU_MODES[self.mode]

    def origin_lla(self) -> tuple[float, float, float]:
        """The EKF origin: the spawn point, at the height where the local z is 0."""
        return self.lla[0], self.lla[1], self.lla[2] + self.rest_z

    def goal(self) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, float | None, float]:
        """Target position, velocity and acceleration feed-forward, yaw, yaw rate now."""
        t = self.now()
        zero = np.zeros(3)
        if not self.armed:
            return None, zero, zero, None, 0.0
        mode = self.mode
        if self.mission is not None and mode in ("MISSION", "AUTO"):
            return self.mission.goal()
        if self.px4 and self.offboard_failsafe(t):
            return self.goal()
        if self.px4 and mode == "OFFBOARD":
            with self.lock:
                return (self.sp_pos, self.sp_vel.copy(), self.sp_acc.copy(), self.sp_yaw,
                        self.sp_yaw_rate)
        if mode == "GUIDED":
            if self.takeoff_alt is not None:
                goal = np.array([self.hold_at[0], self.hold_at[1], -self.takeoff_alt])
                if abs(self.p[2] - goal[2]) < 0.05:
                    self.takeoff_alt = None
                    self.hold_at = goal
                return goal, zero, zero, None, 0.0
            if self.sp_pos is None:
                return self.hold_at, zero, zero, None, 0.0
            return self.guided_target(t)
        if mode == "TAKEOFF":
            goal = np.array([self.hold_at[0], self.hold_at[1], -(self.takeoff_alt or 2.5)])
            if abs(self.p[2] - goal[2]) < 0.05:
                self.enter("LOITER")
            return goal, zero, zero, None, 0.0
        if mode == "LAND":
            return None, zero, zero, None, 0.0
        if mode == "RTL":
            alt = -max(self.opt.rtl_altitude, -self.p[2])
            if self.rtl_stage == 0:
                goal = np.array([self.p[0], self.p[1], alt])
                if abs(self.p[2] - alt) < 0.1:
                    self.rtl_stage = 1
                return goal, zero, zero, None, 0.0
            if self.rtl_stage == 1:
                goal = np.array([self.home[0], self.home[1], self.p[2]])
                if np.linalg.norm(self.p[:2] - self.home[:2]) < 0.1:
                    self.rtl_stage = 2
                return goal, zero, zero, None, 0.0
            return None, zero, zero, None, 0.0
        return self.hold_at, zero, zero, None, 0.0

    def _px4_control(self, goal: np.ndarray, vff: np.ndarray, aff: np.ndarray,
                     dt: float) -> np.ndarray:
        """PX4's PositionControl (PositionControl.cpp): P on position plus the velocity
        feed-forward, limited; PID on velocity (D on the low-passed measured acceleration,
        MPC_VELD_LP) plus the acceleration feed-forward, tilt-limited; the thrust's
        acceleration lags by ``lag`` and the airframe has SIH's first-order drag (SIH_KDV /
        SIH_MASS). Returns the vehicle's acceleration (m/s^2, NED)."""
        pr = self.params
        kp = np.array([pr["MPC_XY_P"], pr["MPC_XY_P"], pr["MPC_Z_P"]])
        kv = np.array([pr["MPC_XY_VEL_P_ACC"], pr["MPC_XY_VEL_P_ACC"], pr["MPC_Z_VEL_P_ACC"]])
        ki = np.array([pr["MPC_XY_VEL_I_ACC"], pr["MPC_XY_VEL_I_ACC"], pr["MPC_Z_VEL_I_ACC"]])
        kd = np.array([pr["MPC_XY_VEL_D_ACC"], pr["MPC_XY_VEL_D_ACC"], pr["MPC_Z_VEL_D_ACC"]])
        vel_p = kp * (goal - self.p)
        vel_sp = vel_p + vff
        # the position correction first, then as much of the feed-forward as the limit allows
        lim = pr["MPC_XY_VEL_MAX"]
        if np.linalg.norm(vel_sp[:2]) > lim:
            pxy = vel_p[:2]
            if np.linalg.norm(pxy) >= lim:
                vel_sp[:2] = pxy / np.linalg.norm(pxy) * lim
            else:
                f = vff[:2]
                a, b, c = f @ f, 2 * pxy @ f, pxy @ pxy - lim * lim
                s = (-b + math.sqrt(max(b * b - 4 * a * c, 0.0))) / (2 * a) if a > 0 else 0.0
                vel_sp[:2] = pxy + min(max(s, 0.0), 1.0) * f
        vel_sp[2] = float(np.clip(vel_sp[2], -pr["MPC_Z_VEL_MAX_UP"], pr["MPC_Z_VEL_MAX_DN"]))
        err = vel_sp - self.v
        w = 2 * math.pi * pr["MPC_VELD_LP"] * dt
        self.vel_dot += ((self.v - self.v_prev) / dt - self.vel_dot) * (w / (1 + w))
        self.v_prev = self.v.copy()
        acc_sp = kv * err + self.vel_int - kd * self.vel_dot + aff
        amax = G * math.tan(math.radians(pr["MPC_TILTMAX_AIR"]))
        n = np.linalg.norm(acc_sp[:2])
        if n > amax:
            acc_sp[:2] *= amax / n
        else:
            self.vel_int += ki * err * dt
        acc_sp[2] = float(np.clip(acc_sp[2], -G, G))
        self.acc += (acc_sp - self.acc) * min(1.0, dt / max(self.opt.lag, 1e-6))
        mass = pr["SIH_MASS"]
        drag = pr["SIH_KDV"] / mass if mass > 0 else 0.0
        return self.acc - drag * self.v

    def step(self, dt: float) -> None:
        if self.gimbal is not None:
            self.gimbal.step(dt)
        goal, vff, aff, yaw_t, yaw_rate = self.goal()
        o = self.opt
        if not self.armed:
            self.v[:] = 0.0
            self.acc[:] = 0.0
            self.vel_dot[:] = 0.0
            self.v_prev[:] = 0.0
            return
        if goal is None:  # landing: descend at land speed
            a = 3.0 * (np.array([0.0, 0.0, o.land_speed]) - self.v)
            self.acc[:] = a
        elif self.px4:
            a = self._px4_control(goal, vff, aff, dt)
        else:
            a = aff + 4.0 * (goal - self.p) + 3.5 * (vff - self.v)
            n = np.linalg.norm(a)
            if n > o.accel:
                a *= o.accel / n
        self.v += a * dt
        if not self.px4:
            sp = np.linalg.norm(self.v)
            if sp > o.speed:
                self.v *= o.speed / sp
        self.p += self.v * dt
        if self.p[2] > 0.0:  # the ground
            self.p[2] = 0.0
            self.v[2] = min(self.v[2], 0.0)
            if goal is None or self.mode in ("LAND",) or (self.mode == "RTL" and self.rtl_stage == 2):
                self.v[:] = 0.0
                if self.armed:
                    self.armed = False
                    self.note("landed and disarmed")
        if yaw_t is not None:
            err = float(wrap_pi(yaw_t - self.yaw))
            if self.px4:
                lim = math.radians(self.params["MC_YAWRATE_MAX"])
                want = float(np.clip(self.params["MC_YAW_P"] * err + yaw_rate, -lim, lim))
                self.yaw_speed += (want - self.yaw_speed) * min(1.0, dt / max(o.lag, 1e-6))
                self.yaw = float(wrap_pi(self.yaw + self.yaw_speed * dt))
            else:
                step = float(np.clip(err, -o.yaw_rate * dt, o.yaw_rate * dt))
                self.yaw_speed = step / dt
                self.yaw = float(wrap_pi(self.yaw + step))
        else:
            self.yaw_speed = 0.0
