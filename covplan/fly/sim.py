"""``covplan sim``: a simulated fleet of multirotors speaking MAVLink over UDP on 127.0.0.1.

Each vehicle has its own system id and socket and behaves as the real autopilots do where
it matters to `covplan fly` (the behaviours and the source files they were checked against are
listed in the README, "Simulated fleet"):

- Telemetry on request only: HEARTBEAT at 1 Hz and STATUSTEXT, nothing else until a ground
  station asks (``unasked=True`` gives the PX4 flavour PX4's default GCS-link rates instead).
  MAV_CMD_SET_MESSAGE_INTERVAL is ACKed with the autopilots' result codes (ACCEPTED; unknown
  message or param3 set: DENIED on ArduPilot, FAILED on PX4; UNSUPPORTED when ``intervals`` is
  off, as on an old firmware); the ArduPilot flavour also takes REQUEST_DATA_STREAM (POSITION,
  EXTRA1, EXTRA3 groups, no ACK). MAV_CMD_REQUEST_MESSAGE sends a message once.
- An estimator that takes its time: at ``origin_delay`` s the EKF origin is set at the vehicle's
  WGS84 spawn (GPS_GLOBAL_ORIGIN; ArduPilot sends it and HOME_POSITION once, unasked), at
  ``ready_delay`` s the local position starts (no LOCAL_POSITION_NED before, arming and
  OFFBOARD / GUIDED refused with the autopilots' texts: "Preflight Fail: ekf2 missing data",
  "PreArm: Need Position Estimate").
- PX4 flavour: its LOCAL_POSITION_NED starts with the EKF origin, before the estimator is
  usable (its height still 0.3 m off), and its heartbeat says UNINIT until then, STANDBY after
  (commander's preflight checks); STATUSTEXT goes only to a link that sent a GCS heartbeat in
  the last 3 s; without a v2 gimbal, gimbal commands get no ACK at all and
  REQUEST_MESSAGE(GIMBAL_MANAGER_INFORMATION) is DENIED. The local frame's z at rest is
  ``rest_z`` (-0.42 m, as PX4 SITL reads), the first
  ``heading_refusals`` arming attempts after the estimator is ready are refused with "Preflight
  Fail: heading estimate not stable" (ArduPilot: "PreArm: AHRS: waiting for home"), and the
  position controller is PX4's cascade (position P, velocity PID with feed-forwards, velocity
  limited by MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_UP/DN,
  acceleration by the tilt limit MPC_TILTMAX_AIR, yaw P with MC_YAWRATE_MAX, first-order lag
  of the attitude loop). OFFBOARD is taken without a setpoint stream only while disarmed (and
  arming in it is then refused), and left (to RTL, as PX4 SITL without RC does) when the
  stream stops for COM_OF_LOSS_T = 1 s. ArduPilot flavour: position targets are ignored
  outside GUIDED and while landed (take off with MAV_CMD_NAV_TAKEOFF); with no target for 3 s
  the vehicle holds; its controller is a stiff PD with bounded acceleration and speed.
- A gimbal (``gimbal``: v2 | mount | none) with pitch limits and a rate limit:
  gimbal manager v2 (GIMBAL_MANAGER_INFORMATION on request, MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
  MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW; PX4 DENIES it unless the sender took primary control;
  GIMBAL_DEVICE_ATTITUDE_STATUS) or ArduPilot's mount (MAV_CMD_DO_MOUNT_CONTROL, MOUNT_STATUS,
  MNT1_PITCH_MIN/MAX parameters). Camera capture commands are ACKed and logged.
- Parameters the ground station may read (PARAM_REQUEST_READ -> PARAM_VALUE): the position
  controller's limits (see ``_mavlink.LIMIT_PARAMS``), overridable with ``params``.
- LAND descends and disarms on the ground; RTL climbs, returns and lands.

Everything a vehicle is told goes to its ``log``.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly.frames import wrap_pi

MAV = mv.MAV
G = 9.80665
DEFAULT_LLA = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (deg, deg, m AMSL)

PX4_PARAMS = {"MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
              "MPC_TILTMAX_AIR": 45.0, "MC_YAWRATE_MAX": 200.0, "MPC_XY_P": 0.95,
              "MPC_Z_P": 1.0, "MPC_XY_VEL_P_ACC": 1.8, "MPC_Z_VEL_P_ACC": 4.0,
              "MPC_XY_VEL_I_ACC": 0.4, "MPC_Z_VEL_I_ACC": 2.0, "MC_YAW_P": 2.8,
              "COM_OF_LOSS_T": 1.0}
ARDU_PARAMS = {"WPNAV_SPEED": 1000.0, "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0,
               "WPNAV_ACCEL": 250.0, "WPNAV_ACCEL_Z": 100.0, "MNT1_PITCH_MIN": -90.0,
               "MNT1_PITCH_MAX": 20.0}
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
    attitude-loop time constant. params: overrides of the autopilot's parameters. standby: the
    PX4 flavour's heartbeat says STANDBY once ready (False: UNINIT until armed, as a PX4 without
    GNSS, e.g. on motion capture, booted in Hold, whose preflight checks fail for Hold)."""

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


