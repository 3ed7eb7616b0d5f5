"""``covplan agent --vehicle``: the agent flies its own vehicle through covplan's fly code.

One :class:`covplan.fly.fly.Flight` of one vehicle: fly's connection, preparation (estimator,
rest pose and frame, limits, gimbal, the start-distance refusal ``fly.max_transit``), takeoff,
transit to the agent's start, the setpoint stream and its log, the watchdog (a lost link, a
tracking error over ``fly.max_error``, a mode taken away), the keep-in box on every setpoint
(planner.bounds) and the signals (SIGINT, SIGTERM, SIGHUP: ``fly.on_abort``). What differs from
``covplan fly`` is where the references come from: the agent's own integration, live
(:mod:`covplan.agent.follow`), written into the run's references as they are planned.

The agent and its flight, each told of the other's end:

- the team integrates only once every member's vehicle is at its start (``ready``);
- the agent ends on purpose (the ground's ``stop``, ``--exit-certified``): the vehicle flies on
  to the end of the planned path, holds ``fly.hold`` s and goes to ``fly.on_finish``;
- the ground's ``remove NAME``: the vehicle is sent to ``fly.on_leave`` where it is;
- the ground's ``abort``, or the agent's integration fails: the flight aborts (``fly.on_abort``);
- the agent cannot hear its team (every peer gone, one of them silently: dead, or silent past
  the liveliness timeout): the vehicle lands where it is (LAND), at once — see the README;
- the flight ends (completed, or aborted: its watchdog): the agent leaves the team (its
  landmarks go to the others by the departure rule).

If the agent process itself dies, nothing streams any more and the autopilot's own
offboard-loss failsafe takes over (PX4: COM_OF_LOSS_T, then COM_OBL_RC_ACT; ArduPilot: the
guided timeout stops it, FS_GCS_ENABLE lands it), see the README.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from covplan.agent.agent import Agent
from covplan.agent.follow import FollowOptions, PathFollower
from covplan.agent.ledger import pack
from covplan.agent.record import ROW
from covplan.errors import InputError
from covplan.fly import _mavlink as mv
from covplan.fly.fly import Flight, FlyOptions, limit_violations, trajectory_demands
from covplan.fly.folder import FlightResult, plain
from covplan.fly.state import VehicleRun
from covplan.mission import Mission
from covplan.smooth.folder import Trajectories

MAV = mv.MAV
FOREVER = 1e9  # s: the mission clock's end while the agent plans (its end is not known)


@dataclass(frozen=True)
class AgentFlyOptions:
    """follow: the references' limits (the mission's smooth section); fly: fly's options (the
    mission's fly section; on_vehicle_loss is always abort: the team's own protocol re-plans);
    clearance m: a planned pose closer than this to a landmark aborts the flight (the
    mission's collision.rho when collision.structure is on, else 0: off); period s between
    two updates of the references. flight_period s between two flight messages (the flight
    log's rows since the last one, the phase and status: what ``covplan watch`` records);
    vehicle_period s between two of them that also carry the vehicle's record (flight.yaml's
    fields). end_wait s the agent, ended on purpose, still waits for its vehicle to finish
    (fly to the path's end, hold, fly.on_finish) before it leaves the team, so that the
    flight's last state is sent."""

    follow: FollowOptions = field(default_factory=FollowOptions)
    fly: FlyOptions = field(default_factory=FlyOptions)
    clearance: float = 0.0
    period: float = 0.05
    flight_period: float = 0.25
    vehicle_period: float = 1.0
    end_wait: float = 120.0


def fly_options(mission: Mission, **overrides: object) -> AgentFlyOptions:
    """An agent's flight options from its mission."""
    s = mission.smooth
    fo = FlyOptions.from_mission(mission.fly, on_vehicle_loss="abort", **overrides)
    clearance = float(mission.collision.rho) if mission.collision.structure else 0.0
    return AgentFlyOptions(FollowOptions(speed=s.speed, accel=s.accel, yaw_rate=s.yaw_rate,
                                         rate=float(fo.stream_rate)),
                           fo, clearance)


def start_ref(p: np.ndarray, u: np.ndarray, rate: float) -> dict[str, np.ndarray]:
    """References holding the start pose over the whole (unknown) mission: two samples, the
    second at FOREVER, so that fly's clock runs until the agent sets its end."""
    yaw = math.atan2(u[1], u[0]) if math.hypot(u[0], u[1]) > 1e-9 else 0.0
    pitch = math.asin(max(-1.0, min(1.0, float(u[2]))))
    two = np.ones(2)
    return {"t": np.array([0.0, FOREVER]), "pos": np.vstack([p, p]).astype(float),
            "vel": np.zeros((2, 3)), "acc": np.zeros((2, 3)), "yaw": yaw * two,
            "yaw_rate": np.zeros(2), "pitch": pitch * two}


class AgentFlight:
    """The flight of agent ``agent``'s vehicle on ``connection`` (``fly()`` blocks)."""

    def __init__(self, agent: Agent, connection: str, opt: AgentFlyOptions,
                 on_status=None) -> None:  # type: ignore[no-untyped-def]
        m, self.agent, self.opt = agent.model, agent, opt
        self.name = agent.names[agent.me]
        mission = agent.mission
        p0, u0 = m.P[m.me].copy(), m.U[m.me].copy()
        rate = opt.follow.rate
        traj = Trajectories(Path(f"agent {self.name}"),
                            {"parameters": {"rate": rate}, "agents": [{"name": self.name}]},
                            {self.name: start_ref(p0, u0, rate)})
        bounds = mission.planner.bounds
        if bounds is not None and not (np.all(p0 >= np.asarray(bounds.min) - 1e-6) and
                                       np.all(p0 <= np.asarray(bounds.max) + 1e-6)):
            raise InputError(f"{mission.source}: agent '{self.name}' starts at {p0.tolist()}, "
                             "outside planner.bounds; refusing to fly it")
        self.flight = Flight(traj, {self.name: connection}, opt.fly, dict(mission.fly.vehicles),
                             mission.geo, bounds, on_status=on_status)
        self.follower = PathFollower(p0, u0, opt.follow)
        self.tree = m.st.lp_tree if opt.clearance > 0 else None
        self.ending = ""  # why the agent ended on purpose: fly to the path's end, then finish
        self.ended = threading.Event()  # the flight has returned
        self.action = ""  # what this process did to its vehicle, for the summary
        self.team_t0: float | None = None  # s of this flight's clock when the team began
        self._sent = 0  # flight log rows sent so far
        self._sent_errors = 0  # tracking errors sent so far
        self._vehicle_at = -math.inf  # when the vehicle's record was last sent (monotonic s)
        self._last_sent = -math.inf  # when the last flight message went (monotonic s)
        self._send_lock = threading.Lock()
        self._final = False
        agent.before_bye = self._before_bye

    @property
    def run(self) -> VehicleRun | None:
        runs = self.flight.fleet.runs
        return runs[0] if runs else None

    def ready(self) -> bool:
        """The vehicle follows its references (at its start, the clock started)."""
        r = self.run
        return r is not None and self.flight.fleet.go.is_set() and r.phase == "stream" \
            and self.flight.fleet.clock() >= 0

    def fly(self) -> FlightResult:
        """The flight, with the thread that feeds it the agent's path and acts on the agent's
        end; then the agent is told that its flight has ended."""
        mon = threading.Thread(target=self._monitor, daemon=True, name="agent-references")
        mon.start()
        try:
            res = self.flight.run()
        finally:
            self.ended.set()
            mon.join(timeout=5)
        if not self.agent.stop.is_set():
            self.agent.stop_reason = f"its flight ended: {res.reason}"
            self.agent.stop.set()
        return res

    # -- the thread beside the flight
    def _monitor(self) -> None:
        fleet, agent = self.flight.fleet, self.agent
        warned = False
        while not self.ended.is_set():
            run = self.run
            if run is not None and run.prepared and not warned:
                warned = True
                self._limits(run)
            with agent.lock:  # taken out of the agent's record (a long flight: no growth)
                new = list(agent.path)
                agent.path.clear()
            if new:
                self.follower.extend(np.array([p for _, p, _ in new]),
                                     np.array([u for _, _, u in new]))
                if self.tree is not None:
                    d, _ = self.tree.query(np.array([p for _, p, _ in new]))
                    if float(np.min(d)) < self.opt.clearance:
                        self.flight.supervisor.abort(
                            f"agent '{self.name}': its plan comes {float(np.min(d)):.2f} m from "
                            f"the structure (collision.rho {self.opt.clearance:g} m)")
            if run is not None and fleet.go.is_set() and run.phase in ("stream", "hold") \
                    and not fleet.abort.is_set() and not run.left:
                tm = fleet.clock()
                run.ref = self.follower.window(max(tm, 0.0))
                if self.ending and fleet.end >= FOREVER and self.follower.caught_up():
                    fleet.end = fleet.clock()  # hold fly.hold s, then fly.on_finish
            self._agent_state(run)
            if agent.started is not None and self.team_t0 is None and fleet.go.is_set():
                self.team_t0 = agent.started - fleet.t0
            if run is not None and time.monotonic() - self._last_sent >= self.opt.flight_period:
                self.send_flight()
            time.sleep(self.opt.period)

    # -- what the ground hears of the flight (covplan watch records it)
    def flight_message(self, run: VehicleRun, final: bool) -> bytes:
        """The flight log's rows since the last message (t s of this flight's clock: the
        watch shifts them by ``t0`` to the team's clock) with the phase and status; every
        vehicle_period s (and in the last one) the vehicle's record as flight.yaml has it."""
        rows = run.rows[self._sent:]
        self._sent += len(rows)
        errors = run.errors[self._sent_errors:]  # the tracking errors fly keeps (streaming)
        self._sent_errors += len(errors)
        a = np.array([[np.nan if x is None else float(x) for x in r] for r in rows],
                     dtype=np.float64).reshape(-1, ROW)
        h: dict = {"i": self.agent.me, "t0": self.team_t0, "phase": run.phase,
                   "status": run.status, "reason": run.reason or None,
                   "left_at": run.left_at, "final": final}
        now = time.monotonic()
        if final or now - self._vehicle_at >= self.opt.vehicle_period:
            self._vehicle_at = now
            h["vehicle"] = vehicle_record(run)
        return pack(h, a.ravel(), np.array(errors, dtype=np.float64))

    def send_flight(self, final: bool = False) -> None:
        run, bus = self.run, self.agent.bus
        if run is None or bus is None:
            return
        with self._send_lock:
            if self._final:
                return
            self._final = final
            self._last_sent = time.monotonic()
            msg = self.flight_message(run, final)
        bus.put(self.agent.key(self.agent.me, "flight"), msg)

    def _before_bye(self) -> None:
        """The agent has ended: wait for its flight to end (end_wait s at most when the agent
        ended on purpose and the vehicle flies on to the path's end; 5 s otherwise, an abort
        being answered), its pose still going out; then the flight's last state. A vehicle
        that left (removed, or the team lost) has its last state already."""
        agent, run = self.agent, self.run
        purpose = bool(self.ending) or not (agent.stop_reason.startswith("abort") or
                                            agent.failure is not None)
        end = time.monotonic() + (self.opt.end_wait if purpose else 5.0)
        while run is not None and not run.left and not self.ended.is_set() and \
                time.monotonic() < end:
            agent.publish_pose()
            self.ended.wait(agent.opt.pose_period)
        if self.ended.is_set():
            time.sleep(2 * self.opt.period)  # the monitor's last pass
        self.send_flight(final=self.ended.is_set() or run is None or run.left)

    def _agent_state(self, run: VehicleRun | None) -> None:
        """What the agent's state asks of the flight."""
        agent, fleet = self.agent, self.flight.fleet
        if fleet.abort.is_set() or self.action:
            return
        if agent.failure is not None:
            self.flight.supervisor.abort(f"agent '{self.name}' failed: {agent.failure}")
            return
        flying = run is not None and run.status == "flying" and not run.left
        if flying and agent.lost_team():
            self._leave(run, "land", "cannot hear the team (every peer gone, one silently)")
            return
        if not agent.stop.is_set():
            return
        why = agent.stop_reason or "stopped"
        if why.startswith("abort"):
            self.flight.supervisor.abort(f"agent '{self.name}': {why}")
        elif why.startswith("remove") and flying:
            self._leave(run, self.opt.fly.on_leave, why)
        elif not self.ending:
            self.ending = why
            if not flying or run.phase not in ("stream", "hold"):
                self.flight.supervisor.abort(f"agent '{self.name}' ended before its vehicle "
                                             f"flew: {why}")

    def _leave(self, run: VehicleRun, action: str, reason: str) -> None:
        """The vehicle out of the flight, sent to ``action`` where it is: no mode is expected
        of it any more (the watchdog would take the change for a loss), the mode command is
        sent while the stream still holds it (no offboard-loss failsafe meanwhile), then its
        setpoints stop."""
        link = run.link
        mode = mv.SAFE_MODE.get(link.autopilot, mv.SAFE_MODE["px4"])[action]
        params = mv.mode_command_params(link.autopilot, mode)
        run.expect_mode = ""
        run.mode_seen = False
        res = None
        for _ in range(3):
            res = link.command(MAV.MAV_CMD_DO_SET_MODE, params, 0.5)
            if res == MAV.MAV_RESULT_ACCEPTED:
                break
        said = mv.RESULT_NAMES.get(res, "no answer") if res is not None else "no answer"
        self.action = f"{mode} ({said})"
        fleet = self.flight.fleet
        run.left, run.left_at, run.status = True, fleet.clock(), "left"
        run.reason = f"{reason}; sent {mode}: {said}"
        run.phase = "left"
        run.target = None
        run.pitch_target = None
        fleet.events.append(f"{fleet.clock():.1f} s: {self.name} left: {run.reason}")
        if res != MAV.MAV_RESULT_ACCEPTED:
            run.warnings.append(f"vehicle '{self.name}': mode {mode} ({action}): {said}")
        self.agent.say(f"{reason}: vehicle sent {mode} ({said})")
        if not self.agent.stop.is_set():
            self.agent.stop_reason = reason
            self.agent.stop.set()

    def _limits(self, run: VehicleRun) -> None:
        """What the references may ask (speed, acceleration, yaw rate of the follower) against
        the vehicle's position controller (fly's check, a warning as in fly)."""
        f = self.opt.follow
        env = {"t": np.zeros(1), "pos": np.zeros((1, 3)), "vel": np.array([[f.speed, 0, 0]]),
               "acc": np.array([[f.accel, 0, 0]]), "yaw": np.zeros(1),
               "yaw_rate": np.array([f.yaw_rate]), "pitch": np.zeros(1)}
        d = trajectory_demands(env)
        d["speed_up"] = d["speed_down"] = f.speed
        d["accel_z"] = f.accel
        bad = limit_violations(run.link.autopilot, run.link.params, d)
        if bad:
            run.violations = bad
            run.warnings.append(f"vehicle '{self.name}': the references may ask more than its "
                                f"position controller allows: {'; '.join(bad)}")


def vehicle_record(run: VehicleRun) -> dict:
    """What flight.yaml records of a vehicle (covplan.fly.folder.flight_files' inputs), as
    sent to the ground: the watch rebuilds the vehicle's run from it."""
    link, fc = run.link, run.frame_choice
    return plain({
        "name": run.name, "role": run.role, "connection": link.conn_str,
        "autopilot": link.autopilot, "battery": link.battery,
        "joined_at": run.joined_at, "final_error": run.final_error,
        "frame": None if fc is None else {
            "source": fc.source, "origin": list(fc.frame.origin), "yaw": fc.frame.yaw,
            "ground_offset": fc.ground_offset},
        "rest_ned": None if run.rest_ned is None else list(run.rest_ned),
        "gimbal": run.gimbal, "gimbal_limits": run.gimbal_limits, "clamped": run.clamped,
        "final_pitch_error": run.final_pitch_error, "captures": list(run.captures),
        "fallback": list(run.fallback), "rerequests": run.rerequests,
        "position_faults": link.gate.faults, "signing_refused": dict(link.signing_refused),
        "warnings": list(run.warnings), "statustexts": list(link.statustexts)}, digits=None)
