"""``covplan fly``: stream the references to every vehicle over MAVLink, watching each link.

Per vehicle, in parallel:

1. wait for its heartbeat, tell PX4 (autopilot 12) from ArduPilot (3), send a GCS heartbeat
   at 1 Hz; ask for the telemetry ``fly`` reads (MAV_CMD_SET_MESSAGE_INTERVAL; where the
   vehicle answers UNSUPPORTED or not at all, REQUEST_DATA_STREAM), and ask again when a
   stream stops while the heartbeat goes on;
2. wait, up to ``ready_timeout``, for its estimator: a local position (and with a ``geo``
   mission its EKF origin, GPS_GLOBAL_ORIGIN or HOME_POSITION), showing the autopilot's latest
   STATUSTEXT;
3. read where it rests and place its local frame in the world (:func:`vehicle_frame`: a
   mocap ``origin`` wins; else ``geo`` + its EKF origin; else the world's z = 0 is the ground
   under it), read its position controller's limits and find its gimbal; nobody arms until
   every vehicle has come this far;
4. arm and take off (PX4: stream setpoints > 1 s, OFFBOARD, arm, climb by setpoints;
   ArduPilot: GUIDED, arm, MAV_CMD_NAV_TAKEOFF), retrying what the autopilot rejects while it
   is not ready (its "PreArm: ..." / "Preflight Fail: ..." texts are kept);
5. climb to at least ``takeoff_altitude``, fly to the trajectory's start; the start is
   reached when the vehicle has been within ``start_tolerance`` of it and nearly still for
   1 s; when every vehicle is there, stream the references on one common clock as
   SET_POSITION_TARGET_LOCAL_NED (position, velocity, acceleration, yaw and yaw rate) in each
   vehicle's local NED frame, and the camera pitch to its gimbal;
6. hold the final poses for ``hold`` seconds (triggering the camera with ``capture``), then
   ``on_finish``.

A vehicle whose references end before the others' (an agent that leaves mid-mission) goes to
``on_finish`` when they end; one that joins later waits at its start, in the air, until its
references begin.

A watchdog ends the flight for everybody (``on_abort`` to every vehicle) on a lost vehicle
(no heartbeat for ``link_timeout``, or a position that is not a number), a tracking error over
``max_error``, a mode taken away (by a pilot's RC switch, or the autopilot's own failsafe), a
vehicle that refuses to fly, or Ctrl-C. The log is kept in every case.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from covplan.errors import CovplanError
from covplan.fly import _mavlink as mv
from covplan.fly.frames import enu_to_ned, ned_to_enu, wrap_pi, yaw_enu_to_ned, yaw_ned_to_enu
from covplan.io.geo import Geo, LocalFrame, geo_local_frame
from covplan.mission import Bounds, Fly, Vehicle
from covplan.smooth.folder import Trajectories

MAV = mv.MAV
RETRY_RESULTS = (MAV.MAV_RESULT_TEMPORARILY_REJECTED, MAV.MAV_RESULT_FAILED)
G = 9.80665


class FlightError(CovplanError):
    """A flight that could not start, or was aborted (exit 4; 130 after Ctrl-C)."""

    exit_code = 4

    def __init__(self, message: str, exit_code: int = 4) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class Abort(Exception):
    """Raised inside pilot threads when the flight is being aborted."""


@dataclass(frozen=True)
class FlyOptions:
    """stream_rate Hz; takeoff_altitude m (climb to at least this); link_timeout s (no
    heartbeat for this long: the vehicle is lost); max_error m (tracking error that aborts);
    hold s at the final poses; on_abort / on_finish: hold | land | rtl; connect_timeout s
    for the first heartbeat; ready_timeout s for the estimator's local position; arm_timeout s
    to get a vehicle armed and off the ground once it has a position; ack_timeout s per
    command; transit_speed m/s to the trajectory start; start_tolerance m and still_speed m/s:
    the start is reached within this distance and below this speed for still_time s;
    start_timeout s beyond the planned transit time; finish_timeout s to wait for the final
    action; accel_ff: send the acceleration feed-forward (type_mask 0) besides position,
    velocity, yaw and yaw rate (448); gcs_sysid / gcs_compid: our ids; max_transit m: a start
    farther than this from the vehicle is "not reachable" (dry run); telemetry_rate Hz of the
    attitude and local position asked for; gimbal_rate Hz of the gimbal commands; capture:
    trigger each camera once during the hold; ground_tolerance m; dry_wait s the dry run waits
    for positions; rerequest_after s: a stream silent this long (heartbeat alive) is asked for
    again."""

    stream_rate: float = Fly.stream_rate  # the mission's fly section holds the defaults
    takeoff_altitude: float = Fly.takeoff_altitude
    link_timeout: float = Fly.link_timeout
    max_error: float = Fly.max_error
    hold: float = Fly.hold
    on_abort: str = Fly.on_abort
    on_finish: str = Fly.on_finish
    ready_timeout: float = Fly.ready_timeout
    start_tolerance: float = Fly.start_tolerance
    start_timeout: float = Fly.start_timeout
    capture: bool = Fly.capture
    ground_tolerance: float = Fly.ground_tolerance
    still_speed: float = Fly.still_speed
    connect_timeout: float = 10.0
    arm_timeout: float = 60.0
    ack_timeout: float = 1.0
    transit_speed: float = 1.0
    still_time: float = 1.0
    finish_timeout: float = 30.0
    accel_ff: bool = True
    gcs_sysid: int = 255
    gcs_compid: int = MAV.MAV_COMP_ID_MISSIONPLANNER
    max_transit: float = 100.0
    telemetry_rate: float = 50.0
    gimbal_rate: float = 10.0
    dry_wait: float = 3.0
    rerequest_after: float = 2.0

    @classmethod
    def from_mission(cls, fly: Fly, **overrides: object) -> FlyOptions:
        """The options of a mission's fly section (and the fields it does not set)."""
        shared = {f.name: getattr(fly, f.name) for f in dataclasses.fields(cls)
                  if hasattr(fly, f.name)}
        return cls(**{**shared, **overrides})  # type: ignore[arg-type]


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


