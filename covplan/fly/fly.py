"""``covplan fly``: stream the references to every vehicle over MAVLink, watching each link.

Per vehicle, in parallel: wait for its heartbeat, tell PX4 (autopilot 12) from ArduPilot (3),
send a GCS heartbeat at 1 Hz; arm and take off (PX4: stream setpoints > 1 s, OFFBOARD, arm,
climb by setpoints; ArduPilot: GUIDED, arm, MAV_CMD_NAV_TAKEOFF), retrying what the autopilot
rejects while it is not ready (its STATUSTEXTs are kept); climb to at least
``takeoff_altitude``, fly to the trajectory's start; when every vehicle is there, stream the
references on one common clock as SET_POSITION_TARGET_LOCAL_NED (position, velocity, yaw,
optionally acceleration) in each vehicle's local NED frame; hold the final poses for
``hold`` seconds, then ``on_finish``. A vehicle whose references end before the others' (an
agent that leaves mid-mission) goes to ``on_finish`` when they end; one that joins later
waits at its start, in the air, until its references begin.

A watchdog ends the flight for everybody (``on_abort`` to every vehicle) on a lost vehicle
(no heartbeat for ``link_timeout``), a tracking error over ``max_error``, a mode taken away
(by a pilot's RC switch, or the autopilot's own failsafe), a vehicle that refuses to fly, or
Ctrl-C. The log is kept in every case.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from covplan.errors import CovplanError
from covplan.fly import _mavlink as mv
from covplan.fly.frames import enu_to_ned, ned_to_enu, wrap_pi, yaw_enu_to_ned, yaw_ned_to_enu
from covplan.mission import Fly
from covplan.smooth.folder import Trajectories

MAV = mv.MAV
RETRY_RESULTS = (MAV.MAV_RESULT_TEMPORARILY_REJECTED, MAV.MAV_RESULT_FAILED)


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
    for the first heartbeat; arm_timeout s to get a vehicle armed and off the ground;
    ack_timeout s per command; transit_speed m/s to the trajectory start; start_tolerance m;
    finish_timeout s to wait for the final action; accel_ff: send acceleration feed-forward
    (type_mask 2048) instead of position-velocity-yaw (2496); gcs_sysid: our system id;
    max_transit m: a start farther than this from the vehicle is "not reachable" (dry run)."""

    stream_rate: float = Fly.stream_rate  # the mission's fly section holds the defaults
    takeoff_altitude: float = Fly.takeoff_altitude
    link_timeout: float = Fly.link_timeout
    max_error: float = Fly.max_error
    hold: float = Fly.hold
    on_abort: str = Fly.on_abort
    on_finish: str = Fly.on_finish
    connect_timeout: float = 10.0
    arm_timeout: float = 60.0
    ack_timeout: float = 1.0
    transit_speed: float = 1.0
    start_tolerance: float = 0.15
    finish_timeout: float = 30.0
    accel_ff: bool = False
    gcs_sysid: int = 255
    max_transit: float = 100.0

    @classmethod
    def from_mission(cls, fly: Fly, **overrides: object) -> FlyOptions:
        """The options of a mission's fly section (and the fields it does not set)."""
        shared = {f.name: getattr(fly, f.name) for f in dataclasses.fields(cls)
                  if hasattr(fly, f.name)}
        return cls(**{**shared, **overrides})  # type: ignore[arg-type]