@dataclass(frozen=True)
class SimSpawn:
    """Where a simulated vehicle boots: name, system id, "host:port" it sends to, its position
    in its local NED frame (m; z is ignored: it rests on the ground), the WGS84 origin of that
    frame (lat deg, lon deg, alt m AMSL of the ground there), and its own options (None: the
    fleet's)."""

    name: str
    sysid: int
    target: str
    p: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lla: tuple[float, float, float] = DEFAULT_LLA
    opt: SimOptions | None = None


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
class SimVehicle:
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
        self.params = {**(PX4_PARAMS if self.px4 else ARDU_PARAMS), **dict(o.params)}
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
        self.mission: Any = None  # covplan.fly.sim_mission.attach: mission protocol and AUTO

    # ------------------------------------------------------------------ helpers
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

    def statustext(self, text: str, severity: int = 4) -> None:
        if self.px4 and self.now() - self.gcs_seen > 3.0:
            return  # PX4 sends STATUSTEXT only to a link that heard a GCS heartbeat in 3 s
        if not self.muted:
            self.conn.mav.statustext_send(severity, text.encode()[:50])

    def ack(self, command: int, result: int) -> None:
        if not self.muted:
            self.conn.mav.command_ack_send(command, result)

    def custom_mode(self) -> int:
        if self.px4:
            return mv.px4_custom_mode(self.mode)
        return mv.ARDU_MODES[self.mode]

    def origin_lla(self) -> tuple[float, float, float]:
        """The EKF origin: the spawn point, at the height where the local z is 0."""
        return self.lla[0], self.lla[1], self.lla[2] + self.rest_z

    # ------------------------------------------------------------------ estimator
    def estimator(self) -> None:
        t = self.now()
        if not self.origin_set and t >= self.origin_delay:
            self.origin_set = True
            self.note("EKF origin set")
            if not self.px4:
                self.statustext("EKF3 IMU0 origin set", 6)
                self.send_message(mv.MSG_GPS_GLOBAL_ORIGIN)  # ArduPilot sends it once, unasked
        if not self.ready and self.origin_set and t >= self.opt.ready_delay:
            self.ready = True
            self.home_set = True
            self.home = self.p.copy()
            self.note("estimator ready")
            if not self.px4:
                self.statustext("EKF3 IMU0 is using GPS", 6)
                self.send_message(mv.MSG_HOME_POSITION)

    # ------------------------------------------------------------------ inbound
    def handle(self, msg) -> None:  # type: ignore[no-untyped-def]
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.type == MAV.MAV_TYPE_GCS:
            self.gcs_seen = self.now()
            return
        target = getattr(msg, "target_system", None)
        if target not in (self.sysid, 0):
            return
        if self.mission is not None and self.mission.handle(msg):
            return
        if kind == "COMMAND_LONG":
            self.command(msg)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoint(msg)
        elif kind == "SET_MODE":
            self.set_mode_number(int(msg.custom_mode), MAV.MAV_CMD_DO_SET_MODE, ack=False)
        elif kind == "REQUEST_DATA_STREAM" and not self.px4:  # PX4 ignores it
            self.data_stream(int(msg.req_stream_id), int(msg.req_message_rate),
                             int(msg.start_stop))
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            name = name.rstrip("\x00")
            if name in self.params and not self.muted:  # unknown names: no answer (both do so)
                names = sorted(self.params)
                self.conn.mav.param_value_send(name.encode(), float(self.params[name]),
                                               MAV.MAV_PARAM_TYPE_REAL32, len(names),
                                               names.index(name))

    def setpoint(self, msg) -> None:  # type: ignore[no-untyped-def]
        mask = int(msg.type_mask)
        t = self.now()
        if not self.px4 and (self.mode != "GUIDED" or self.landed or not self.armed):
            return  # ArduPilot ignores position targets outside GUIDED and while landed
        if int(msg.coordinate_frame) != MAV.MAV_FRAME_LOCAL_NED:
            self.statustext("SET_POSITION_TARGET_LOCAL_NED coordinate frame unsupported", 2)
            return
        off = np.array([0.0, 0.0, self.rest_z])
        with self.lock:
            self.sp_time = t
            self.sp_pos = np.array([msg.x, msg.y, msg.z]) - off if not mask & 0b111 else None
            self.sp_vel = np.array([msg.vx, msg.vy, msg.vz]) if not mask & 0b111000 else \
                np.zeros(3)
            self.sp_acc = np.array([msg.afx, msg.afy, msg.afz]) if not mask & 0b111000000 else \
                np.zeros(3)
            self.sp_yaw = float(msg.yaw) if not mask & 1024 else None
            self.sp_yaw_rate = float(msg.yaw_rate) if not mask & 2048 else 0.0
            if self.sp_pos is None:
                self.sp_pos = self.p.copy()

    def command(self, msg) -> None:  # type: ignore[no-untyped-def]
        cmd = int(msg.command)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if cmd == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            self.arm_command(cmd, msg.param1 >= 0.5)
        elif cmd == MAV.MAV_CMD_DO_SET_MODE:
            if self.px4:
                main, sub = int(msg.param2), int(msg.param3)
                number = (main << 16) | (sub << 24)
            else:
                number = int(msg.param2)
            self.set_mode_number(number, cmd)
        elif cmd == MAV.MAV_CMD_NAV_TAKEOFF:
            alt = float(msg.param7)
            if not self.px4 and (self.mode != "GUIDED" or not self.armed):
                self.note(f"takeoff refused (mode {self.mode}, armed {self.armed})")
                self.ack(cmd, MAV.MAV_RESULT_FAILED)
                return
            if not self.armed:
                self.ack(cmd, MAV.MAV_RESULT_DENIED)
                return
            self.takeoff_alt = alt
            self.note(f"takeoff to {alt:g} m")
            if self.px4:
                self.mode = "TAKEOFF"
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
        elif cmd in (MAV.MAV_CMD_NAV_LAND, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            self.enter("LAND" if cmd == MAV.MAV_CMD_NAV_LAND else "RTL")
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
        elif cmd == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.ack(cmd, self.set_interval(int(msg.param1), float(msg.param2),
                                            float(msg.param3)))
        elif cmd == MAV.MAV_CMD_REQUEST_MESSAGE:
            mid = int(msg.param1)
            ok = self.available(mid) or (mid == mv.MSG_GIMBAL_MANAGER_INFORMATION
                                         and self.gimbal is not None and self.gimbal.kind == "v2")
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED if ok else
                     MAV.MAV_RESULT_DENIED if self.px4 else MAV.MAV_RESULT_FAILED)
            if ok:
                self.send_message(mid)
        elif cmd in (MAV.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, MAV.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                     MAV.MAV_CMD_DO_MOUNT_CONTROL):
            self.gimbal_command(cmd, msg, src)
        elif cmd in (MAV.MAV_CMD_IMAGE_START_CAPTURE, MAV.MAV_CMD_DO_DIGICAM_CONTROL):
            self.captures += 1
            self.note(f"capture {self.captures}")
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
        else:
            self.ack(cmd, MAV.MAV_RESULT_UNSUPPORTED)

    def arm_command(self, cmd: int, arm: bool) -> None:
        if not arm:
            self.armed = False
            self.note("disarmed")
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
            return
        self.note("arm requested")
        refused = MAV.MAV_RESULT_TEMPORARILY_REJECTED if self.px4 else MAV.MAV_RESULT_FAILED
        if self.opt.deny_arm:
            self.statustext("Arming denied: safety switch engaged")
            self.ack(cmd, MAV.MAV_RESULT_DENIED)
        elif self.px4 and self.mode == "OFFBOARD" and \
                self.now() - self.sp_time > self.params["COM_OF_LOSS_T"]:
            # PX4 takes OFFBOARD while disarmed without a stream, but will not arm in it
            self.statustext("Arming denied: offboard signal lost")
            self.ack(cmd, refused)
        elif not self.ready:
            self.statustext("Preflight Fail: ekf2 missing data" if self.px4 else
                            "PreArm: Need Position Estimate")
            self.ack(cmd, refused)
        elif self.refusals > 0:
            self.refusals -= 1
            self.statustext("Preflight Fail: heading estimate not stable" if self.px4 else
                            "PreArm: AHRS: waiting for home")
            self.ack(cmd, refused)
        else:
            self.armed = True
            self.hold_at = self.p.copy()
            self.vel_int[:] = 0.0
            self.note("armed")
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)

    def gimbal_command(self, cmd: int, msg, src: tuple[int, int]) -> None:  # type: ignore[no-untyped-def]
        g = self.gimbal
        if self.px4 and (g is None or g.kind != "v2"):
            return  # no gimbal module running: PX4 forwards these and nobody ACKs them
        none = MAV.MAV_RESULT_FAILED  # ArduPilot without that mount backend
        if cmd == MAV.MAV_CMD_DO_MOUNT_CONTROL:
            if g is None or g.kind != "mount" or self.px4:
                self.ack(cmd, none)
            elif int(msg.param7) != MAV.MAV_MOUNT_MODE_MAVLINK_TARGETING or abs(msg.param1) > 90:
                self.ack(cmd, MAV.MAV_RESULT_FAILED)
            else:
                g.aim(float(msg.param1))
                self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
            return
        if g is None or g.kind != "v2":
            self.ack(cmd, none)
            return
        if cmd == MAV.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE:
            sysid, compid = int(msg.param1), int(msg.param2)
            if sysid >= 0 and compid >= 0:
                g.primary = (sysid, compid)
            elif sysid == -3 and g.primary == src:
                g.primary = (0, 0)
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
            return
        if self.px4 and g.primary != src:  # PX4's gimbal manager: primary control only
            self.ack(cmd, MAV.MAV_RESULT_DENIED)
            return
        if math.isnan(msg.param1) or (not self.px4 and math.isnan(msg.param2)):
            self.ack(cmd, MAV.MAV_RESULT_FAILED)
            return
        g.aim(float(msg.param1))
        self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)

    def set_mode_number(self, number: int, cmd: int, ack: bool = True) -> None:
        name = mv.mode_name(self.autopilot, number)
        known = mv.PX4_MODES if self.px4 else mv.ARDU_MODES
        if name not in known:
            if ack:
                self.ack(cmd, MAV.MAV_RESULT_UNSUPPORTED)
            return
        if name in ("OFFBOARD", "GUIDED", "LOITER", "RTL") and not self.ready:
            self.statustext(f"Mode change to {name} failed: requires position")
            if ack:
                self.ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED if self.px4 else
                         MAV.MAV_RESULT_FAILED)
            return
        if self.px4 and name == "OFFBOARD" and self.armed and \
                self.now() - self.sp_time > self.params["COM_OF_LOSS_T"]:
            self.statustext("Switching to Offboard rejected: no offboard signal")
            self.note("offboard refused: no setpoint stream")
            if ack:
                self.ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED)
            return
        self.enter(name)
        if ack:
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)

    def enter(self, name: str) -> None:
        if name != self.mode:
            self.note(f"mode {name}")
            # the true pose when a mode was first entered: local NED x, y, z (m), yaw (rad)
            self.at_mode.setdefault(name, (*self.local, self.yaw))
        self.mode = name
        self.hold_at = self.p.copy()
        self.rtl_stage = 0
        if name == "GUIDED":
            self.sp_pos = None

    # ------------------------------------------------------------------ streams
    def available(self, mid: int) -> bool:
        """A message this vehicle can send now."""
        if mid in (mv.MSG_ATTITUDE, mv.MSG_EXTENDED_SYS_STATE):
            return True
        if mid == mv.MSG_LOCAL_POSITION_NED:
            return self.ready or (self.px4 and self.origin_set)
        if mid == mv.MSG_GPS_GLOBAL_ORIGIN:
            return self.origin_set
        if mid == (mv.MSG_ESTIMATOR_STATUS if self.px4 else mv.MSG_EKF_STATUS_REPORT):
            return True
        if mid == mv.MSG_HOME_POSITION:
            return self.home_set
        if mid == mv.MSG_GIMBAL_DEVICE_ATTITUDE_STATUS:
            return self.gimbal is not None and self.gimbal.kind == "v2"
        if mid == mv.MSG_MOUNT_STATUS:
            return self.gimbal is not None and self.gimbal.kind == "mount"
        return False

    def known(self, mid: int) -> bool:
        """A message id this autopilot has a stream for (sent once it is available)."""
        if mid == mv.MSG_MOUNT_STATUS:
            return not self.px4 and self.gimbal is not None and self.gimbal.kind == "mount"
        return mid in mv.MSG_NAMES

    def set_interval(self, mid: int, interval_us: float, param3: float) -> int:
        if not self.opt.intervals:
            return MAV.MAV_RESULT_UNSUPPORTED
        bad = MAV.MAV_RESULT_FAILED if self.px4 else MAV.MAV_RESULT_DENIED
        if param3 != 0 or not self.known(mid) or (interval_us < 0 and interval_us != -1):
            return bad
        if interval_us == -1:
            self.intervals.pop(mid, None)
        else:
            period = 1.0 if interval_us == 0 else max(interval_us * 1e-6, 1.0 / self.opt.rate)
            self.intervals[mid] = 1.0 / period
        self.note(f"interval {mv.MSG_NAMES.get(mid, mid)} {self.intervals.get(mid, 0):g} Hz")
        return MAV.MAV_RESULT_ACCEPTED

    def data_stream(self, stream: int, rate: int, start: int) -> None:
        mids = [m for m, s in mv.DATA_STREAM_OF.items()
                if (s == stream or stream == MAV.MAV_DATA_STREAM_ALL) and self.known(m)]
        for m in mids:
            if start and rate > 0:
                self.intervals[m] = float(rate)
            else:
                self.intervals.pop(m, None)
        self.note(f"data stream {stream} {rate if start else 0} Hz")

    def send_streams(self) -> None:
        t = self.now()
        for mid, hz in list(self.intervals.items()):
            if hz <= 0 or t < self.due.get(mid, 0.0):
                continue
            self.due[mid] = max(self.due.get(mid, 0.0) + 1.0 / hz, t - 0.5 / hz)
            if self.available(mid):
                self.send_message(mid)

    def send_message(self, mid: int) -> None:
        if self.muted:
            return
        ms = int(self.now() * 1000) & 0xFFFFFFFF
        m = self.conn.mav
        if mid == mv.MSG_LOCAL_POSITION_NED:
            p = np.full(3, np.nan) if self.corrupt else self.local
            m.local_position_ned_send(ms, *p, *self.v)
        elif mid == mv.MSG_ATTITUDE:
            m.attitude_send(ms, 0.0, 0.0, self.yaw, 0.0, 0.0, self.yaw_speed)
        elif mid == mv.MSG_EXTENDED_SYS_STATE:
            st = MAV.MAV_LANDED_STATE_ON_GROUND if self.landed else MAV.MAV_LANDED_STATE_IN_AIR
            m.extended_sys_state_send(0, st)
        elif mid in (mv.MSG_ESTIMATOR_STATUS, mv.MSG_EKF_STATUS_REPORT):
            flags = mv.EKF_USABLE | 16 if self.ready else (1 if self.origin_set else 1024)
            if self.px4 and self.landed:
                flags |= 128  # PX4: const_pos_mode whenever at rest (ekf_helper.cpp)
            if mid == mv.MSG_ESTIMATOR_STATUS:
                m.estimator_status_send(ms * 1000, flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0, 0.5, 0.5)
            else:
                m.ekf_status_report_send(flags, 0.1, 0.1, 0.1, 0.1, 0.0)
        elif mid == mv.MSG_GPS_GLOBAL_ORIGIN:
            lat, lon, alt = self.origin_lla()
            m.gps_global_origin_send(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                     int(round(alt * 1000)))
        elif mid == mv.MSG_HOME_POSITION:
            h = self.home + np.array([0.0, 0.0, self.rest_z])
            lat, lon, alt = self.origin_lla()
            m.home_position_send(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                 int(round((alt - h[2]) * 1000)), *map(float, h),
                                 [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        elif mid == mv.MSG_GIMBAL_DEVICE_ATTITUDE_STATUS and self.gimbal is not None:
            q = [math.cos(self.gimbal.pitch / 2), 0.0, math.sin(self.gimbal.pitch / 2), 0.0]
            m.gimbal_device_attitude_status_send(0, 0, ms, 0, q, 0.0, 0.0, 0.0, 0)
        elif mid == mv.MSG_MOUNT_STATUS and self.gimbal is not None:
            m.mount_status_send(0, 0, int(round(math.degrees(self.gimbal.pitch) * 100)), 0, 0,
                                MAV.MAV_MOUNT_MODE_MAVLINK_TARGETING)
        elif mid == mv.MSG_GIMBAL_MANAGER_INFORMATION and self.gimbal is not None:
            m.gimbal_manager_information_send(ms, 0, 1, 0.0, 0.0, self.gimbal.lo, self.gimbal.hi,
                                              -math.pi, math.pi)

    # ------------------------------------------------------------------ physics
    def goal(self) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, float | None, float]:
        """Target position, velocity and acceleration feed-forward, yaw, yaw rate now."""
        t = self.now()
        zero = np.zeros(3)
        if not self.armed:
            return None, zero, zero, None, 0.0
        mode = self.mode
        if self.mission is not None and mode in ("MISSION", "AUTO"):
            return self.mission.goal()
        if self.px4 and mode == "OFFBOARD":
            if t - self.sp_time > self.params["COM_OF_LOSS_T"]:
                # COM_OBL_RC_ACT 0 (position mode) needs RC; without it PX4 SITL returns
                self.statustext("Failsafe activated: offboard signal lost, returning")
                self.enter("RTL")
                return self.goal()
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
            if self.sp_pos is None or t - self.sp_time > 3.0:
                if self.sp_pos is not None:
                    self.hold_at = self.p.copy()
                    self.sp_pos = None
                    self.note("no target for 3 s: holding")
                return self.hold_at, zero, zero, None, 0.0
            with self.lock:
                return (self.sp_pos, self.sp_vel.copy(), self.sp_acc.copy(), self.sp_yaw,
                        self.sp_yaw_rate)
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
        """PX4's PositionControl: P on position plus the velocity feed-forward, limited; PID on
        velocity plus the acceleration feed-forward, tilt-limited (mc_pos_control)."""
        pr = self.params
        kp = np.array([pr["MPC_XY_P"], pr["MPC_XY_P"], pr["MPC_Z_P"]])
        kv = np.array([pr["MPC_XY_VEL_P_ACC"], pr["MPC_XY_VEL_P_ACC"], pr["MPC_Z_VEL_P_ACC"]])
        ki = np.array([pr["MPC_XY_VEL_I_ACC"], pr["MPC_XY_VEL_I_ACC"], pr["MPC_Z_VEL_I_ACC"]])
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
        acc_sp = kv * err + self.vel_int + aff
        amax = G * math.tan(math.radians(pr["MPC_TILTMAX_AIR"]))
        n = np.linalg.norm(acc_sp[:2])
        if n > amax:
            acc_sp[:2] *= amax / n
        else:
            self.vel_int += ki * err * dt
        acc_sp[2] = float(np.clip(acc_sp[2], -G, G))
        self.acc += (acc_sp - self.acc) * min(1.0, dt / max(self.opt.lag, 1e-6))
        return self.acc

    def step(self, dt: float) -> None:
        if self.gimbal is not None:
            self.gimbal.step(dt)
        goal, vff, aff, yaw_t, yaw_rate = self.goal()
        o = self.opt
        if not self.armed:
            self.v[:] = 0.0
            self.acc[:] = 0.0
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

    # ------------------------------------------------------------------ outbound
    def send_heartbeat(self) -> None:
        if self.muted:
            return
        base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= MAV.MAV_MODE_FLAG_SAFETY_ARMED
        ap = mv.AUTOPILOT_PX4 if self.px4 else mv.AUTOPILOT_ARDUPILOT
        # PX4: UNINIT until the preflight checks pass (commander); ArduPilot: STANDBY on the ground
        state = MAV.MAV_STATE_ACTIVE if self.armed else (
            MAV.MAV_STATE_STANDBY if (self.ready and self.opt.standby) or not self.px4 else
            MAV.MAV_STATE_UNINIT)
        self.conn.mav.heartbeat_send(MAV.MAV_TYPE_QUADROTOR, ap, base, self.custom_mode(), state)

    def poll(self) -> None:
        while True:
            try:
                msg = self.conn.recv_match(blocking=False)
            except OSError:  # nobody listening yet on the ground station's port
                return
            if msg is None:
                return
            if msg.get_type() == "BAD_DATA":
                continue
            self.handle(msg)


class SimFleet:
    """A fleet of simulated vehicles run by one background thread (``start`` / ``stop``)."""

    def __init__(self, vehicles: list[SimSpawn], opt: SimOptions) -> None:
        self.opt = opt
        self.vehicles = {}
        for s in vehicles:
            p = np.array(s.p, dtype=float)
            p[2] = 0.0
            self.vehicles[s.name] = SimVehicle(s.name, s.sysid, s.target, s.opt or opt, p=p,
                                               lla=tuple(s.lla))  # type: ignore[arg-type]
        for v in self.vehicles.values():
            v.home = v.p.copy()
            v.hold_at = v.p.copy()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> SimFleet:
        self._thread = threading.Thread(target=self.run, name="covplan-sim", daemon=True)
        self._thread.start()
        return self

    @property
    def alive(self) -> bool:
        """The fleet's thread is running (it dies only on an error it cannot handle)."""
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        for v in self.vehicles.values():
            v.conn.close()

    def __enter__(self) -> SimFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def run(self) -> None:
        dt = 1.0 / self.opt.rate
        k = 0
        next_t = time.monotonic()
        while not self._stop.is_set():
            for v in self.vehicles.values():
                v.poll()
                v.estimator()
                v.step(dt)
                if v.mission is not None:
                    v.mission.update()
                if k % int(self.opt.rate) == 0:
                    v.send_heartbeat()
                v.send_streams()
            k += 1
            next_t += dt
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()