# ---------------------------------------------------------------------------- pure helpers


@dataclass(frozen=True)
class FrameChoice:
    """How a vehicle's local frame sits in the world: ``frame``; ``source``: origin | geo |
    ground | none; ``ground_offset`` m added to the frame's origin z to put the ground under
    the resting vehicle at z = 0 (0 when not aligned); ``warning``: a disagreement to report."""

    frame: LocalFrame
    source: str
    ground_offset: float = 0.0
    warning: str = ""


def vehicle_frame(name: str, rest_ned: np.ndarray, spec: Vehicle | None, geo: Geo | None,
                  origin_lla: tuple[float, float, float] | None, in_air: bool,
                  tolerance: float) -> FrameChoice:
    """The local frame of a vehicle resting at ``rest_ned`` (m, its local NED frame).

    A mocap ``origin`` wins (pure offset); with ``geo`` the frame comes from the vehicle's EKF
    origin (rotation + offset) and, with ground alignment, its z from the rest height (a GPS
    altitude is worse than the ground), the disagreement between both beyond ``tolerance``
    being reported; without geo, the world's z = 0 is the ground under the vehicle."""
    ground = spec.ground if spec is not None else "auto"
    if spec is not None and spec.origin is not None:
        return FrameChoice(LocalFrame(tuple(float(x) for x in spec.origin)), "origin")
    rest_enu = ned_to_enu(rest_ned)
    if geo is not None and origin_lla is not None:
        frame = geo_local_frame(geo, origin_lla)
        rest_world = frame.to_world(rest_enu)
        if ground == "none" or in_air:
            return FrameChoice(frame, "geo")
        dz = -float(rest_world[2])
        warn = "" if abs(dz) <= tolerance else (
            f"vehicle '{name}': its EKF origin's altitude puts it {rest_world[2]:+.2f} m above "
            f"the world's ground where it rests (ground_tolerance {tolerance:g} m); flying with "
            "the ground under it at z = 0")
        o = frame.origin
        return FrameChoice(LocalFrame((o[0], o[1], o[2] + dz), frame.yaw), "geo", dz, warn)
    if ground == "none" or in_air:
        return FrameChoice(LocalFrame(), "none")
    dz = -float(rest_enu[2])
    return FrameChoice(LocalFrame((0.0, 0.0, dz)), "ground", dz)


def trajectory_demands(ref: dict[str, np.ndarray]) -> dict[str, float]:
    """The largest horizontal speed, climb and descent speed (m/s), horizontal and vertical
    acceleration (m/s^2) and yaw rate (rad/s) a trajectory asks for."""
    v, a = ref["vel"], ref["acc"]
    return {"speed_xy": float(np.linalg.norm(v[:, :2], axis=1).max(initial=0.0)),
            "speed_up": float(max(v[:, 2].max(initial=0.0), 0.0)),
            "speed_down": float(max(-v[:, 2].min(initial=0.0), 0.0)),
            "accel_xy": float(np.linalg.norm(a[:, :2], axis=1).max(initial=0.0)),
            "accel_z": float(np.abs(a[:, 2]).max(initial=0.0)),
            "yaw_rate": float(np.abs(ref["yaw_rate"]).max(initial=0.0))}


def limit_violations(autopilot: str, params: dict[str, float],
                     demands: dict[str, float]) -> list[str]:
    """What a trajectory asks beyond the limits the vehicle's parameters give (readable)."""
    out = []
    for key, (pname, scale) in mv.LIMIT_PARAMS.get(autopilot, {}).items():
        if pname not in params:
            continue
        raw = params[pname]
        if key == "tilt":
            lim, want, what, unit = G * math.tan(math.radians(raw)), demands["accel_xy"], \
                "horizontal acceleration", "m/s^2"
            shown = f"{pname} {raw:g} deg -> {lim:.2f} {unit}"
        elif key == "yaw_rate":
            lim, want, what, unit = math.radians(raw), demands["yaw_rate"], "yaw rate", "rad/s"
            shown = f"{pname} {raw:g} deg/s"
        else:
            lim, want = raw * scale, demands[key]
            what = {"speed_xy": "horizontal speed", "speed_up": "climb speed",
                    "speed_down": "descent speed", "accel_xy": "horizontal acceleration",
                    "accel_z": "vertical acceleration"}[key]
            unit = "m/s^2" if key.startswith("accel") else "m/s"
            shown = f"{pname} {raw:g}"
        if want > lim * (1 + 1e-6):
            out.append(f"{what} {want:.2f} {unit} > {shown}")
    return out


def bounds_violation(traj: Trajectories, bounds: Bounds | None) -> str:
    """The first reference outside the planner's keep-in box, described; '' when none."""
    if bounds is None:
        return ""
    lo, hi = np.asarray(bounds.min, dtype=float), np.asarray(bounds.max, dtype=float)
    for name, r in traj.agents.items():
        bad = np.nonzero(((r["pos"] < lo - 1e-6) | (r["pos"] > hi + 1e-6)).any(axis=1))[0]
        if len(bad):
            k = int(bad[0])
            p = r["pos"][k]
            return (f"agent '{name}' at t = {r['t'][k]:.3f} s is at ({p[0]:.3f}, {p[1]:.3f}, "
                    f"{p[2]:.3f}) m, outside planner.bounds {list(lo)} .. {list(hi)}")
    return ""


