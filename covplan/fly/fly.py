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
(nothing heard from it for ``link_timeout`` while covplan listened and the others' links were heard: a
stall of covplan itself is recorded as one, covplan.fly.stalls; or a position that is not a
number), a tracking error over
``max_error``, a mode taken away (by a pilot's RC switch, or the autopilot's own failsafe), a
vehicle that refuses to fly, or Ctrl-C. The log is kept in every case.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from covplan.fly.folder import FlightResult, dry_report, frame_doc
from covplan.fly.link import VehicleLink, signing_key_of
from covplan.fly.memory import unscanned_memory
from covplan.fly.options import Abort, FlightError, FlyOptions
from covplan.fly.pilot import Pilot
from covplan.fly.prepare import (
    Preparation,
    bounds_violation,
    check_fleet,
    limit_violations,
    trajectory_demands,
    vehicle_frame,
)
from covplan.fly.reconfigure import Reconfigurer
from covplan.fly.replan_worker import ReplanContext, Replanner
from covplan.fly.stalls import frozen_heap
from covplan.fly.state import Fleet, FrameChoice, VehicleRun, hold_ref, ref_at
from covplan.fly.stream import SetpointStream
from covplan.fly.supervisor import Supervisor
from covplan.io.geo import Geo
from covplan.mission import Bounds, Vehicle
from covplan.smooth.folder import Trajectories

__all__ = ["Abort", "Flight", "FlightError", "FlightResult", "FlyOptions", "FrameChoice",
           "ReplanContext", "Replanner", "VehicleLink", "VehicleRun", "bounds_violation",
           "frame_doc", "hold_ref", "limit_violations", "ref_at", "trajectory_demands",
           "vehicle_frame"]


