"""The team's reconfiguration in flight: when a vehicle leaves (the supervisor) or a spare
joins (its pilot), re-plan the team in the worker process (covplan.fly.replan_worker) while
everybody streams what it has, retime the new references when their switch time was missed,
check them (separation, keep-in box, numbers), then hand them out on the common clock; each
change is recorded for flight.yaml, also when it fails (the team then keeps, and holds, its
references).
"""

from __future__ import annotations

import math
import queue
import threading
import time

import numpy as np

from covplan.errors import CovplanError
from covplan.fly.folder import plain
from covplan.fly.frames import ned_to_enu
from covplan.fly.options import FlightError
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

    def _reconfigure(self, kind: str, name: str, reason: str, t: float) -> None:
        """One team change: re-plan (worker process) while everybody streams what it has,
        retime when the switch time was missed, check, then hand out the new references."""
        o, rate = self.opt, self.fleet.traj.rate
        by = {r.name: r for r in self.fleet.runs}
        assert self.replanner is not None and self.replan is not None
        t_switch = max(t, self.fleet.clock()) + o.reconfigure_lead
        with self.fleet.lock:  # every member before the change (owners' keys), leavers included
            team = [n for n in self.owners if n in by]
        if kind == "join" and by[name].left:
            return
        states = [self._state(by[n], t_switch) for n in team]
        joined = [self._state(by[name], t_switch)] if kind == "join" else []
        # the leaver of this event, and any member lost meanwhile whose own event is queued
        left = [name] if kind == "leave" else []
        owners = {n: np.asarray(v) for n, v in self.owners.items()}
        wall = time.monotonic()
        r = self.replanner.call("reconfigure", owners, states, left, joined, t, t_switch, rate,
                                reason=reason)
        retimed = 0
        while self.fleet.clock() > r.t_switch - o.switch_margin and retimed < 3:
            t2 = self.fleet.clock() + max(o.switch_margin * 2, 0.2)
            r = self.replanner.call("retime", r, [self._state(by[n], t2) for n in r.names],
                                    t2, rate)
            retimed += 1
        wall = time.monotonic() - wall
        problem = self._check(r)
        rec = {"t": round(float(r.t), 3), "t_switch": round(float(r.t_switch), 3),
               "left": list(r.left), "joined": list(r.joined), "reason": r.reason or reason,
               "replan_wall_s": round(float(r.wall_s), 3), "wall_s": round(wall, 3),
               "retimed": retimed, "certificate": plain(r.certificate),
               "cov_before": sig(r.cov_before, 6), "cov_after": sig(r.cov_after, 6),
               "min_separation": sig(r.min_separation, 4), "team": list(r.names),
               "converged": bool(r.converged), "applied": not problem,
               "joined_pose": {s.name: {"position": [sig(x, 6) for x in s.position],
                                        "direction": [sig(x, 6) for x in s.direction]}
                               for s in joined}}
        if problem:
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
                run.pending = (float(r.t_switch), {k: np.asarray(v) for k, v in refs.items()})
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