# ---------------------------------------------------------------------------- a flight


@dataclass
class VehicleRun:
    """One vehicle's part in a flight: its link, references (mission clock) and state."""

    name: str
    link: VehicleLink
    spec: Vehicle | None
    ref: dict[str, np.ndarray]  # trajectories.csv columns of this agent
    frame: LocalFrame = field(default_factory=LocalFrame)  # local ENU frame in the world
    frame_choice: FrameChoice | None = None
    rest_ned: np.ndarray | None = None
    phase: str = "connecting"
    status: str = "not flown"
    reason: str = ""
    waiting_for: str = ""
    target: tuple | None = None  # NED: position, velocity, yaw, acceleration, yaw rate
    pitch_target: float | None = None  # rad, clamped, for the gimbal
    gimbal: str = "none"  # v2 | mount | none: what is commanded
    gimbal_limits: tuple[float, float] | None = None  # rad
    clamped: int = 0  # gimbal references clamped to the limits
    expect_mode: str = ""
    mode_seen: bool = False  # the vehicle has reported expect_mode: leaving it now is a fault
    error: float = float("nan")
    start_distance: float = float("nan")
    errors: list[float] = field(default_factory=list)
    rows: list[tuple] = field(default_factory=list)
    failure: BaseException | None = None
    final_error: float = float("nan")  # m, at the end of the hold, before on_finish
    final_pitch_error: float = float("nan")  # rad, measured gimbal pitch vs reference
    requested: dict[int, float] = field(default_factory=dict)  # message id -> Hz asked
    fallback: list[str] = field(default_factory=list)  # messages asked by REQUEST_DATA_STREAM
    rerequests: int = 0
    last_request: dict[int, float] = field(default_factory=dict)
    violations: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    captures: list[str] = field(default_factory=list)
    prepared: bool = False  # telemetry, estimator, frame, limits and gimbal done

    def position_enu(self) -> np.ndarray | None:
        p = self.link.pos_ned
        return None if p is None else self.frame.to_world(ned_to_enu(p))

    def to_ned(self, p: np.ndarray, v: np.ndarray, yaw: float, a: np.ndarray | None,
               yaw_rate: float = 0.0) -> tuple:
        f = self.frame
        return (enu_to_ned(f.to_local(p)), enu_to_ned(f.vec_to_local(v)),
                float(yaw_enu_to_ned(f.yaw_to_local(yaw))),
                None if a is None else enu_to_ned(f.vec_to_local(a)), -float(yaw_rate))

    def last_text(self) -> str:
        t = self.link.statustexts
        return t[-1] if t else ""


@dataclass
class FlightResult:
    vehicles: list[VehicleRun]
    completed: bool
    reason: str
    rate: float
    dry_run: bool = False
    report: list[dict] = field(default_factory=list)


