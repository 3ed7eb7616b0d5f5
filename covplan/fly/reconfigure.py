"""The team's reconfiguration in flight: when a vehicle leaves (the supervisor) or a spare
joins (its pilot), the team stops along its references (covplan.fly.pause: one time map for
every member, so no pair comes closer than its certified references did) and holds still
there, streaming, while the worker process (covplan.fly.replan_worker) re-plans from the
stop; the new references, which start still at the stop, are checked (separation, keep-in
box, numbers) and handed out on the common clock, from the planned switch time or, when the
re-planning ended later, from then (shifted: a still start fits any time). A re-planning
that was late never makes the references jump ahead. Each change is recorded for
flight.yaml, also when it fails: the team then speeds up again along the references it
stopped from, shifted by the pause.

What the autopilots do meanwhile: they fly the hold setpoints streamed (PX4 stays in
Offboard while setpoints come within COM_OF_LOSS_T; ArduPilot's GUIDED holds its last
target anyway), as they would a pause an operator asked for.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import threading
import time

import numpy as np

from covplan.errors import CovplanError
from covplan.fly.folder import plain
from covplan.fly.frames import ned_to_enu
from covplan.fly.options import FlightError
from covplan.fly.pause import grid, paused, shifted, stop_time, then
from covplan.fly.replan_worker import ReplanContext, Replanner
from covplan.fly.state import Fleet, VehicleRun, ref_at
from covplan.io.folders import sig


class Reconfigurer:
    """The re-planning of a fleet's team. ``pending``: changes queued or running and spares
    called and not joined (nobody finishes meanwhile: ``busy``); ``owners``: the landmark
    indices each member holds (the plan's final assignment at the start)."""

    def __init__(self, fleet: Fleet, replan: ReplanContext | None) -> None:
        self.fleet = fleet
        self.opt = fleet.opt
        self.replan = replan
        self.replanner: Replanner | None = None
        self.owners: dict[str, np.ndarray] = dict(replan.owners) if replan is not None else {}
        self.pending = 0
        self.queue: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None
        self._early: dict[str, bool] = {}  # the stopped members' planned leaves (ends_early)

    @property
    def busy(self) -> bool:
        """A reconfiguration is pending: nobody finishes meanwhile."""
        return self.pending > 0

    def start(self) -> None:
        """Spawn the worker process (warmed up while the fleet connects) when the flight
        re-plans on a loss, and the reconfiguration thread."""
        if self.replan is not None and self.opt.on_vehicle_loss == "reconfigure":
            self.replanner = Replanner(self.replan)
        self._thread = threading.Thread(target=self._worker, daemon=True, name="reconfigure")
        self._thread.start()

    def stop(self) -> None:
        self.queue.put(None)
        if self._thread is not None:
            self._thread.join(timeout=2)
        if self.replanner is not None:
            self.replanner.close()

    def enqueue(self, item: tuple, count: bool = True) -> None:
        """A team change to re-plan: ("leave" | "join", name, reason, t s); count: the team
        waits for it (a spare's join was counted when it was called)."""
        if count:
            self.pending += 1
        self.queue.put(item)

    def _worker(self) -> None:
        """The reconfiguration thread: one team change at a time, until stop()."""
        while True:
            item = self.queue.get()
            if item is None:
                return
            try:
                self._reconfigure(*item)
            except Exception as exc:  # the team keeps (holds) its references; recorded
                kind, name, reason, t = item
                what = f"re-planning after {name} {'joined' if kind == 'join' else 'left'}"
                if self.fleet.abort.is_set() or self.fleet.closing.is_set():
                    msg = f"{what} stopped: the flight ended"
                else:  # one line: covplan's errors say what; anything else names its kind
                    msg = f"{what} failed: " + (str(exc) if isinstance(exc, CovplanError)
                                                else f"{type(exc).__name__}: {exc}")
                self.fleet.events.append(f"{self.fleet.clock():.1f} s: {msg}")
                self.fleet.reconfigurations.append({
                    "t": round(float(t), 3), "t_switch": None,
                    "left": [name] if kind == "leave" else [],
                    "joined": [name] if kind == "join" else [], "reason": reason,
                    "applied": False, "error": msg, "team": list(self.fleet.team)})
                self._join_failed(kind, name, msg)
            finally:
                with self.fleet.lock:
                    self.pending -= 1

    def _state(self, run: VehicleRun, t_switch: float) -> object:
        """run as covplan.fly.replan.MemberState at t_switch: the planner starts it at the pose
        of the references in force then (deterministic: the offline plan's "same state"), the
        new references start on them (position, velocity, yaw, yaw rate, camera pitch); its
        measured velocity is recorded."""
        from covplan.fly.replan import MemberState

        pend = run.pending
        refs = pend[1] if pend is not None and pend[0] <= t_switch + 1e-9 else run.ref
        p, v, yaw, a, w, pitch = ref_at(refs, t_switch, self.fleet.traj.rate)
        u = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw),
                      math.sin(pitch)])
        vel = run.frame.vec_to_world(ned_to_enu(run.link.vel_ned))
        return MemberState(run.name, np.array(p, dtype=float), np.array(vel, dtype=float), u,
                           np.array(p, dtype=float), np.array(v, dtype=float),
                           np.array(a, dtype=float), float(yaw), float(w), float(pitch))

    def _stop(self, team: list[str], t: float) -> tuple[float, float, dict[str, dict]]:
        """The team stops along its references (covplan.fly.pause, one time map for all) from
        the next switch time on: (t_b s, the stop's duration s, the references in force each
        member stopped from, by name), its pending references handed out."""
        o, rate = self.opt, self.fleet.traj.rate
        by = {r.name: r for r in self.fleet.runs}
        with self.fleet.lock:
            runs = [by[n] for n in team if not by[n].left]
            t_b = max(t, self.fleet.clock()) + o.switch_margin
            t_b = max([t_b, *(r.pending[0] for r in runs if r.pending is not None)])
            src = {}
            for r in runs:
                pend = r.pending
                src[r.name] = pend[1] if pend is not None and pend[0] <= t_b + 1e-9 else r.ref
            T = stop_time(list(src.values()), t_b, o.stop_accel, 2.0 / rate)
            self._early = {r.name: r.ends_early for r in runs}
            for r in runs:
                r.pending = (t_b, paused(src[r.name], t_b, T, rate))
                r.ends_early = False  # a planned leave waits for the outcome (resume restores it)
        return t_b, T, src

    def _resume(self, stop: tuple[float, float, dict[str, dict]]) -> None:
        """A re-planning that failed: the team speeds up again along the references it stopped
        from (the same time map), shifted by the pause; the flight's end with them."""
        t_b, T, src = stop
        rate = self.fleet.traj.rate
        by = {r.name: r for r in self.fleet.runs}
        with self.fleet.lock:
            t_go = max(t_b + T, self.fleet.clock() + self.opt.switch_margin)
            for n, refs in src.items():
                run = by[n]
                if not run.left:
                    run.pending = (t_b, paused(refs, t_b, T, rate, t_go))
                    run.ends_early = self._early.get(n, False)
            self.fleet.end += t_go - t_b

    def _reconfigure(self, kind: str, name: str, reason: str, t: float) -> None:
        """One team change: the team stops along its references (it holds there, streaming,
        for as long as the re-planning takes), the worker process re-plans from the stop,
        the new references (still at the stop at their start) are checked and handed out
        on the common clock, from t + reconfigure_lead at the earliest, later when the
        re-planning ended later (they are shifted: starting still, they fit any time)."""
        o, rate = self.opt, self.fleet.traj.rate
        by = {r.name: r for r in self.fleet.runs}
        assert self.replanner is not None and self.replan is not None
        with self.fleet.lock:  # every member before the change (owners' keys), leavers included
            team = [n for n in self.owners if n in by]
        if kind == "join" and by[name].left:
            return
        wall = time.monotonic()
        stop = self._stop(team, t)
        t_still = stop[0] + stop[1]
        # on the stop's sample times (the references' rows stay evenly spaced)
        t_switch = grid(max(t + o.reconfigure_lead, t_still), stop[0], rate)
        try:
            states = [self._state(by[n], t_switch) for n in team]
            joined = [self._state(by[name], t_switch)] if kind == "join" else []
            # the leaver of this event, and any member lost meanwhile whose own event is queued
            left = [name] if kind == "leave" else []
            owners = {n: np.asarray(v) for n, v in self.owners.items()}
            r = self.replanner.call("reconfigure", owners, states, left, joined, t, t_switch,
                                    rate, reason=reason)
        except BaseException:
            self._resume(stop)
            raise
        late = grid(max(0.0, self.fleet.clock() + o.switch_margin - r.t_switch), 0.0, rate)
        if late > 0:  # the team held at its stop meanwhile: its new references start later
            r = dataclasses.replace(r, t_switch=r.t_switch + late, references={
                n: shifted(refs, late) for n, refs in r.references.items()})
        wall = time.monotonic() - wall
        problem = self._check(r)
        rec = {"t": round(float(r.t), 3), "t_switch": round(float(r.t_switch), 3),
               "t_stop": round(float(t_still), 3), "held_s": round(float(late), 3),
               "left": list(r.left), "joined": list(r.joined), "reason": r.reason or reason,
               "replan_wall_s": round(float(r.wall_s), 3), "wall_s": round(wall, 3),
               "certificate": plain(r.certificate),
               "cov_before": sig(r.cov_before, 6), "cov_after": sig(r.cov_after, 6),
               "min_separation": sig(r.min_separation, 4), "team": list(r.names),
               "converged": bool(r.converged), "applied": not problem,
               "joined_pose": {s.name: {"position": [sig(x, 6) for x in s.position],
                                        "direction": [sig(x, 6) for x in s.direction]}
                               for s in joined}}
        if problem:
            self._resume(stop)
            rec["error"] = problem
            self.fleet.reconfigurations.append(rec)
            self.fleet.events.append(f"{self.fleet.clock():.1f} s: new references refused: "
                                     f"{problem}")
            self._join_failed(kind, name, problem)
            return
        with self.fleet.lock:
            for n, refs in r.references.items():
                run = by.get(n)
                if run is None or run.left:
                    continue
                refs = {k: np.asarray(v) for k, v in refs.items()}
                if n in stop[2]:  # its stop, held until the switch, then the new references
                    run.pending = (stop[0], then(paused(stop[2][n], stop[0], stop[1], rate),
                                                 refs, rate))
                else:
                    run.pending = (float(r.t_switch), refs)
                run.ends_early = False
                if run.role == "spare" and n not in self.fleet.team:
                    self.fleet.team.append(n)
                    run.joined_at = float(r.t_switch)
            self.owners = {n: np.asarray(v) for n, v in r.owners.items()}
            self.fleet.end = max(float(refs["t"][-1]) for n, refs in r.references.items()
                                 if n in by and not by[n].left)
        self.fleet.reconfigurations.append(rec)
        who = ", ".join([f"-{n}" for n in r.left] + [f"+{n}" for n in r.joined])
        self.fleet.events.append(f"{self.fleet.clock():.1f} s: team {' '.join(self.fleet.team)} "
                                 f"({who}): new references from {r.t_switch:.1f} s, re-planned "
                                 f"in {wall:.2f} s")

    def _join_failed(self, kind: str, name: str, why: str) -> None:
        """A spare whose join could not be re-planned drops out (the watchdog sends it to
        on_leave); the team flies on without it."""
        run = next((r for r in self.fleet.runs if r.name == name), None)
        if kind == "join" and run is not None and not run.left:
            run.failure = FlightError(f"spare '{name}' could not join: {why}")

    def _check(self, r: object) -> str:
        """What is wrong with a reconfiguration's references ('' when nothing): a pair closer
        than rho, a reference outside planner.bounds or not a number, a jump at the switch."""
        rho = float(self.replan.mission.collision.rho)  # type: ignore[union-attr]
        if r.min_separation < rho - 1e-6:  # type: ignore[attr-defined]
            return f"two vehicles would come {r.min_separation:.2f} m apart (collision.rho " \
                f"{rho:g} m)"  # type: ignore[attr-defined]
        lo = hi = None
        if self.fleet.bounds is not None:
            b = self.fleet.bounds
            lo, hi = np.asarray(b.min, dtype=float), np.asarray(b.max, dtype=float)
        for n, refs in r.references.items():  # type: ignore[attr-defined]
            cols = [np.asarray(refs[k], dtype=float) for k in ("t", "pos", "vel", "acc", "yaw",
                                                               "yaw_rate", "pitch")]
            if not all(np.all(np.isfinite(c)) for c in cols):
                return f"the references of {n} are not all numbers"
            if lo is not None and (np.any(cols[1] < lo - 1e-6) or np.any(cols[1] > hi + 1e-6)):
                return f"the references of {n} leave planner.bounds"
        return ""

