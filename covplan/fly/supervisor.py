"""The fleet's supervisor: the one place that decides about the flight as a whole.

Its watchdog (:meth:`Supervisor.watch`, the flight's main thread) takes the operator's
removals, reads each vehicle's failure (left by its pilot) and decides its loss
(nothing heard for ``link_timeout`` while covplan listened and the other links were heard:
covplan's own stalls are measured and logged as such, covplan.fly.stalls; a position that
is not a number, a mode taken away by a pilot or the autopilot, a battery below the
reserve) or its tracking error; it starts the common clock when every member is at its
start. A lost vehicle leaves the team (its setpoints stop, it is sent to ``on_leave`` if it
still listens, the others re-plan, a spare is called) under ``on_vehicle_loss:
reconfigure``; otherwise the flight aborts, and the safe action sends ``on_abort`` to every
vehicle that may be in the air. A mode the autopilot takes just after a stall of covplan
is its failsafe (it heard no setpoints): the flight aborts, whatever on_vehicle_loss says.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from queue import SimpleQueue

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly.reconfigure import Reconfigurer
from covplan.fly.stalls import StallWatch
from covplan.fly.state import Fleet, VehicleRun

MAV = mv.MAV


class Supervisor:
    """The watchdog of a fleet, its losses and leaves, and the abort."""

    def __init__(self, fleet: Fleet, reconf: Reconfigurer,
                 on_status: Callable[[list[VehicleRun]], None] | None = None) -> None:
        self.fleet = fleet
        self.opt = fleet.opt
        self.reconf = reconf
        self.on_status = on_status
        self._removals: SimpleQueue = SimpleQueue()
        self.refused = False  # the flight ended before arming: a vehicle was refused
        self.stalls = StallWatch(fleet)  # covplan's own stalls (never a vehicle's loss)
        self._failsafe: set[str] = set()  # autopilots that took over after a stall of ours

    def remove(self, name: str) -> None:
        """The operator takes vehicle ``name`` out of the team (thread-safe; the watchdog acts
        on it: with reconfigure it leaves and is sent to on_leave, with abort the flight ends)."""
        self._removals.put(name)

    def watch(self, pilots: list[threading.Thread]) -> None:
        """Until every pilot has returned or the flight is aborted: the operator's removals,
        each vehicle's failure, loss or tracking error (it leaves the team, or everybody
        aborts), the go when every member is at its start, the status shown."""
        o = self.opt
        last_status = 0.0
        while True:
            now = time.monotonic()
            watched = [r for r in self.fleet.runs if not r.left and r.phase != "done"
                       and r.link.last_hb >= 0]
            for r in watched:
                r.link.read_late = o.stall_time
            self.stalls.tick(now, [r.link for r in watched])
            silent = self.stalls.all_silent(now)
            if silent > o.silence_abort:
                self.abort(f"every link ({len(watched)}) silent at once for {silent:.1f} s: the "
                           "ground's network or radio, or covplan (no vehicle counted lost)")
                return
            while not self._removals.empty():
                name = self._removals.get()
                run = next((r for r in self.fleet.runs if r.name == name), None)
                if run is None or run.left or run.phase == "done":
                    self.fleet.events.append(f"remove {name}: no such vehicle in the flight")
                elif self._can_leave(run):
                    self._leave(run, "removed by operator", o.on_leave)
                else:
                    run.reason = "removed by operator"
                    self.abort(f"vehicle '{name}' removed by the operator")
                    return
            for run in self.fleet.runs:
                run.note_texts()
            for run in self.fleet.runs:
                if run.left or run.phase == "done":
                    continue
                if run.role == "spare" and not run.called:
                    if run.failure is not None or (self.stalls.silence(run.link, now) >
                                                   o.link_timeout and not silent):
                        if not self.fleet.go.is_set():  # prepared with the fleet, or nobody flies
                            why = str(run.failure) if run.failure is not None else \
                                f"spare '{run.name}' lost (nothing heard)"
                            run.reason = why
                            self.abort(why)
                            return
                        self._leave(run, "spare lost before it was needed", None)
                    continue
                if run.failure is not None:
                    if run.role == "spare" and self._can_leave(run):
                        self._leave(run, f"failed: {run.failure}", o.on_leave)
                        continue
                    self.abort(str(run.failure))
                    run.reason = str(run.failure)
                    return
                loss = self.loss(run)
                if loss is not None:
                    if self._can_leave(run) and run.name not in self._failsafe:
                        self._leave(run, loss[0], loss[1])
                        continue
                    run.reason = loss[3]
                    self.abort(loss[2])
                    return
                if run.phase == "stream" and not run.error <= o.max_error \
                        and not math.isnan(run.error) and self.stalls.recent(now) is None:
                    # (just after a stall of ours, its heartbeat first: its failsafe, or on)
                    run.reason = f"tracking error {run.error:.2f} m"
                    self.abort(f"vehicle '{run.name}' is {run.error:.2f} m off its reference "
                                f"(max_error {o.max_error:g} m)")
                    return
            if all(r.prepared for r in self.fleet.runs) and any(r.refusals for r in self.fleet.runs):
                self.refused = True  # nothing is armed, nobody commanded
                for r in self.fleet.runs:
                    r.reason = "; ".join(r.refusals) or "not flown: another vehicle was refused"
                lines = [line for r in self.fleet.runs for line in r.refusals]
                self.abort("refused before arming:\n  " + "\n  ".join(lines))
                return
            if not self.fleet.go.is_set() and all(r.phase == "ready" for r in self.fleet.runs
                                                  if r.role == "member"):
                self.fleet.t0 = time.monotonic() + 0.5
                self.fleet.go.set()
            if self.on_status is not None and now - last_status > 0.25:
                self.on_status(self.fleet.runs)
                last_status = now
            if all(not p.is_alive() for p in pilots):
                if self.on_status is not None:
                    self.on_status(self.fleet.runs)
                return
            time.sleep(0.05)

    def loss(self, run: VehicleRun) -> tuple[str, str | None, str, str] | None:
        """Why run is lost to the flight, if it is: (reason for the team's record, the action
        to send it or None, the abort message of on_vehicle_loss = abort, run.reason then)."""
        o, link = self.opt, run.link
        flying = ("takeoff", "transit", "ready", "stream", "hold", "joining")
        now = time.monotonic()
        age = self.stalls.silence(link, now)  # covplan's own stalls do not count
        if age > o.link_timeout and not self.stalls.all_silent(now):
            return (f"link lost (nothing heard for {age:.1f} s)", None,
                    f"vehicle '{run.name}' lost (nothing heard for {age:.1f} s)",
                    f"lost: nothing heard for {age:.1f} s")
        p = link.pos_ned
        if p is not None and not np.all(np.isfinite(p)) and run.phase in flying + ("arming",
                                                                                    "finish"):
            return ("position not a number", "land",
                    f"vehicle '{run.name}' lost (its local position is not a number: "
                    f"{p.tolist()})", "lost: position not a number")
        if run.expect_mode and link.mode == run.expect_mode:
            run.mode_seen = True
        if run.expect_mode and run.mode_seen and run.phase in flying \
                and link.mode != run.expect_mode:
            who = "autopilot" if link.mode in ("RTL", "LAND") else "pilot"
            low = o.battery_reserve is not None and link.battery < o.battery_reserve
            why = f"battery {link.battery:.0f}%, " if low else ""
            # PX4's offboard loss needs COM_OF_LOSS_T without setpoints (1 s by default);
            # ArduPilot's GUIDED changes no mode on a timeout, its GCS failsafe: any stall
            least = link.params.get("COM_OF_LOSS_T", 1.0) if link.autopilot == "px4" else 0.0
            stall = self.stalls.starving(now, float(least) * 0.9)
            if stall is not None and not low:  # no setpoints meanwhile: its failsafe, not a loss
                self._failsafe.add(run.name)
                why = (f"its failsafe after covplan's stall of {stall['duration']:.1f} s: "
                       f"{stall['what']}, ")
                return (f"autopilot took over ({why}mode {link.mode})", None,
                        f"vehicle '{run.name}': its autopilot took over ({why}mode "
                        f"{link.mode}); the flight aborts{run.texts()}",
                        f"autopilot took over ({why}mode {link.mode})")
            return (f"{who} took over ({why}mode {link.mode})", None,
                    f"vehicle '{run.name}' left {run.expect_mode} (now {link.mode})"
                    f"{run.texts()}", f"mode {link.mode} taken over {run.expect_mode}")
        if o.battery_reserve is not None and run.phase in flying and \
                link.battery < o.battery_reserve:
            why = f"battery {link.battery:.0f}% < reserve {o.battery_reserve:g}%"
            return (why, o.on_leave, f"vehicle '{run.name}': {why}", why)
        return None

    def _can_leave(self, run: VehicleRun) -> bool:
        return (self.opt.on_vehicle_loss == "reconfigure" and self.fleet.go.is_set()
                and not self.fleet.abort.is_set() and self.reconf.replanner is not None
                and (run.name not in self.fleet.team or len(self.fleet.team) > 1))

    def _leave(self, run: VehicleRun, reason: str, send: str | None) -> None:
        """run leaves the team: no more setpoints (its autopilot, its pilot or ``send`` has it
        now), the others re-plan without it, a spare is called."""
        t = self.fleet.clock()
        run.left, run.left_at, run.status, run.reason = True, t, "left", reason
        run.phase = "left"
        run.expect_mode = ""
        run.target = None
        run.pitch_target = None
        run.pending = None
        self.fleet.events.append(f"{t:.1f} s: {run.name} left: {reason}")
        if send is not None:
            threading.Thread(target=self._send_mode, args=(run, send), daemon=True).start()
        with self.fleet.lock:
            if run.name in self.fleet.team:
                self.fleet.team.remove(run.name)
                self.reconf.enqueue(("leave", run.name, reason, t))
                self._call_spare()
            elif run.role == "spare" and run.called and not run.join_queued:
                self.reconf.pending -= 1  # its join will not come

    def _call_spare(self) -> None:
        for r in self.fleet.runs:
            if r.role == "spare" and r.prepared and not r.called and not r.left and \
                    r.link.heartbeat_age() < self.opt.link_timeout:
                r.called = True
                self.reconf.pending += 1  # the team waits for it
                self.fleet.events.append(f"{self.fleet.clock():.1f} s: spare {r.name} called")
                return

    def _send_mode(self, run: VehicleRun, action: str) -> None:
        name = mv.SAFE_MODE.get(run.link.autopilot, mv.SAFE_MODE["px4"])[action]
        params = mv.mode_command_params(run.link.autopilot, name)
        for _ in range(3):
            if run.link.command(MAV.MAV_CMD_DO_SET_MODE, params, 0.5) == MAV.MAV_RESULT_ACCEPTED:
                return
        run.warnings.append(f"vehicle '{run.name}': mode {name} ({action}) after it left: "
                            "no ACCEPTED answer")

    def abort(self, reason: str) -> None:
        """End the flight for everybody (the first reason stays); ``safe_action`` follows."""
        if not self.fleet.abort.is_set():
            self.fleet.abort_reason = reason
            self.fleet.abort.set()

    def safe_action(self) -> None:
        """on_abort for every vehicle that may be in the air (not those that left the team:
        they were sent to on_leave, or their pilot or autopilot has them), to all of them at
        once: one thread per vehicle sends it (up to 3 tries of 0.5 s); meanwhile its stream
        holds it where it was (covplan.fly.stream), until its answer."""
        senders = []
        for run in self.fleet.runs:
            if self.refused or run.status == "completed" or run.left:
                run.abort_answered = True
                continue
            if run.status == "flying" or run.link.armed:
                run.status = "aborted"
                run.reason = run.reason or self.fleet.abort_reason
                t = threading.Thread(target=self._abort_one, args=(run,), daemon=True,
                                     name=f"abort-{run.name}")
                senders.append(t)
                t.start()
            else:
                run.abort_answered = True
                if run.status == "not flown":
                    run.reason = run.reason or f"not flown: {self.fleet.abort_reason}"
        for t in senders:
            t.join()

    def _abort_one(self, run: VehicleRun) -> None:
        action = mv.SAFE_MODE.get(run.link.autopilot, mv.SAFE_MODE["px4"])[self.opt.on_abort]
        params = mv.mode_command_params(run.link.autopilot, action)
        try:
            for _ in range(3):
                if run.link.command(MAV.MAV_CMD_DO_SET_MODE, params, 0.5) == \
                        MAV.MAV_RESULT_ACCEPTED:
                    return
            run.warnings.append(f"vehicle '{run.name}': on_abort ({action}): no ACCEPTED answer")
        finally:
            run.abort_answered = True
            run.target = None
            run.pitch_target = None