class Flight:
    """One flight of a fleet. ``run()`` blocks until it ends; see the module docstring.

    vehicles: the mission's per-vehicle settings (connection, origin, gimbal, ground), by
    agent name; connections override theirs. geo: the mission's anchor; bounds: the planner's
    keep-in box (references outside it are refused before anything is armed)."""

    def __init__(self, traj: Trajectories, connections: dict[str, str], opt: FlyOptions,
                 vehicles: dict[str, Vehicle] | None = None, geo: Geo | None = None,
                 bounds: Bounds | None = None,
                 on_status: Callable[[list[VehicleRun]], None] | None = None) -> None:
        missing = [n for n in traj.names if n not in connections]
        if missing:
            raise FlightError(f"no connection for vehicle(s) {', '.join(missing)}: give "
                              "fly.vehicles.<name>.connection in the mission or --vehicle "
                              "NAME=CONNECTION", 2)
        bad = bounds_violation(traj, bounds)
        if bad:
            raise FlightError(f"{traj.folder / 'trajectories.csv'}: {bad}; refusing to fly it", 2)
        self.traj = traj
        self.connections = connections
        self.vehicles = vehicles or {}
        self.geo = geo
        self.opt = opt
        self.on_status = on_status
        self.abort = threading.Event()
        self.go = threading.Event()
        self.t0 = 0.0
        self.runs: list[VehicleRun] = []
        self.end = max(float(a["t"][-1]) for a in traj.agents.values())
        self.abort_reason = ""

    # ------------------------------------------------------------------ references
    def reference(self, run: VehicleRun, tm: float) -> tuple[np.ndarray, np.ndarray, float,
                                                              np.ndarray, float, float]:
        """ENU position, velocity, yaw, acceleration, yaw rate and camera pitch of run's
        references at mission time tm."""
        r = run.ref
        k = int(round((tm - r["t"][0]) * self.traj.rate))
        k = min(max(k, 0), len(r["t"]) - 1)
        moving = 0 <= (tm - r["t"][0]) <= r["t"][-1] - r["t"][0]
        v = r["vel"][k] if moving else np.zeros(3)
        a = r["acc"][k] if moving else np.zeros(3)
        w = float(r["yaw_rate"][k]) if moving else 0.0
        return r["pos"][k], v, float(r["yaw"][k]), a, w, float(r["pitch"][k])

    def aim(self, run: VehicleRun, pitch: float) -> None:
        """The gimbal's pitch target (rad), clamped to the gimbal's own limits."""
        if run.gimbal == "none":
            return
        lim = run.gimbal_limits
        if lim is not None and not lim[0] - 1e-9 <= pitch <= lim[1] + 1e-9:
            run.clamped += 1
            pitch = min(max(pitch, lim[0]), lim[1])
        run.pitch_target = pitch

    # ------------------------------------------------------------------ threads
    def _stream(self, run: VehicleRun) -> None:
        dt = 1.0 / self.opt.stream_rate
        k = 0
        nxt = time.monotonic()
        every_s = int(max(1, self.opt.stream_rate))
        gimbal_every = int(max(1, round(self.opt.stream_rate / self.opt.gimbal_rate)))
        while run.phase not in ("done", "aborted"):
            if k % every_s == 0:
                run.link.gcs_heartbeat()
                self._rerequest(run)
            if run.phase in ("stream", "hold"):
                tm = time.monotonic() - self.t0
                p, v, yaw, a, w, pitch = self.reference(run, tm)
                run.target = run.to_ned(p, v, yaw, a if self.opt.accel_ff else None, w)
                self.aim(run, pitch)
                meas = run.position_enu()
                if meas is not None:
                    run.error = float(np.linalg.norm(meas - p))
                    if run.phase == "stream":
                        run.errors.append(run.error)
                    yaw_m = float(wrap_pi(run.frame.yaw_to_world(yaw_ned_to_enu(run.link.yaw_ned))))
                    run.rows.append((round(tm, 4), *p, float(wrap_pi(yaw)), pitch, *meas, yaw_m,
                                     run.link.gimbal_pitch))
            if run.target is not None and not self.abort.is_set():
                p_ned, v_ned, yaw_ned, a_ned, w_ned = run.target
                run.link.setpoint(p_ned, v_ned, yaw_ned, a_ned, w_ned)
            if run.pitch_target is not None and k % gimbal_every == 0 and not self.abort.is_set():
                self._gimbal_send(run, run.pitch_target)
            k += 1
            nxt += dt
            time.sleep(max(0.0, nxt - time.monotonic()))

    def _gimbal_send(self, run: VehicleRun, pitch: float) -> None:
        deg = math.degrees(pitch)
        if run.gimbal == "v2":  # pitch, yaw (deg, yaw 0: along the vehicle), rates NaN, flags
            run.link.command_nowait(MAV.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                                    (deg, 0.0, math.nan, math.nan, 0.0, 0.0, 0.0))
        elif run.gimbal == "mount":  # pitch, roll, yaw (deg), ..., mode MAVLINK_TARGETING
            run.link.command_nowait(MAV.MAV_CMD_DO_MOUNT_CONTROL,
                                    (deg, 0.0, 0.0, 0.0, 0.0, 0.0,
                                     float(MAV.MAV_MOUNT_MODE_MAVLINK_TARGETING)))

    def _rerequest(self, run: VehicleRun) -> None:
        """Ask again for a stream that stopped while the heartbeat goes on."""
        link, now = run.link, time.monotonic()
        if link.heartbeat_age() > 1.5:
            return
        for mid, hz in run.requested.items():
            last = link.seen.get(mid)
            if last is None:
                continue  # never sent yet (e.g. no position before the estimator is ready)
            silent = now - last
            if silent > max(self.opt.rerequest_after, 5.0 / hz) and \
                    now - run.last_request.get(mid, 0.0) > self.opt.rerequest_after:
                run.last_request[mid] = now
                run.rerequests += 1
                name = mv.MSG_NAMES.get(mid, str(mid))
                if name in run.fallback and mid in mv.DATA_STREAM_OF:
                    link.request_data_stream(mv.DATA_STREAM_OF[mid], hz)
                else:
                    link.command_nowait(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), 1e6 / hz))

    def _wait(self, cond: Callable[[], bool], timeout: float, what: str, run: VehicleRun) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if self.abort.is_set():
                raise Abort()
            if time.monotonic() > end:
                raise FlightError(f"vehicle '{run.name}': {what} did not happen within "
                                  f"{timeout:g} s{self._texts(run)}")
            time.sleep(0.02)

    def _texts(self, run: VehicleRun) -> str:
        t = run.link.statustexts[-3:]
        return f" (autopilot says: {' | '.join(t)})" if t else ""

    def _command(self, run: VehicleRun, cmd: int, params: tuple[float, ...], what: str,
                 deadline: float) -> None:
        """A command, retried while the autopilot answers TEMPORARILY_REJECTED or FAILED
        (not ready yet) or not at all, until ``deadline``; DENIED or UNSUPPORTED fail."""
        while True:
            if self.abort.is_set():
                raise Abort()
            res = run.link.command(cmd, params, self.opt.ack_timeout)
            if res == MAV.MAV_RESULT_ACCEPTED:
                return
            if res is not None and res not in RETRY_RESULTS:
                raise FlightError(f"vehicle '{run.name}': {what} {mv.RESULT_NAMES.get(res, res)}"
                                  f"{self._texts(run)}")
            if time.monotonic() > deadline:
                name = "no answer" if res is None else mv.RESULT_NAMES.get(res, res)
                raise FlightError(f"vehicle '{run.name}': {what} still {name} after "
                                  f"{self.opt.arm_timeout:g} s{self._texts(run)}")
            time.sleep(0.5)

    def _set_mode(self, run: VehicleRun, name: str, deadline: float) -> None:
        params = mv.mode_command_params(run.link.autopilot, name)
        self._command(run, MAV.MAV_CMD_DO_SET_MODE, params, f"mode {name}", deadline)

    def _pilot(self, run: VehicleRun) -> None:
        try:
            self._fly(run)
        except Abort:
            pass
        except BaseException as exc:  # reported by the watchdog
            run.failure = exc

    # ------------------------------------------------------------------ preparation
    def _telemetry(self, run: VehicleRun) -> None:
        """Ask for every stream fly reads; fall back to REQUEST_DATA_STREAM where the vehicle
        answers UNSUPPORTED or not at all."""
        link, o = run.link, self.opt
        run.phase = "requesting telemetry"
        fast = min(o.telemetry_rate, max(o.stream_rate, 10.0))
        wanted = {mv.MSG_LOCAL_POSITION_NED: fast, mv.MSG_ATTITUDE: fast,
                  mv.MSG_EXTENDED_SYS_STATE: 2.0, mv.MSG_HOME_POSITION: 1.0,
                  mv.MSG_GPS_GLOBAL_ORIGIN: 1.0, mv.MSG_GIMBAL_DEVICE_ATTITUDE_STATUS: 10.0,
                  (mv.MSG_ESTIMATOR_STATUS if link.autopilot == "px4" else
                   mv.MSG_EKF_STATUS_REPORT): 2.0}
        spec = run.spec
        if link.autopilot == "ardupilot" and spec is not None and spec.gimbal == "mount":
            wanted[mv.MSG_MOUNT_STATUS] = wanted.pop(mv.MSG_GIMBAL_DEVICE_ATTITUDE_STATUS)
        streams: dict[int, float] = {}
        for mid, hz in wanted.items():
            res = link.request_interval(mid, hz, o.ack_timeout)
            if res is None:  # UDP may drop a command: once more before falling back
                res = link.request_interval(mid, hz, o.ack_timeout)
            if res == MAV.MAV_RESULT_ACCEPTED:
                run.requested[mid] = hz
            elif res in (None, MAV.MAV_RESULT_UNSUPPORTED) and mid in mv.DATA_STREAM_OF:
                s = mv.DATA_STREAM_OF[mid]
                streams[s] = max(streams.get(s, 0.0), hz)
                run.requested[mid] = hz
                run.fallback.append(mv.MSG_NAMES[mid])
        for s, hz in streams.items():
            link.request_data_stream(s, hz)
        if link.autopilot == "ardupilot" and run.fallback:
            # home and origin have no stream group: ask for them once
            for mid in (mv.MSG_GPS_GLOBAL_ORIGIN, mv.MSG_HOME_POSITION):
                link.command_nowait(MAV.MAV_CMD_REQUEST_MESSAGE, (float(mid),))

    def _waiting_for(self, run: VehicleRun) -> str:
        link = run.link
        if link.last_hb < 0:
            return "heartbeat"
        if link.pos_ned is None:
            return "position (estimator: no LOCAL_POSITION_NED yet)"
        if link.autopilot == "px4" and link.system_status < MAV.MAV_STATE_STANDBY and not (
                link.ekf_good_since is not None and time.monotonic() - link.ekf_good_since > 2.0):
            # PX4 streams its local position before the estimator is usable: wait for its
            # heartbeat's STANDBY (commander's preflight checks pass) or for 2 s of usable
            # ESTIMATOR_STATUS flags (a vehicle left in OFFBOARD without a stream stays UNINIT)
            return "position (estimator not ready: PX4 heartbeat not STANDBY, ESTIMATOR_STATUS " \
                "flags not usable for 2 s)"
        if link.autopilot == "ardupilot" and link.ekf_flags is not None and \
                link.ekf_good_since is None:
            return f"position (EKF_STATUS_REPORT flags {link.ekf_flags:#x} not usable yet)"
        if self.geo is not None and (run.spec is None or run.spec.origin is None) and \
                link.origin_lla is None and link.home_lla is None:
            return "EKF origin (GPS_GLOBAL_ORIGIN / HOME_POSITION)"
        return ""

    def _ready(self, run: VehicleRun, timeout: float, fail: bool = True) -> None:
        run.phase = "waiting for position"
        end = time.monotonic() + timeout
        while True:
            run.waiting_for = self._waiting_for(run)
            if not run.waiting_for:
                break
            if self.abort.is_set():
                raise Abort()
            if time.monotonic() > end:
                if not fail:
                    return
                raise FlightError(f"vehicle '{run.name}': no usable {run.waiting_for} within "
                                  f"fly.ready_timeout = {timeout:g} s{self._texts(run)}")
            time.sleep(0.05)

    def _rest_and_frame(self, run: VehicleRun) -> None:
        """Where the vehicle rests (median of 0.5 s of positions) and its frame in the world."""
        link = run.link
        samples = []
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            if link.pos_ned is not None:
                samples.append(link.pos_ned.copy())
            time.sleep(0.02)
        rest = np.median(np.array(samples), axis=0)
        if not np.all(np.isfinite(rest)):
            raise FlightError(f"vehicle '{run.name}': its local position is not a number "
                              f"({rest.tolist()}){self._texts(run)}")
        run.rest_ned = rest
        origin = link.origin_lla or link.home_lla
        if link.origin_lla is None and link.home_lla is not None and link.home_ned is not None:
            # HOME_POSITION gives the home's WGS84 point and its local position: the origin is
            # that point moved back by the local offset (up only: x, y offsets are small and
            # would need a geodetic step; the home is set where the EKF origin is, near boot)
            h = link.home_lla
            origin = (h[0], h[1], h[2] + float(link.home_ned[2]))
        choice = vehicle_frame(run.name, rest, run.spec, self.geo, origin,
                               link.landed_state == MAV.MAV_LANDED_STATE_IN_AIR,
                               self.opt.ground_tolerance)
        run.frame_choice = choice
        run.frame = choice.frame
        if choice.warning:
            run.warnings.append(choice.warning)

    def _limits(self, run: VehicleRun) -> None:
        names = [p for p, _ in mv.LIMIT_PARAMS.get(run.link.autopilot, {}).values()]
        if run.link.autopilot == "ardupilot":
            names += list(mv.MOUNT_PITCH_PARAMS)
        run.link.read_params(names, 1.0)
        run.violations = limit_violations(run.link.autopilot, run.link.params,
                                          trajectory_demands(run.ref))

    def _find_gimbal(self, run: VehicleRun) -> None:
        link, want = run.link, (run.spec.gimbal if run.spec is not None else "auto")
        if want == "none":
            return
        if want in ("auto", "v2"):
            link.command(MAV.MAV_CMD_REQUEST_MESSAGE, (float(mv.MSG_GIMBAL_MANAGER_INFORMATION),),
                         self.opt.ack_timeout)
            end = time.monotonic() + 0.5
            while link.gimbal_limits is None and time.monotonic() < end:
                time.sleep(0.02)
            if link.gimbal_limits is not None or want == "v2":
                run.gimbal = "v2"
                run.gimbal_limits = link.gimbal_limits
                # take primary control of the gimbal manager (PX4 denies others' commands)
                res = link.command(MAV.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
                                   (float(self.opt.gcs_sysid), float(self.opt.gcs_compid), -1.0,
                                    -1.0, 0.0, 0.0, 0.0), self.opt.ack_timeout)
                if res != MAV.MAV_RESULT_ACCEPTED:
                    run.warnings.append(f"vehicle '{run.name}': gimbal manager configure "
                                        f"{mv.RESULT_NAMES.get(res, 'no answer')}")
                return
        if want == "mount" or (want == "auto" and link.autopilot == "ardupilot"):
            run.gimbal = "mount"
            lo, hi = (link.params.get(n) for n in mv.MOUNT_PITCH_PARAMS)
            if lo is not None and hi is not None:
                run.gimbal_limits = (math.radians(lo), math.radians(hi))
            if mv.MSG_MOUNT_STATUS not in run.requested and \
                    link.request_interval(mv.MSG_MOUNT_STATUS, 10.0, self.opt.ack_timeout) == \
                    MAV.MAV_RESULT_ACCEPTED:  # an older mount reports MOUNT_STATUS instead
                run.requested[mv.MSG_MOUNT_STATUS] = 10.0

    def _prepare(self, run: VehicleRun, ready_timeout: float, fail: bool = True) -> None:
        self._telemetry(run)
        self._ready(run, ready_timeout, fail)
        if run.waiting_for:
            return
        run.phase = "resting"
        self._limits(run)
        self._rest_and_frame(run)
        self._find_gimbal(run)
        pitches = run.ref["pitch"]
        if run.gimbal != "none" and run.gimbal_limits is not None:
            lo, hi = run.gimbal_limits
            n = int(np.count_nonzero((pitches < lo - 1e-9) | (pitches > hi + 1e-9)))
            if n:
                run.warnings.append(
                    f"vehicle '{run.name}': {n} of {len(pitches)} camera pitch references lie "
                    f"outside its gimbal's limits [{math.degrees(lo):.0f}, "
                    f"{math.degrees(hi):.0f}] deg and will be clamped")
        if run.violations:
            run.warnings.append(f"vehicle '{run.name}': the trajectory asks more than its "
                                f"position controller allows: {'; '.join(run.violations)}")

    # ------------------------------------------------------------------ one vehicle
    def _fly(self, run: VehicleRun) -> None:
        o = self.opt
        link = run.link
        self._prepare(run, o.ready_timeout)
        run.prepared = True
        run.phase = "waiting for the fleet"  # nobody arms before every vehicle has a position
        while not all(r.prepared for r in self.runs):
            if self.abort.is_set():
                raise Abort()
            time.sleep(0.02)
        here = link.pos_ned.copy()
        yaw0 = link.yaw_ned
        start_enu, _, start_yaw, _, _, start_pitch = self.reference(run, float(run.ref["t"][0]))
        start_ned = enu_to_ned(run.frame.to_local(start_enu))
        ground_ned = run.rest_ned if run.rest_ned is not None else here
        # NED z is down: climb to the highest of here, takeoff_altitude above the ground and
        # the start
        climb_z = min(here[2], ground_ned[2] - o.takeoff_altitude, start_ned[2])
        climb = np.array([here[0], here[1], climb_z])
        deadline = time.monotonic() + o.arm_timeout
        run.phase = "arming"
        if link.autopilot == "px4":
            run.target = (here.copy(), np.zeros(3), yaw0, None, 0.0)  # the stream PX4 needs
            time.sleep(1.2)
            run.expect_mode = "OFFBOARD"
            self._set_mode(run, "OFFBOARD", deadline)
            self._command(run, MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arming", deadline)
            run.status = "flying"
            run.phase = "takeoff"
            run.target = (climb, np.zeros(3), yaw0, None, 0.0)
        else:
            self._set_mode(run, "GUIDED", deadline)
            run.expect_mode = "GUIDED"
            self._command(run, MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arming", deadline)
            run.status = "flying"
            run.phase = "takeoff"
            self._command(run, MAV.MAV_CMD_NAV_TAKEOFF,
                          (0, 0, 0, 0, 0, 0, float(ground_ned[2] - climb[2])), "takeoff",
                          deadline)
        self.aim(run, start_pitch)
        self._wait(lambda: link.pos_ned is not None and abs(link.pos_ned[2] - climb[2]) < 0.15,
                   o.arm_timeout, f"the climb to {ground_ned[2] - climb[2]:.1f} m", run)
        self._transit(run, start_ned, float(start_yaw))
        run.phase = "ready"
        while not self.go.is_set():
            if self.abort.is_set():
                raise Abort()
            time.sleep(0.01)
        run.phase = "stream"
        own_end = float(run.ref["t"][-1])
        leaves = own_end < self.end - 1e-6  # its references end early: it leaves mid-mission
        while time.monotonic() - self.t0 < (own_end if leaves else self.end):
            if self.abort.is_set():
                raise Abort()
            time.sleep(0.01)
        run.phase = "hold"
        shot = not o.capture
        while not leaves and time.monotonic() - self.t0 < self.end + o.hold:
            if self.abort.is_set():
                raise Abort()
            if not shot and time.monotonic() - self.t0 > self.end + min(1.0, o.hold / 2):
                shot = True
                self._capture(run)
            time.sleep(0.01)
        meas = run.position_enu()
        if meas is not None:
            run.final_error = float(np.linalg.norm(meas - run.ref["pos"][-1]))
        if run.gimbal != "none" and np.isfinite(link.gimbal_pitch):
            run.final_pitch_error = abs(link.gimbal_pitch - float(run.ref["pitch"][-1]))
        run.phase = "finish"
        run.expect_mode = ""
        run.mode_seen = False
        action = mv.SAFE_MODE.get(link.autopilot, mv.SAFE_MODE["px4"])[o.on_finish]
        self._set_mode(run, action, time.monotonic() + 10.0)
        run.target = None
        run.pitch_target = None
        if o.on_finish != "hold":
            self._wait(lambda: not link.armed, o.finish_timeout, f"{o.on_finish} and disarm", run)
        run.status = "completed"
        run.phase = "done"

    def _transit(self, run: VehicleRun, start_ned: np.ndarray, start_yaw: float) -> None:
        """To the start at transit_speed; done when within start_tolerance and slower than
        still_speed for still_time, else a clear error after the planned time + start_timeout."""
        o, link = self.opt, run.link
        run.phase = "transit"
        a = link.pos_ned.copy()
        dist = float(np.linalg.norm(start_ned - a))
        t_go = time.monotonic()
        dur = dist / o.transit_speed
        yaw_start = float(yaw_enu_to_ned(run.frame.yaw_to_local(start_yaw)))
        still_since: float | None = None
        while True:
            if self.abort.is_set():
                raise Abort()
            now = time.monotonic()
            s = 1.0 if dur <= 0 else min(1.0, (now - t_go) / dur)
            vel = np.zeros(3) if s >= 1.0 or dist == 0 else (start_ned - a) / dur
            run.target = (a + s * (start_ned - a), vel, yaw_start, None, 0.0)
            d = float(np.linalg.norm(link.pos_ned - start_ned))
            run.start_distance = d
            if s >= 1.0 and d < o.start_tolerance and \
                    float(np.linalg.norm(link.vel_ned)) < o.still_speed:
                still_since = now if still_since is None else still_since
                if now - still_since >= o.still_time:
                    return
            else:
                still_since = None
            if now - t_go > dur + o.start_timeout:
                speed = float(np.linalg.norm(link.vel_ned))
                raise FlightError(
                    f"vehicle '{run.name}': did not reach its start: {d:.2f} m away at "
                    f"{speed:.2f} m/s after {now - t_go:.1f} s (fly.start_tolerance "
                    f"{o.start_tolerance:g} m, nearly still for {o.still_time:g} s; planned "
                    f"transit {dur:.1f} s + fly.start_timeout {o.start_timeout:g} s)"
                    f"{self._texts(run)}")
            time.sleep(0.02)

    def _capture(self, run: VehicleRun) -> None:
        link = run.link
        if link.autopilot == "ardupilot":  # DO_DIGICAM_CONTROL param5 = 1: shoot
            cmd, params, name = MAV.MAV_CMD_DO_DIGICAM_CONTROL, (0, 0, 0, 0, 1.0), \
                "DO_DIGICAM_CONTROL"
        else:  # IMAGE_START_CAPTURE: camera id 0 (all), interval 0, 1 image
            cmd, params, name = MAV.MAV_CMD_IMAGE_START_CAPTURE, (0, 0, 1.0), \
                "IMAGE_START_CAPTURE"
        res = link.command(cmd, params, self.opt.ack_timeout)
        run.captures.append(f"{name} {mv.RESULT_NAMES.get(res, 'no answer')}")

    # ------------------------------------------------------------------ the flight
    def connect(self) -> None:
        for name in self.traj.names:
            link = VehicleLink(name, self.connections[name], self.opt.gcs_sysid,
                               self.opt.gcs_compid)
            self.runs.append(VehicleRun(name, link, self.vehicles.get(name), self.traj.agents[name]))
        end = time.monotonic() + self.opt.connect_timeout
        for run in self.runs:
            while run.link.last_hb < 0 and time.monotonic() < end:
                run.link.gcs_heartbeat()
                time.sleep(0.05)
            run.link.wait_heartbeat(0.0)
            run.phase = "connected"

    def dry_run(self) -> FlightResult:
        try:
            self.connect()
            threads = [threading.Thread(target=self._dry_prepare, args=(run,), daemon=True)
                       for run in self.runs]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            report = []
            for run in self.runs:
                if run.failure is not None:
                    raise run.failure
                pos = run.position_enu()
                start = run.ref["pos"][0]
                ok = pos is not None and bool(np.all(np.isfinite(pos)))
                dist = float(np.linalg.norm(start - pos)) if ok else None
                reachable = dist is not None and dist <= self.opt.max_transit and start[2] > 0.2
                fc = run.frame_choice
                report.append({
                    "name": run.name, "connection": run.link.conn_str,
                    "autopilot": run.link.autopilot, "mode": run.link.mode,
                    "armed": run.link.armed,
                    "waiting_for": run.waiting_for or None,
                    "autopilot_says": run.last_text() or None,
                    "position": [round(float(x), 3) for x in pos] if ok else None,
                    "start": [round(float(x), 3) for x in start],
                    "distance_to_start": None if dist is None else round(dist, 3),
                    "reachable": bool(reachable),
                    "frame": None if fc is None else frame_doc(fc),
                    "gimbal": run.gimbal,
                    "gimbal_limits_deg": None if run.gimbal_limits is None else
                    [round(math.degrees(x), 2) for x in run.gimbal_limits],
                    "limits": {k: v for k, v in run.link.params.items()},
                    "exceeds": run.violations, "warnings": run.warnings,
                    "fallback_streams": run.fallback})
            return FlightResult(self.runs, True, "dry run: nothing armed", self.traj.rate, True,
                                report)
        finally:
            self.close()

    def _dry_prepare(self, run: VehicleRun) -> None:
        done = threading.Event()

        def beat() -> None:  # PX4 sends STATUSTEXT only to a link that heard a GCS heartbeat
            while not done.wait(1.0):
                run.link.gcs_heartbeat()

        threading.Thread(target=beat, daemon=True).start()
        try:
            self._prepare(run, self.opt.dry_wait, fail=False)
        except BaseException as exc:  # reported by dry_run
            run.failure = exc
        finally:
            done.set()

    def run(self) -> FlightResult:
        self.connect()
        pilots = []
        streams = []
        try:
            for run in self.runs:
                s = threading.Thread(target=self._stream, args=(run,), daemon=True,
                                     name=f"stream-{run.name}")
                p = threading.Thread(target=self._pilot, args=(run,), daemon=True,
                                     name=f"pilot-{run.name}")
                streams.append(s)
                pilots.append(p)
                s.start()
                p.start()
            self._watch(pilots)
        except KeyboardInterrupt:
            self._abort("interrupted (Ctrl-C)")
        finally:
            if self.abort.is_set():
                self._safe_action()
            for p in pilots:
                p.join(timeout=5)
            for run in self.runs:
                if run.phase != "done":
                    run.phase = "aborted" if self.abort.is_set() else run.phase
            for s in streams:
                s.join(timeout=2)
            self.close()
        completed = not self.abort.is_set() and all(r.status == "completed" for r in self.runs)
        return FlightResult(self.runs, completed, self.abort_reason or "completed",
                            self.traj.rate)

    def _abort(self, reason: str) -> None:
        if not self.abort.is_set():
            self.abort_reason = reason
            self.abort.set()

    def _watch(self, pilots: list[threading.Thread]) -> None:
        o = self.opt
        last_status = 0.0
        flying = ("takeoff", "transit", "ready", "stream", "hold")
        while True:
            now = time.monotonic()
            for run in self.runs:
                if run.failure is not None:
                    self._abort(str(run.failure))
                    run.reason = str(run.failure)
                    return
                age = run.link.heartbeat_age()
                if age > o.link_timeout and run.phase not in ("done",):
                    run.reason = f"lost: no heartbeat for {age:.1f} s"
                    self._abort(f"vehicle '{run.name}' lost (no heartbeat for {age:.1f} s)")
                    return
                p = run.link.pos_ned
                if p is not None and not np.all(np.isfinite(p)) and \
                        run.phase in flying + ("arming", "finish"):
                    run.reason = "lost: position not a number"
                    self._abort(f"vehicle '{run.name}' lost (its local position is not a "
                                f"number: {p.tolist()})")
                    return
                if run.expect_mode and run.link.mode == run.expect_mode:
                    run.mode_seen = True
                if run.expect_mode and run.mode_seen and run.phase in flying \
                        and run.link.mode != run.expect_mode:
                    run.reason = f"mode {run.link.mode} taken over {run.expect_mode}"
                    self._abort(f"vehicle '{run.name}' left {run.expect_mode} (now "
                                f"{run.link.mode}){self._texts(run)}")
                    return
                if run.phase == "stream" and not run.error <= o.max_error \
                        and not math.isnan(run.error):
                    run.reason = f"tracking error {run.error:.2f} m"
                    self._abort(f"vehicle '{run.name}' is {run.error:.2f} m off its reference "
                                f"(max_error {o.max_error:g} m)")
                    return
            if not self.go.is_set() and all(r.phase == "ready" for r in self.runs):
                self.t0 = time.monotonic() + 0.5
                self.go.set()
            if self.on_status is not None and now - last_status > 0.25:
                self.on_status(self.runs)
                last_status = now
            if all(not p.is_alive() for p in pilots):
                if self.on_status is not None:
                    self.on_status(self.runs)
                return
            time.sleep(0.05)

    def _safe_action(self) -> None:
        """on_abort for every vehicle that may be in the air."""
        for run in self.runs:
            if run.status == "completed":
                continue
            if run.status == "flying" or run.link.armed:
                run.status = "aborted"
                run.reason = run.reason or self.abort_reason
                action = mv.SAFE_MODE.get(run.link.autopilot, mv.SAFE_MODE["px4"])[
                    self.opt.on_abort]
                params = mv.mode_command_params(run.link.autopilot, action)
                for _ in range(3):
                    if run.link.command(MAV.MAV_CMD_DO_SET_MODE, params, 0.5) == \
                            MAV.MAV_RESULT_ACCEPTED:
                        break
                run.target = None
                run.pitch_target = None
            elif run.status == "not flown":
                run.reason = run.reason or f"not flown: {self.abort_reason}"

    def close(self) -> None:
        for run in self.runs:
            run.link.close()


def frame_doc(fc: FrameChoice) -> dict:
    """A vehicle's frame as recorded in flight.yaml and the dry run's report."""
    return {"source": fc.source, "origin": [round(float(x), 4) for x in fc.frame.origin],
            "yaw_deg": round(math.degrees(fc.frame.yaw), 4),
            "ground_offset": round(fc.ground_offset, 4)}
