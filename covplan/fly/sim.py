"""``covplan sim``: a simulated fleet of multirotors speaking MAVLink over UDP on 127.0.0.1.

Each vehicle has its own system id and socket and behaves as the real autopilots do where
it matters to `covplan fly`:

- HEARTBEAT at 1 Hz with the autopilot's type and mode fields (PX4: custom main/sub mode;
  ArduPilot Copter: mode number); LOCAL_POSITION_NED and ATTITUDE at 30 Hz;
  EXTENDED_SYS_STATE (landed state) at 2 Hz.
- Arming is refused (COMMAND_ACK TEMPORARILY_REJECTED on PX4, FAILED on ArduPilot, with a
  STATUSTEXT saying why) until an "estimator ready" delay has passed.
- PX4: OFFBOARD is refused without a setpoint stream, and left (to LOITER) when the stream
  stops for more than 1 s. ArduPilot: position targets are ignored outside GUIDED and while
  landed (take off with MAV_CMD_NAV_TAKEOFF); with no target for 3 s the vehicle holds.
- The vehicle follows position + velocity (+ acceleration) + yaw targets with bounded
  acceleration and speed; LAND descends and disarms on the ground; RTL climbs, returns and
  lands.

A vehicle's local NED frame has its origin at the ground under its spawn point. Everything
it is told goes to its ``log``.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly.frames import wrap_pi

MAV = mv.MAV


@dataclass(frozen=True)
class SimOptions:
    """autopilot: px4 | ardupilot. ready_delay: s before arming is accepted. accel: m/s^2 and
    speed: m/s, bounds of the simulated vehicle. yaw_rate: rad/s. deny_arm: answer every
    arm command DENIED (a vehicle whose safety switch is on). rate: Hz of the physics."""

    autopilot: str = "px4"
    ready_delay: float = 1.0
    accel: float = 4.0
    speed: float = 3.0
    yaw_rate: float = 2.0
    deny_arm: bool = False
    rate: float = 100.0
    land_speed: float = 0.8
    rtl_altitude: float = 3.0


@dataclass
class SimVehicle:
    """One simulated multirotor. p, v in its local NED frame (m, m/s); yaw NED (rad)."""

    name: str
    sysid: int
    target: str  # where it sends: "host:port" (a ground station listening with udpin)
    opt: SimOptions
    p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    armed: bool = False
    mode: str = ""
    log: list = field(default_factory=list)
    muted: bool = False  # stop sending (a vehicle whose link dies)

    def __post_init__(self) -> None:
        self.autopilot = self.opt.autopilot
        self.mode = "LOITER" if self.autopilot == "px4" else "STABILIZE"
        self.booted = time.monotonic()
        self.conn = mv.connect(f"udpout:{self.target}", self.sysid, 1)
        self.sp_pos: np.ndarray | None = None
        self.sp_vel = np.zeros(3)
        self.sp_acc = np.zeros(3)
        self.sp_yaw: float | None = None
        self.sp_time = -1e9
        self.hold_at = self.p.copy()
        self.home = self.p.copy()
        self.takeoff_alt: float | None = None
        self.rtl_stage = 0
        self.lock = threading.Lock()
        self.mission: Any = None  # covplan.fly.sim_mission.attach: mission protocol and AUTO

    # ------------------------------------------------------------------ helpers
    @property
    def landed(self) -> bool:
        return self.p[2] >= -0.02 and abs(self.v[2]) < 0.05

    def now(self) -> float:
        return time.monotonic() - self.booted

    def note(self, text: str) -> None:
        self.log.append((round(self.now(), 3), text))

    def statustext(self, text: str, severity: int = 4) -> None:
        if not self.muted:
            self.conn.mav.statustext_send(severity, text.encode()[:50])

    def ack(self, command: int, result: int) -> None:
        if not self.muted:
            self.conn.mav.command_ack_send(command, result)

    def custom_mode(self) -> int:
        if self.autopilot == "px4":
            return mv.px4_custom_mode(self.mode)
        return mv.ARDU_MODES[self.mode]

    # ------------------------------------------------------------------ inbound
    def handle(self, msg) -> None:  # type: ignore[no-untyped-def]
        kind = msg.get_type()
        if self.mission is not None and self.mission.handle(msg):
            return
        if kind == "COMMAND_LONG" and msg.target_system == self.sysid:
            self.command(msg)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED" and msg.target_system == self.sysid:
            self.setpoint(msg)
        elif kind == "SET_MODE" and msg.target_system == self.sysid:
            self.set_mode_number(int(msg.custom_mode), MAV.MAV_CMD_DO_SET_MODE, ack=False)

    def setpoint(self, msg) -> None:  # type: ignore[no-untyped-def]
        mask = int(msg.type_mask)
        t = self.now()
        if self.autopilot == "ardupilot" and (self.mode != "GUIDED" or self.landed
                                              or not self.armed):
            return  # ArduPilot ignores position targets outside GUIDED and while landed
        with self.lock:
            self.sp_time = t
            self.sp_pos = np.array([msg.x, msg.y, msg.z]) if not mask & 0b111 else self.p.copy()
            self.sp_vel = np.array([msg.vx, msg.vy, msg.vz]) if not mask & 0b111000 else \
                np.zeros(3)
            self.sp_acc = np.array([msg.afx, msg.afy, msg.afz]) if not mask & 0b111000000 else \
                np.zeros(3)
            self.sp_yaw = float(msg.yaw) if not mask & 1024 else None

    def command(self, msg) -> None:  # type: ignore[no-untyped-def]
        cmd = int(msg.command)
        if cmd == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 >= 0.5:
                self.note("arm requested")
                if self.opt.deny_arm:
                    self.statustext("Arming denied: safety switch engaged")
                    self.ack(cmd, MAV.MAV_RESULT_DENIED)
                elif self.now() < self.opt.ready_delay:
                    if self.autopilot == "px4":
                        self.statustext("Preflight Fail: ekf2 not ready, waiting for position")
                        self.ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED)
                    else:
                        self.statustext("PreArm: EKF3 waiting for position")
                        self.ack(cmd, MAV.MAV_RESULT_FAILED)
                else:
                    self.armed = True
                    self.hold_at = self.p.copy()
                    self.note("armed")
                    self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
            else:
                self.armed = False
                self.note("disarmed")
                self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
        elif cmd == MAV.MAV_CMD_DO_SET_MODE:
            if self.autopilot == "px4":
                main, sub = int(msg.param2), int(msg.param3)
                number = (main << 16) | (sub << 24)
            else:
                number = int(msg.param2)
            self.set_mode_number(number, cmd)
        elif cmd == MAV.MAV_CMD_NAV_TAKEOFF:
            alt = float(msg.param7)
            if self.autopilot == "ardupilot" and (self.mode != "GUIDED" or not self.armed):
                self.note(f"takeoff refused (mode {self.mode}, armed {self.armed})")
                self.ack(cmd, MAV.MAV_RESULT_FAILED)
                return
            if not self.armed:
                self.ack(cmd, MAV.MAV_RESULT_DENIED)
                return
            self.takeoff_alt = alt
            self.note(f"takeoff to {alt:g} m")
            if self.autopilot == "px4":
                self.mode = "TAKEOFF"
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
        elif cmd in (MAV.MAV_CMD_NAV_LAND, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            name = "LAND" if cmd == MAV.MAV_CMD_NAV_LAND else "RTL"
            self.enter(name)
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
        elif cmd == MAV.MAV_CMD_REQUEST_MESSAGE or cmd == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
        else:
            self.ack(cmd, MAV.MAV_RESULT_UNSUPPORTED)

    def set_mode_number(self, number: int, cmd: int, ack: bool = True) -> None:
        name = mv.mode_name(self.autopilot, number)
        known = mv.PX4_MODES if self.autopilot == "px4" else mv.ARDU_MODES
        if name not in known:
            if ack:
                self.ack(cmd, MAV.MAV_RESULT_UNSUPPORTED)
            return
        if self.autopilot == "px4" and name == "OFFBOARD" and self.now() - self.sp_time > 0.5:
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
        self.mode = name
        self.hold_at = self.p.copy()
        self.rtl_stage = 0
        if name == "GUIDED":
            self.sp_pos = None

    # ------------------------------------------------------------------ physics
    def goal(self) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, float | None]:
        """Target position, velocity and acceleration feed-forward and yaw for this instant."""
        t = self.now()
        if not self.armed:
            return None, np.zeros(3), np.zeros(3), None
        mode = self.mode
        if self.mission is not None and mode in ("MISSION", "AUTO"):
            return self.mission.goal()
        if self.autopilot == "px4" and mode == "OFFBOARD":
            if t - self.sp_time > 1.0:
                self.statustext("Offboard signal lost, switching to hold")
                self.enter("LOITER")
                return self.hold_at, np.zeros(3), np.zeros(3), None
            with self.lock:
                return self.sp_pos, self.sp_vel.copy(), self.sp_acc.copy(), self.sp_yaw
        if mode == "GUIDED":
            if self.takeoff_alt is not None:
                goal = np.array([self.hold_at[0], self.hold_at[1], -self.takeoff_alt])
                if abs(self.p[2] - goal[2]) < 0.05:
                    self.takeoff_alt = None
                    self.hold_at = goal
                return goal, np.zeros(3), np.zeros(3), None
            if self.sp_pos is None or t - self.sp_time > 3.0:
                if self.sp_pos is not None:
                    self.hold_at = self.p.copy()
                    self.sp_pos = None
                    self.note("no target for 3 s: holding")
                return self.hold_at, np.zeros(3), np.zeros(3), None
            with self.lock:
                return self.sp_pos, self.sp_vel.copy(), self.sp_acc.copy(), self.sp_yaw
        if mode == "TAKEOFF":
            goal = np.array([self.hold_at[0], self.hold_at[1], -(self.takeoff_alt or 2.5)])
            if abs(self.p[2] - goal[2]) < 0.05:
                self.enter("LOITER")
            return goal, np.zeros(3), np.zeros(3), None
        if mode == "LAND":
            return None, np.zeros(3), np.zeros(3), None
        if mode == "RTL":
            alt = -max(self.opt.rtl_altitude, -self.p[2])
            if self.rtl_stage == 0:
                goal = np.array([self.p[0], self.p[1], alt])
                if abs(self.p[2] - alt) < 0.1:
                    self.rtl_stage = 1
                return goal, np.zeros(3), np.zeros(3), None
            if self.rtl_stage == 1:
                goal = np.array([self.home[0], self.home[1], self.p[2]])
                if np.linalg.norm(self.p[:2] - self.home[:2]) < 0.1:
                    self.rtl_stage = 2
                return goal, np.zeros(3), np.zeros(3), None
            return None, np.zeros(3), np.zeros(3), None
        return self.hold_at, np.zeros(3), np.zeros(3), None

    def step(self, dt: float) -> None:
        goal, vff, aff, yaw_t = self.goal()
        o = self.opt
        if not self.armed:
            self.v[:] = 0.0
            return
        if goal is None:  # landing: descend at land speed
            a = 3.0 * (np.array([0.0, 0.0, o.land_speed]) - self.v)
        else:
            a = aff + 4.0 * (goal - self.p) + 3.5 * (vff - self.v)
        n = np.linalg.norm(a)
        if n > o.accel:
            a *= o.accel / n
        self.v += a * dt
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
            err = wrap_pi(yaw_t - self.yaw)
            self.yaw = wrap_pi(self.yaw + float(np.clip(err, -o.yaw_rate * dt, o.yaw_rate * dt)))

    # ------------------------------------------------------------------ outbound
    def send_heartbeat(self) -> None:
        if self.muted:
            return
        base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= MAV.MAV_MODE_FLAG_SAFETY_ARMED
        ap = mv.AUTOPILOT_PX4 if self.autopilot == "px4" else mv.AUTOPILOT_ARDUPILOT
        state = MAV.MAV_STATE_ACTIVE if self.armed else MAV.MAV_STATE_STANDBY
        self.conn.mav.heartbeat_send(MAV.MAV_TYPE_QUADROTOR, ap, base, self.custom_mode(), state)

    def send_state(self) -> None:
        if self.muted:
            return
        ms = int(self.now() * 1000) & 0xFFFFFFFF
        self.conn.mav.local_position_ned_send(ms, *self.p, *self.v)
        self.conn.mav.attitude_send(ms, 0.0, 0.0, self.yaw, 0.0, 0.0, 0.0)

    def send_landed_state(self) -> None:
        if self.muted:
            return
        st = MAV.MAV_LANDED_STATE_ON_GROUND if self.landed else MAV.MAV_LANDED_STATE_IN_AIR
        self.conn.mav.extended_sys_state_send(0, st)

    def poll(self) -> None:
        while True:
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                return
            if msg.get_type() == "BAD_DATA":
                continue
            self.handle(msg)


class SimFleet:
    """A fleet of simulated vehicles run by one background thread (``start`` / ``stop``)."""

    def __init__(self, vehicles: list[tuple[str, int, str, np.ndarray]], opt: SimOptions) -> None:
        """vehicles: (name, system id, "host:port" to send to, spawn position local NED)."""
        self.opt = opt
        self.vehicles = {name: SimVehicle(name, sysid, target, opt, p=np.array(p, float))
                         for name, sysid, target, p in vehicles}
        for v in self.vehicles.values():
            v.home = v.p.copy()
            v.hold_at = v.p.copy()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> SimFleet:
        self._thread = threading.Thread(target=self.run, name="covplan-sim", daemon=True)
        self._thread.start()
        return self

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
                v.step(dt)
                if v.mission is not None:
                    v.mission.update()
                if k % int(self.opt.rate) == 0:
                    v.send_heartbeat()
                if k % max(1, int(self.opt.rate / 30)) == 0:
                    v.send_state()
                if k % max(1, int(self.opt.rate / 2)) == 0:
                    v.send_landed_state()
            k += 1
            next_t += dt
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()
