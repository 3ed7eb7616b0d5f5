"""A vehicle's pilot: one thread per vehicle that takes it through its phases.

A member: prepared (covplan.fly.prepare), it waits for the fleet (nobody arms before every
vehicle is prepared), arms and takes off (PX4: setpoints, OFFBOARD, arm; ArduPilot: GUIDED,
arm, NAV_TAKEOFF; a command is retried while the autopilot is not ready), flies to its start,
waits for the go, follows the references in force (its setpoint stream sends them), holds
the final poses (triggering the camera) and ends with ``on_finish``. A spare: prepared with
the fleet, on the ground until the supervisor calls it, then takes off where it is, joins
the team and flies as a member. The pilot decides nothing about the others: a failure is
left on its run for the supervisor, and it returns when the supervisor aborts the flight
(:class:`Abort`) or takes its vehicle out of the team.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly.frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu
from covplan.fly.options import Abort, FlightError
from covplan.fly.prepare import Preparation
from covplan.fly.state import Fleet, VehicleRun, hold_ref
from covplan.fly.stream import FF_PARAMS, drag_of, feed_forward, feed_forward_of, rejoin

if TYPE_CHECKING:
    from covplan.fly.reconfigure import Reconfigurer

MAV = mv.MAV
RETRY_RESULTS = (MAV.MAV_RESULT_TEMPORARILY_REJECTED, MAV.MAV_RESULT_FAILED)
REGAIN = 0.8  # a ready member that drifted out of start_tolerance is ready again within this share of it


class Pilot:
    """The pilots of a fleet: ``fly(run)`` is the body of one vehicle's thread."""

    def __init__(self, fleet: Fleet, prep: Preparation, reconf: Reconfigurer) -> None:
        self.fleet = fleet
        self.opt = fleet.opt
        self.prep = prep
        self.reconf = reconf

    def fly(self, run: VehicleRun) -> None:
        """The body of run's pilot thread: a failure is left on run for the supervisor."""
        try:
            self._fly(run)
        except Abort:
            pass
        except BaseException as exc:  # reported by the watchdog
            run.failure = exc

    def _fly(self, run: VehicleRun) -> None:
        if run.role == "spare":
            self._fly_spare(run)
            return
        o = self.opt
        link = run.link
        self.prep.prepare(run, o.ready_timeout)
        self._read_ff(run)
        run.prepared = True
        run.phase = "waiting for the fleet"  # nobody arms before every vehicle has a position
        self._wait_fleet()
        here = link.pos_ned.copy()
        yaw0 = link.yaw_ned
        start_enu, _, start_yaw, _, _, start_pitch = run.reference(float(run.ref["t"][0]),
                                                                   self.fleet.traj.rate)
        start_ned = enu_to_ned(run.frame.to_local(start_enu))
        ground_ned = run.rest_ned if run.rest_ned is not None else here
        # NED z is down: climb to the highest of here, takeoff_altitude above the ground and
        # the start
        climb_z = min(here[2], ground_ned[2] - o.takeoff_altitude, start_ned[2])
        self._take_off(run, here, np.array([here[0], here[1], climb_z]), yaw0, start_pitch)
        self._transit(run, start_ned, float(start_yaw))
        run.phase = "ready"
        # ready only while within the tolerance: the go is given (the clock starts) when
        # every member is within it at once
        while not self.fleet.go.is_set():
            if self.fleet.abort.is_set():
                raise Abort()
            d = float(np.linalg.norm(link.pos_ned - start_ned))
            run.start_distance = d
            if d >= o.start_tolerance and run.phase == "ready":
                run.phase = "transit"
            elif d < o.start_tolerance * REGAIN and run.phase == "transit":
                run.phase = "ready"
            time.sleep(0.01)
        # its references end early: it leaves mid-mission (a planned leave)
        run.ends_early = float(run.ref["t"][-1]) < self.fleet.end - 1e-6
        self._follow(run)

    def _read_ff(self, run: VehicleRun) -> None:
        """PX4: the parameters the stream's feed-forward needs (a vehicle without them, e.g.
        not SIH, simply has no answer for those)."""
        if run.link.autopilot == "px4":
            run.link.read_params(list(FF_PARAMS), 1.0)

    def _wait_fleet(self) -> None:
        """Until every vehicle is prepared; none arms if one was refused (the supervisor
        aborts the flight naming them all)."""
        while not all(r.prepared for r in self.fleet.runs):
            if self.fleet.abort.is_set():
                raise Abort()
            time.sleep(0.02)
        if any(r.refusals for r in self.fleet.runs):
            raise Abort()

    def _take_off(self, run: VehicleRun, here: np.ndarray, climb: np.ndarray, yaw0: float,
                  pitch: float) -> None:
        """Arm and climb from here to climb (local NED m)."""
        o, link = self.opt, run.link
        ground_ned = run.rest_ned if run.rest_ned is not None else here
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
        run.aim(pitch)
        self._wait(lambda: link.pos_ned is not None and abs(link.pos_ned[2] - climb[2]) < 0.15,
                   o.arm_timeout, f"the climb to {ground_ned[2] - climb[2]:.1f} m", run)

    def _transit(self, run: VehicleRun, start_ned: np.ndarray, start_yaw: float) -> None:
        """To the start along a quintic, at most transit_speed and transit_accel, position,
        velocity and acceleration fed forward (the stream's feed-forward: PX4's integrator
        is not left charged with the drag, which would carry an offset into the stream); done
        when within start_tolerance and slower than still_speed for still_time, else a clear
        error after the planned time + start_timeout."""
        o, link = self.opt, run.link
        run.phase = "transit"
        a = link.pos_ned.copy()
        dist = float(np.linalg.norm(start_ned - a))
        t_go = time.monotonic()
        # a quintic's peak speed is 1.875 dist / T and its peak acceleration 5.77 dist / T^2
        dur = max(1.875 * dist / o.transit_speed, math.sqrt(10 / math.sqrt(3) * dist /
                                                            o.transit_accel))
        ff = feed_forward_of(link.autopilot, link.params, drag_of(run, o.drag))
        yaw_start = float(yaw_enu_to_ned(run.frame.yaw_to_local(start_yaw)))
        still_since: float | None = None
        while True:
            if self.fleet.abort.is_set():
                raise Abort()
            now = time.monotonic()
            s = 1.0 if dur <= 0 else min(1.0, (now - t_go) / dur)
            dp, dv, _ = rejoin(a - start_ned, now - t_go, dur)
            _, dv_l, da_l = rejoin(a - start_ned, now - t_go + ff.lead, dur)
            acc = feed_forward(dv_l, da_l, ff) if o.accel_ff else None
            run.target = (start_ned + dp, dv, yaw_start, acc, 0.0)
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
                    f"{run.texts()}")
            time.sleep(0.02)

    def _follow(self, run: VehicleRun) -> None:
        """Stream the references (those in force: a reconfiguration switches them), hold the
        final poses, then on_finish; a vehicle that leaves the team returns at once."""
        o, link = self.opt, run.link
        run.phase = "stream"
        shot = not o.capture
        seen = run.switches
        while True:
            if self.fleet.abort.is_set():
                raise Abort()
            if run.left:
                return
            tm = self.fleet.clock()
            if run.switches != seen:  # new final poses: trigger the camera again there
                seen, shot = run.switches, not o.capture
            if run.ends_early and run.pending is None and tm >= float(run.ref["t"][-1]):
                break  # a planned leave: on_finish when its references end
            if self.reconf.busy or run.pending is not None or tm < self.fleet.end:
                run.phase = "stream"
            elif tm < self.fleet.end + o.hold:
                run.phase = "hold"
                if not shot and tm > self.fleet.end + min(1.0, o.hold / 2):
                    shot = True
                    self._capture(run)
            else:
                break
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

    def _members_done(self) -> bool:
        return all(r.left or r.phase in ("done", "aborted") for r in self.fleet.runs
                   if r.role == "member")

    def _fly_spare(self, run: VehicleRun) -> None:
        """Prepared with the fleet; on the ground until called, then take off where it is,
        hold there and join the team (a join reconfiguration), then fly as a member."""
        o, link = self.opt, run.link
        self.prep.prepare(run, o.ready_timeout)
        self._read_ff(run)
        run.prepared = True
        run.status = "spare"
        run.phase = "spare"
        self._wait_fleet()
        while not run.called:
            if self.fleet.abort.is_set():
                raise Abort()
            if self._members_done():
                run.phase = "done"
                return
            time.sleep(0.02)
        here = link.pos_ned.copy()
        yaw0 = link.yaw_ned
        ground_ned = run.rest_ned if run.rest_ned is not None else here
        climb = np.array([here[0], here[1], min(here[2], ground_ned[2] - o.takeoff_altitude)])
        self._take_off(run, here, climb, yaw0, 0.0)
        yaw_w = float(run.frame.yaw_to_world(yaw_ned_to_enu(yaw0)))
        self._transit(run, climb, yaw_w)
        run.ref = hold_ref(run.frame.to_world(ned_to_enu(climb)), yaw_w, 0.0, self.fleet.clock())
        run.phase = "joining"
        # join a settled team, as the planner's join event does: once the references in force
        # have ended and no other change is being re-planned (its own call aside)
        while self.fleet.clock() < self.fleet.end or self.reconf.pending > 1 or \
                self.reconf.queue.qsize() or any(r.pending is not None for r in self.fleet.runs):
            if self.fleet.abort.is_set():
                raise Abort()
            if run.left:
                return
            time.sleep(0.02)
        if run.left:
            return
        run.join_queued = True
        self.reconf.enqueue(("join", run.name, "spare joins", self.fleet.clock()), count=False)
        while run.joined_at is None:
            if self.fleet.abort.is_set():
                raise Abort()
            if run.left:
                return
            time.sleep(0.01)
        self._follow(run)

    def _wait(self, cond: Callable[[], bool], timeout: float, what: str, run: VehicleRun) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if self.fleet.abort.is_set():
                raise Abort()
            if time.monotonic() > end:
                raise FlightError(f"vehicle '{run.name}': {what} did not happen within "
                                  f"{timeout:g} s{run.texts()}")
            time.sleep(0.02)

    def _command(self, run: VehicleRun, cmd: int, params: tuple[float, ...], what: str,
                 deadline: float) -> None:
        """A command, retried while the autopilot answers TEMPORARILY_REJECTED or FAILED
        (not ready yet) or not at all, until ``deadline``; DENIED or UNSUPPORTED fail."""
        refused = False
        while True:
            if self.fleet.abort.is_set():
                raise Abort()
            res = run.link.command(cmd, params, self.opt.ack_timeout)
            if res == MAV.MAV_RESULT_ACCEPTED:
                if refused:  # its refusal texts are moot now
                    run.resolve_texts()
                return
            refused = True
            if res is not None and res not in RETRY_RESULTS:
                raise FlightError(f"vehicle '{run.name}': {what} {mv.RESULT_NAMES.get(res, res)}"
                                  f"{run.texts()}")
            if time.monotonic() > deadline:
                name = "no answer" if res is None else mv.RESULT_NAMES.get(res, res)
                raise FlightError(f"vehicle '{run.name}': {what} still {name} after "
                                  f"{self.opt.arm_timeout:g} s{run.texts()}")
            time.sleep(0.5)

    def _set_mode(self, run: VehicleRun, name: str, deadline: float) -> None:
        params = mv.mode_command_params(run.link.autopilot, name)
        self._command(run, MAV.MAV_CMD_DO_SET_MODE, params, f"mode {name}", deadline)