class Flight:
    """One flight of a fleet. ``run()`` blocks until it ends; see the module docstring.

    vehicles: the mission's per-vehicle settings (connection, origin, gimbal, ground), by
    agent name; connections override theirs. geo: the mission's anchor; bounds: the planner's
    keep-in box (references outside it are refused before anything is armed). spares: name ->
    connection of vehicles that are prepared at the start and take off to join the team when
    one leaves (spare_specs: their settings); replan: what on_vehicle_loss = reconfigure
    re-plans with.

    The flight is its parts, sharing the fleet's state (covplan.fly.state.Fleet): per vehicle
    a link (covplan.fly.link), a pilot thread (covplan.fly.pilot, which prepares it first:
    covplan.fly.prepare) and a setpoint stream thread (covplan.fly.stream); for the fleet the
    supervisor (covplan.fly.supervisor, in the calling thread) and the team's re-planning
    (covplan.fly.reconfigure, a thread and a worker process)."""

    pilot_class: type[Pilot] = Pilot  # covplan.fly.auto flies uploaded missions instead
    #: run() is where an interrupt may be raised (before its safe action and clean-up)
    interruptible: bool = False
    #: an interrupt that came before run() could take it: raised as run() starts
    pending_interrupt: KeyboardInterrupt | None = None
    ran: bool = False  # run() has passed its safe action

    def __init__(self, traj: Trajectories, connections: dict[str, str], opt: FlyOptions,
                 vehicles: dict[str, Vehicle] | None = None, geo: Geo | None = None,
                 bounds: Bounds | None = None,
                 on_status: Callable[[list[VehicleRun]], None] | None = None,
                 spares: dict[str, str] | None = None,
                 spare_specs: dict[str, Vehicle] | None = None,
                 replan: ReplanContext | None = None) -> None:
        spares = spares or {}
        check_fleet(traj, connections, opt, bounds, spares, replan)
        self.traj, self.opt = traj, opt
        self.connections, self.vehicles = connections, vehicles or {}
        self.spares, self.spare_specs = spares, spare_specs or {}
        self.fleet = Fleet(traj, opt, geo, bounds)
        self.prep = Preparation(opt, geo, self.fleet.abort)
        self.reconf = Reconfigurer(self.fleet, replan)
        self.pilot = self.pilot_class(self.fleet, self.prep, self.reconf)
        self.stream = SetpointStream(self.fleet, self.prep)
        self.supervisor = Supervisor(self.fleet, self.reconf, on_status)

    @property
    def team(self) -> list[str]:
        """Who flies the mission now."""
        return self.fleet.team

    @property
    def events(self) -> list[str]:
        """What the operator is shown: who left or joined, and why."""
        return self.fleet.events

    @property
    def busy(self) -> bool:
        """A reconfiguration is pending: nobody finishes meanwhile."""
        return self.reconf.busy

    def remove(self, name: str) -> None:
        """The operator takes vehicle ``name`` out of the team (thread-safe; the watchdog acts
        on it: with reconfigure it leaves and is sent to on_leave, with abort the flight ends)."""
        self.supervisor.remove(name)

    def _loss(self, run: VehicleRun) -> tuple[str, str | None, str, str] | None:
        return self.supervisor.loss(run)  # what the supervisor would decide of run now

    def connect(self, fail: bool = True) -> list[str]:
        """A link to every vehicle (the members, then the spares), each heard within
        connect_timeout s; those not heard: one line each (raised as one error unless not
        ``fail``)."""
        runs = self.fleet.runs
        for name in self.traj.names:
            link = VehicleLink(name, self.connections[name], self.opt.gcs_sysid,
                               self.opt.gcs_compid,
                               signing_key_of(self.vehicles.get(name)) or self.opt.signing_key)
            runs.append(VehicleRun(name, link, self.vehicles.get(name), self.traj.agents[name]))
        for name, conn in self.spares.items():
            link = VehicleLink(name, conn, self.opt.gcs_sysid, self.opt.gcs_compid,
                               signing_key_of(self.spare_specs.get(name)) or self.opt.signing_key)
            runs.append(VehicleRun(name, link, self.spare_specs.get(name),
                                   hold_ref(np.zeros(3), 0.0, 0.0, 0.0), role="spare"))
        end = time.monotonic() + self.opt.connect_timeout
        for run in runs:  # every setpoint finite and in planner.bounds, in the run's frame
            run.link.set_bounds(self.fleet.bounds, lambda r=run: r.frame)
        while any(r.link.last_hb < 0 for r in runs) and time.monotonic() < end:
            for run in runs:
                if run.link.last_hb < 0:
                    run.link.gcs_heartbeat()
            time.sleep(0.05)
        missing = []
        for run in runs:
            if run.link.last_hb < 0:
                run.phase = "unreachable"
                try:  # the link says why: a vehicle heard but not signed with our key, or silent
                    run.link.wait_heartbeat(0.0)
                except FlightError as e:
                    missing.append(str(e).replace(" within 0 s", f" within "
                                                  f"{self.opt.connect_timeout:g} s"))
                continue
            try:  # two autopilots on one connection, or two vehicles with one system id
                run.link.check_sources()
            except FlightError as e:
                run.phase = "refused"
                missing.append(str(e))
                continue
            run.phase = "connected"
        if missing and fail:
            raise FlightError("\n  ".join(["not every vehicle answers:", *missing]))
        return missing

    def dry_run(self) -> FlightResult:
        """Connect and prepare every vehicle (for at most dry_wait s), arm nothing: report.
        ``problems`` of the result: one line per vehicle unreachable, not prepared, refused
        or with a start it cannot reach (the CLI exits non-zero on any)."""
        try:
            problems = self.connect(fail=False)
            heard = [r for r in self.fleet.runs if r.link.last_hb >= 0]
            threads = [threading.Thread(target=self._dry_prepare, args=(run,), daemon=True)
                       for run in heard]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            report = []
            for run in self.fleet.runs:
                if run.failure is not None:
                    problems.append(str(run.failure))
                problems += run.refusals
                report.append(dry_report(run, self.opt.max_transit))
            return FlightResult(self.fleet.runs, True, "dry run: nothing armed",
                                self.traj.rate, True, report, problems=problems)
        finally:
            self.close()

    def _dry_prepare(self, run: VehicleRun) -> None:
        done = threading.Event()

        def beat() -> None:  # PX4 sends STATUSTEXT only to a link that heard a GCS heartbeat
            while not done.wait(1.0):
                run.link.gcs_heartbeat()

        threading.Thread(target=beat, daemon=True).start()
        try:
            self.prep.prepare(run, self.opt.dry_wait, fail=False)
        except BaseException as exc:  # reported by dry_run
            run.failure = exc
        finally:
            done.set()

    def run(self) -> FlightResult:
        """Fly: connect, a setpoint stream and a pilot thread per vehicle, supervised until
        every pilot returns or the flight aborts (then the safe action); everything closed.
        What was alive before is frozen meanwhile: no full garbage collection of it holds
        every thread up (covplan.fly.stalls.frozen_heap), and no kernel thread holds the
        process's memory map (covplan.fly.memory.unscanned_memory)."""
        with unscanned_memory(), frozen_heap():
            return self._run()

    def _run(self) -> FlightResult:
        fleet = self.fleet
        pilots = []
        streams = []
        try:
            self.interruptible = True  # a signal handler may raise here (covplan.cli.fly)
            if self.pending_interrupt is not None:
                raise self.pending_interrupt
            self.reconf.start()  # the worker process is spawned and warmed while we connect
            self.connect()
            for run in fleet.runs:
                s = threading.Thread(target=self.stream.run, args=(run,), daemon=True,
                                     name=f"stream-{run.name}")
                p = threading.Thread(target=self.pilot.fly, args=(run,), daemon=True,
                                     name=f"pilot-{run.name}")
                streams.append(s)
                pilots.append(p)
                s.start()
                p.start()
            self.supervisor.watch(pilots)
        except KeyboardInterrupt as exc:  # Ctrl-C, or a signal taken as one (Interrupted)
            self.supervisor.abort(f"interrupted ({getattr(exc, 'what', 'Ctrl-C')})")
        finally:
            self.interruptible = False
            self.ran = True
            if fleet.abort.is_set():
                self.supervisor.safe_action()
            for p in pilots:
                p.join(timeout=5)
            for run in fleet.runs:
                if run.phase != "done" and not run.left:
                    run.phase = "aborted" if fleet.abort.is_set() else run.phase
            fleet.closing.set()
            for s in streams:
                s.join(timeout=2)
            self.reconf.stop()
            self.close()
        members = [r for r in fleet.runs if r.role == "member" or r.joined_at is not None]
        completed = not fleet.abort.is_set() and all(
            r.status in ("completed", "left") for r in members) and \
            any(r.status == "completed" for r in members)
        return FlightResult(fleet.runs, completed, fleet.abort_reason or "completed",
                            self.traj.rate, reconfigurations=fleet.reconfigurations,
                            on_vehicle_loss=self.opt.on_vehicle_loss,
                            stalls=list(self.supervisor.stalls.records))

    def close(self) -> None:
        for run in self.fleet.runs:
            run.link.close()