class VehicleLink:
    """A MAVLink connection to one vehicle, its reader thread and what it has heard."""

    def __init__(self, name: str, conn: str, gcs_sysid: int) -> None:
        self.name = name
        self.conn_str = conn
        try:
            self.conn = mv.connect(conn, gcs_sysid, MAV.MAV_COMP_ID_MISSIONPLANNER)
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
        self.last_hb = -1.0
        self.pos_ned: np.ndarray | None = None
        self.vel_ned = np.zeros(3)
        self.yaw_ned = 0.0
        self.landed_state = 0
        self.statustexts: list[str] = []
        # further readers of this vehicle's messages (the mission protocol, fly --auto)
        self.listeners: list[Callable[[object], None]] = []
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
                self.last_hb = time.monotonic()
                continue
            if self.sysid is None or src != self.sysid:
                continue  # filtered by system id
            for listen in self.listeners:
                listen(msg)
            if kind == "LOCAL_POSITION_NED":
                self.pos_ned = np.array([msg.x, msg.y, msg.z])
                self.vel_ned = np.array([msg.vx, msg.vy, msg.vz])
            elif kind == "ATTITUDE":
                self.yaw_ned = float(msg.yaw)
            elif kind == "EXTENDED_SYS_STATE":
                self.landed_state = int(msg.landed_state)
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
                 a_ned: np.ndarray | None = None) -> None:
        mask = mv.TYPE_MASK_PVY if a_ned is None else mv.TYPE_MASK_PVAY
        a = np.zeros(3) if a_ned is None else a_ned
        ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        self.send(self.conn.mav.set_position_target_local_ned_send, ms, self.sysid or 1,
                  self.compid, MAV.MAV_FRAME_LOCAL_NED, mask, *map(float, p_ned),
                  *map(float, v_ned), *map(float, a), float(yaw_ned), 0.0)

    def command(self, cmd: int, params: tuple[float, ...], timeout: float) -> int | None:
        """Send COMMAND_LONG and wait for the COMMAND_ACK of that command; None: no answer."""
        p = list(params) + [0.0] * (7 - len(params))
        with self.ack_cv:
            self.acks.pop(cmd, None)
        sent = time.monotonic()
        self.send(self.conn.mav.command_long_send, self.sysid or 1, self.compid, cmd, 0, *p)
        with self.ack_cv:
            while True:
                got = self.acks.get(cmd)
                if got is not None and got[1] >= sent:
                    return got[0]
                left = sent + timeout - time.monotonic()
                if left <= 0:
                    return None
                self.ack_cv.wait(left)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        with contextlib.suppress(Exception):
            self.conn.close()


@dataclass
class VehicleRun:
    """One vehicle's part in a flight: its link, references (mission clock) and state."""

    name: str
    link: VehicleLink
    origin: np.ndarray  # (3,) m, ENU world position of the vehicle's local NED origin
    ref: dict[str, np.ndarray]  # trajectories.csv columns of this agent
    phase: str = "connecting"
    status: str = "not flown"
    reason: str = ""
    target: tuple[np.ndarray, np.ndarray, float, np.ndarray | None] | None = None  # NED
    expect_mode: str = ""
    mode_seen: bool = False  # the vehicle has reported expect_mode: leaving it now is a fault
    error: float = float("nan")
    errors: list[float] = field(default_factory=list)
    rows: list[tuple] = field(default_factory=list)
    failure: BaseException | None = None
    final_error: float = float("nan")  # m, at the end of the hold, before on_finish

    def position_enu(self) -> np.ndarray | None:
        p = self.link.pos_ned
        return None if p is None else ned_to_enu(p) + self.origin


@dataclass
class FlightResult:
    vehicles: list[VehicleRun]
    completed: bool
    reason: str
    rate: float
    dry_run: bool = False
    report: list[dict] = field(default_factory=list)


class Flight:
    """One flight of a fleet. ``run()`` blocks until it ends; see the module docstring."""

    def __init__(self, traj: Trajectories, connections: dict[str, str],
                 origins: dict[str, np.ndarray], opt: FlyOptions,
                 on_status: Callable[[list[VehicleRun]], None] | None = None) -> None:
        missing = [n for n in traj.names if n not in connections]
        if missing:
            raise FlightError(f"no connection for vehicle(s) {', '.join(missing)}: give "
                              "fly.vehicles.<name>.connection in the mission or --vehicle "
                              "NAME=CONNECTION", 2)
        self.traj = traj
        self.connections = connections
        self.origins = origins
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
                                                              np.ndarray, float]:
        """ENU position, velocity, yaw, acceleration of run's references at mission time tm."""
        r = run.ref
        k = int(round((tm - r["t"][0]) * self.traj.rate))
        k = min(max(k, 0), len(r["t"]) - 1)
        moving = 0 <= (tm - r["t"][0]) <= r["t"][-1] - r["t"][0]
        v = r["vel"][k] if moving else np.zeros(3)
        a = r["acc"][k] if moving else np.zeros(3)
        return r["pos"][k], v, float(r["yaw"][k]), a, float(r["yaw_rate"][k])

    def to_ned(self, run: VehicleRun, p: np.ndarray, v: np.ndarray, yaw: float,
               a: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, float, np.ndarray | None]:
        return (enu_to_ned(p - run.origin), enu_to_ned(v), float(yaw_enu_to_ned(yaw)),
                None if a is None else enu_to_ned(a))

    # ------------------------------------------------------------------ threads
    def _stream(self, run: VehicleRun) -> None:
        dt = 1.0 / self.opt.stream_rate
        k = 0
        nxt = time.monotonic()
        while run.phase not in ("done", "aborted"):
            if k % int(max(1, self.opt.stream_rate)) == 0:
                run.link.gcs_heartbeat()
            if run.phase in ("stream", "hold"):
                tm = time.monotonic() - self.t0
                p, v, yaw, a, _ = self.reference(run, tm)
                run.target = self.to_ned(run, p, v, yaw, a if self.opt.accel_ff else None)
                meas = run.position_enu()
                if meas is not None:
                    run.error = float(np.linalg.norm(meas - p))
                    if run.phase == "stream":
                        run.errors.append(run.error)
                    yaw_m = float(yaw_ned_to_enu(run.link.yaw_ned))
                    run.rows.append((round(tm, 4), *p, float(wrap_pi(yaw)), *meas, yaw_m))
            if run.target is not None and not self.abort.is_set():
                run.link.setpoint(*run.target)
            k += 1
            nxt += dt
            time.sleep(max(0.0, nxt - time.monotonic()))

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

    def _fly(self, run: VehicleRun) -> None:
        o = self.opt
        link = run.link
        self._wait(lambda: link.pos_ned is not None, 5.0, "a local position", run)
        here = link.pos_ned.copy()
        yaw0 = link.yaw_ned
        start_enu, _, start_yaw, _, _ = self.reference(run, float(run.ref["t"][0]))
        start_ned = enu_to_ned(start_enu - run.origin)
        # NED z is down: climb to the highest of here, takeoff_altitude and the start
        climb_z = min(here[2], -o.takeoff_altitude, start_ned[2]) if start_ned[2] < 0 else \
            -o.takeoff_altitude
        climb = np.array([here[0], here[1], climb_z])
        deadline = time.monotonic() + o.arm_timeout
        run.phase = "arming"
        if link.autopilot == "px4":
            run.target = (here.copy(), np.zeros(3), yaw0, None)  # the stream PX4 needs first
            time.sleep(1.2)
            run.expect_mode = "OFFBOARD"
            self._set_mode(run, "OFFBOARD", deadline)
            self._command(run, MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arming", deadline)
            run.status = "flying"
            run.phase = "takeoff"
            run.target = (climb, np.zeros(3), yaw0, None)
        else:
            self._set_mode(run, "GUIDED", deadline)
            run.expect_mode = "GUIDED"
            self._command(run, MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arming", deadline)
            run.status = "flying"
            run.phase = "takeoff"
            self._command(run, MAV.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, -climb[2]), "takeoff",
                          deadline)
        self._wait(lambda: link.pos_ned is not None and abs(link.pos_ned[2] - climb[2]) < 0.15,
                   o.arm_timeout, f"the climb to {-climb[2]:.1f} m", run)
        run.phase = "transit"
        a = link.pos_ned.copy()
        dist = float(np.linalg.norm(start_ned - a))
        t_go = time.monotonic()
        dur = dist / o.transit_speed
        yaw_start = float(yaw_enu_to_ned(start_yaw))
        while True:
            if self.abort.is_set():
                raise Abort()
            s = 1.0 if dur <= 0 else min(1.0, (time.monotonic() - t_go) / dur)
            vel = np.zeros(3) if s >= 1.0 or dist == 0 else (start_ned - a) / dur
            run.target = (a + s * (start_ned - a), vel, yaw_start, None)
            if s >= 1.0 and np.linalg.norm(link.pos_ned - start_ned) < o.start_tolerance \
                    and np.linalg.norm(link.vel_ned) < 0.2:
                break
            if time.monotonic() - t_go > dur + 30.0:
                raise FlightError(f"vehicle '{run.name}': did not reach its start within 30 s of "
                                  f"the planned transit{self._texts(run)}")
            time.sleep(0.02)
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
        while not leaves and time.monotonic() - self.t0 < self.end + o.hold:
            if self.abort.is_set():
                raise Abort()
            time.sleep(0.01)
        meas = run.position_enu()
        if meas is not None:
            run.final_error = float(np.linalg.norm(meas - run.ref["pos"][-1]))
        run.phase = "finish"
        run.expect_mode = ""
        run.mode_seen = False
        action = mv.SAFE_MODE.get(link.autopilot, mv.SAFE_MODE["px4"])[o.on_finish]
        self._set_mode(run, action, time.monotonic() + 10.0)
        run.target = None
        if o.on_finish != "hold":
            self._wait(lambda: not link.armed, o.finish_timeout, f"{o.on_finish} and disarm", run)
        run.status = "completed"
        run.phase = "done"

    # ------------------------------------------------------------------ the flight
    def connect(self) -> None:
        for name in self.traj.names:
            link = VehicleLink(name, self.connections[name], self.opt.gcs_sysid)
            origin = np.asarray(self.origins.get(name, np.zeros(3)), dtype=np.float64)
            self.runs.append(VehicleRun(name, link, origin, self.traj.agents[name]))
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
            time.sleep(0.3)  # a few position messages
            report = []
            for run in self.runs:
                pos = run.position_enu()
                start = run.ref["pos"][0]
                dist = None if pos is None else float(np.linalg.norm(start - pos))
                reachable = dist is not None and dist <= self.opt.max_transit and start[2] > 0.2
                report.append({"name": run.name, "connection": run.link.conn_str,
                               "autopilot": run.link.autopilot, "mode": run.link.mode,
                               "armed": run.link.armed,
                               "position": None if pos is None else [round(float(x), 3)
                                                                     for x in pos],
                               "start": [round(float(x), 3) for x in start],
                               "distance_to_start": None if dist is None else round(dist, 3),
                               "reachable": bool(reachable)})
            return FlightResult(self.runs, True, "dry run: nothing armed", self.traj.rate, True,
                                report)
        finally:
            self.close()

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
                if run.expect_mode and run.link.mode == run.expect_mode:
                    run.mode_seen = True
                if run.expect_mode and run.mode_seen and run.phase in (
                        "takeoff", "transit", "ready", "stream", "hold") \
                        and run.link.mode != run.expect_mode:
                    run.reason = f"mode {run.link.mode} taken over {run.expect_mode}"
                    self._abort(f"vehicle '{run.name}' left {run.expect_mode} (now "
                                f"{run.link.mode}){self._texts(run)}")
                    return
                if run.phase == "stream" and run.error > o.max_error:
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
            elif run.status == "not flown":
                run.reason = run.reason or f"not flown: {self.abort_reason}"

    def close(self) -> None:
        for run in self.runs:
            run.link.close()
