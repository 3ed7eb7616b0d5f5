"""`covplan fly`: a trajectory folder -> a flight over MAVLink and its flight folder."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape as rich_escape
from rich.table import Table

from covplan.cli._app import (
    Force,
    app,
    check_output_folder,
    err,
    errors,
    out,
    plain_lines,
    say,
)
from covplan.errors import InputError


def parse_vehicle_overrides(items: list[str], option: str = "--vehicle") -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, conn = item.partition("=")
        if not sep or not name or not conn:
            raise InputError(f"{option}: expected NAME=CONNECTION, got {item!r}")
        out[name] = conn
    return out


def mission_agent_names(m) -> list[str]:  # type: ignore[no-untyped-def]
    """Every agent a mission names: its agents and those that join later."""
    return [a.name for a in m.agents] + [e.join.name for e in m.events if e.join]


class Signals:
    """SIGTERM and SIGHUP taken as Ctrl-C is (a service manager, ``timeout``, a closed SSH
    session), and one signal only: the first raises :class:`Interrupted` (SIGINT: a plain
    KeyboardInterrupt) where the flight can take it (loading, or inside ``Flight.run`` before
    its safe action), else it is kept for the exit code; any later one is ignored, so that
    nothing cuts the abort commands or the flight folder short."""

    NAMES = {"SIGINT": "Ctrl-C", "SIGTERM": "SIGTERM", "SIGHUP": "SIGHUP"}

    def __init__(self) -> None:
        self.got: int | None = None
        self.flight = None  # the Flight under way, if any
        self.loading = True
        self._old: dict[int, object] = {}

    def __enter__(self) -> Signals:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for name in self.NAMES:
                sig = getattr(signal, name, None)
                if sig is not None:
                    self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        import signal

        for sig, old in self._old.items():
            # after a signal, a late second one (sent at once, delivered after the folder was
            # written) must not kill the process before it exits with the first one's code
            signal.signal(sig, signal.SIG_IGN if self.got is not None else old)  # type: ignore[arg-type]

    def what(self, signum: int) -> str:
        import signal

        return self.NAMES.get(signal.Signals(signum).name, signal.Signals(signum).name)

    @property
    def exit_code(self) -> int:
        return 130 if self.got is None else 128 + self.got

    def _handle(self, signum: int, frame: object) -> None:
        from covplan.fly.options import Interrupted

        if self.got is not None:
            return  # a second signal: the first one's abort goes on
        self.got = signum
        f = self.flight
        exc = KeyboardInterrupt() if self.what(signum) == "Ctrl-C" else \
            Interrupted(signum, self.what(signum))
        if self.loading or (f is not None and f.interruptible and not f.fleet.abort.is_set()):
            raise exc
        if f is not None and not f.ran and not f.interruptible:
            f.pending_interrupt = exc  # between loading and the flight: it takes it at once


def fly_folder(traj_dir: Path, mission_path: Path, output: Path | None, overrides: dict[str, str],
               dry_run: bool, accel_ff: bool = True,
               options: dict[str, object] | None = None, force: bool = False,
               shown: Path | None = None, auto: bool = False,
               spares: dict[str, str] | None = None, commands: bool = False,
               plan: Path | None = None) -> None:
    """Load, fly (or dry-run), write the flight folder, report (see :func:`_fly_folder`); a
    SIGTERM or SIGHUP is taken as Ctrl-C (:class:`Signals`): on_abort to every vehicle, the
    folder written, exit 143 / 129."""
    from covplan.fly.options import FlightError, Interrupted

    with Signals() as sig:
        try:
            _fly_folder(traj_dir, mission_path, output, overrides, dry_run, accel_ff, options,
                        force, shown, auto, spares, commands, plan, sig)
        except Interrupted as exc:  # before or after the flight: nothing was flown
            raise FlightError(f"interrupted ({exc.what}); nothing was flown", exc.exit_code) \
                from None


def _fly_folder(traj_dir: Path, mission_path: Path, output: Path | None,
                overrides: dict[str, str], dry_run: bool, accel_ff: bool,
                options: dict[str, object] | None, force: bool, shown: Path | None, auto: bool,
                spares: dict[str, str] | None, commands: bool, plan: Path | None,
                sig: Signals) -> None:
    """Load (or dry-run), write the flight folder, report; raises FlightError on abort.
    ``options``: FlyOptions fields overriding the mission's (benchmarks). ``force``: the
    output-folder rule (covplan.io.folders); ``shown``: the name to print for ``output``
    (run builds it in a temporary folder). ``auto``: fly the uploaded missions
    (covplan.fly.auto) instead of streaming. ``spares``: NAME=CONNECTION of spare vehicles
    beside the mission's fly.spares. ``commands``: read operator commands (``remove NAME``)
    from stdin while flying."""
    import dataclasses

    import numpy as np

    from covplan.fly.fly import Flight, FlightError, FlyOptions
    from covplan.fly.folder import flight_files
    from covplan.io.folders import write_folder
    from covplan.mission import load_mission
    from covplan.smooth.folder import read_trajectories

    m = load_mission(mission_path)
    traj = read_trajectories(traj_dir, mission_agent_names(m))
    if m.geo_from_structure:
        m = _geo_from_plan(m, mission_path, traj_dir, traj.doc)
    conns = {n: v.connection for n, v in m.fly.vehicles.items()}
    conns.update(overrides)
    unknown = sorted(set(overrides) - set(traj.names))
    if unknown:
        raise InputError(f"--vehicle: no agent named {', '.join(unknown)} in {traj_dir} "
                         f"(agents: {', '.join(traj.names)})")
    opt = FlyOptions.from_mission(m.fly, accel_ff=accel_ff, **(options or {}))
    if auto:  # an uploaded mission is not re-planned in flight: a loss aborts
        opt = dataclasses.replace(opt, on_vehicle_loss="abort")
    spare_conns = {n: v.connection for n, v in m.fly.spares.items()}
    spare_conns.update(spares or {})
    if spare_conns and auto:
        raise InputError("--spare / fly.spares: spares join a streamed flight; not with --auto")
    replan = None
    if opt.on_vehicle_loss == "reconfigure" and not auto:
        replan = _replan_context(m, traj_dir, traj.doc, plan, opt.reconfigure_lead)
    if output is not None and not dry_run:
        check_output_folder(output, "flight", [traj_dir, mission_path], force)
    shown = shown or output
    live = LiveTable()
    if auto:  # fly the missions uploaded by `covplan upload` (covplan.fly.auto)
        from covplan.fly.auto import AutoFlight as Flight  # noqa: N814
    if auto:
        flight = Flight(traj, conns, opt, m.fly.vehicles, m.geo, m.planner.bounds,
                        on_status=live.update)
    else:
        flight = Flight(traj, conns, opt, m.fly.vehicles, m.geo, m.planner.bounds,
                        on_status=live.update, spares=spare_conns,
                        spare_specs=dict(m.fly.spares), replan=replan)
    sig.flight = flight
    if dry_run:
        res = flight.dry_run()
        t = Table(title="covplan fly --dry-run (nothing armed)", title_justify="left")
        for col in ("vehicle", "connection", "autopilot", "mode", "armed", "waiting for",
                    "position (m)", "start distance", "reachable", "gimbal", "frame"):
            t.add_column(col)
        for r in res.report:
            pos = "" if r["position"] is None else " ".join(f"{x:.2f}" for x in r["position"])
            d = "" if r["distance_to_start"] is None else f"{r['distance_to_start']:.2f} m"
            wait = r["waiting_for"] or "nothing (ready)"
            if r["waiting_for"] and r["autopilot_says"]:
                wait += f" - autopilot says: {r['autopilot_says']}"
            wait = rich_escape(wait)
            g = r["gimbal"]
            if r["gimbal_limits_deg"]:
                g += " [{:.0f}, {:.0f}] deg".format(*r["gimbal_limits_deg"])
            fr = "" if r["frame"] is None else \
                f"{r['frame']['source']} z{r['frame']['ground_offset']:+.2f}"
            name = r["name"] + (" (spare)" if r["role"] == "spare" else "")
            t.add_row(name, r["connection"], r["autopilot"], r["mode"], str(r["armed"]),
                      wait, pos, d, "yes" if r["reachable"] else "[red]no[/]", g, fr)
        out.print(t)
        for r in res.report:
            for w in r["warnings"]:
                err.print(f"[yellow]warning:[/] {rich_escape(w)}")
        if res.problems:
            raise FlightError("\n  ".join(["dry run: not every vehicle may fly:",
                                           *res.problems]))
        return
    live.flight = flight if not auto else None
    if commands and not auto:
        _read_commands(flight, live)
    sig.loading = False  # from here a signal is the flight's (Flight.run) or kept for the end
    with live:
        res = flight.run()
    if output is not None:
        write_folder(output, flight_files(res, opt, traj_dir.name), "flight",
                     [traj_dir, mission_path], force)
    t = Table(title=f"covplan fly -> {shown}", title_justify="left")
    for col in ("vehicle", "autopilot", "status", "max error", "mean error", "final error",
                "reason"):
        t.add_column(col)
    for run in res.vehicles:
        e = np.array(run.errors)
        t.add_row(run.name + (" (spare)" if run.role == "spare" else ""), run.link.autopilot,
                  run.status,
                  f"{e.max():.3f} m" if len(e) else "", f"{e.mean():.3f} m" if len(e) else "",
                  f"{run.final_error:.3f} m" if np.isfinite(run.final_error) else "",
                  rich_escape(run.reason))
    out.print(t)
    for rec in res.reconfigurations:
        who = ", ".join([f"{n} left" for n in rec["left"]] + [f"{n} joined" for n in rec["joined"]])
        if rec.get("applied"):
            out.print(f"reconfiguration at {rec['t']:.1f} s ({who}: {rec['reason']}): team "
                      f"{' '.join(rec['team'])} from {rec['t_switch']:.1f} s, re-planned in "
                      f"{rec['wall_s']:.2f} s, Cov {rec['cov_before']:.4g} -> "
                      f"{rec['cov_after']:.4g}")
        else:
            err.print(f"[yellow]warning:[/] reconfiguration at {rec['t']:.1f} s ({who}) not "
                      f"applied: {rec.get('error')}")
    for st in res.stalls:  # covplan's own, never a vehicle's loss (covplan.fly.stalls)
        err.print(f"[yellow]warning:[/] {rich_escape(st['message'])}")
    for run in res.vehicles:
        for w in run.warnings:
            if w not in live.shown:
                err.print(f"[yellow]warning:[/] {rich_escape(w)}")
        if run.clamped:
            err.print(f"[yellow]warning:[/] vehicle '{run.name}': {run.clamped} gimbal pitch "
                      "references were clamped to its limits")
        for line in text_summary(run, flight.fleet.t0 if flight.fleet.go.is_set() else None):
            err.print(f"[dim]{rich_escape(line)}[/]")
    if not res.completed and res.reason.startswith("refused before arming"):
        raise FlightError(f"{res.reason}\nnothing was armed; the log is in {shown}")
    if not res.completed:
        code = sig.exit_code if "interrupted" in res.reason or sig.got is not None else 4
        if code == 130:  # said once, by this error (covplan.cli.main says nothing more)
            from covplan.cli._app import INTERRUPT_SAID

            INTERRUPT_SAID.set()
        raise FlightError(f"flight aborted: {res.reason}; every vehicle was sent on_abort "
                          f"({opt.on_abort}); the log is in {shown}", code)
    if sig.got is not None:
        raise FlightError(f"interrupted ({sig.what(sig.got)}) as the flight ended; it "
                          f"completed, the log is in {shown}", sig.exit_code)


def text_summary(run, t0: float | None) -> list[str]:  # type: ignore[no-untyped-def]
    """What the autopilot said during the flight, for the summary: each text once, with its
    mission time (s on the common clock, negative before its start; "before the start" when
    the clock never started, t0 None); the
    refusals an accepted retry made moot counted in one line first, so that a completed flight
    never ends on an old refusal; a flood counted past the bound."""
    from covplan.fly.state import kept_texts

    run.note_texts()
    texts, more = kept_texts(run.link.statustexts)
    out = []
    moot = min(run.text_mark, len(texts))
    if moot:
        out.append(f"{run.name}: {moot} earlier text(s) before an accepted retry (in "
                   "flight.yaml)")
    seen: set[str] = set()
    for k in range(moot, len(texts)):
        if texts[k] in seen:
            continue
        seen.add(texts[k])
        t = run.text_times[k] if k < len(run.text_times) else None
        when = "before the start" if t is None or t0 is None else f"at {t - t0:.1f} s"
        out.append(f"{run.name} {when}: {texts[k]}")
    if more:
        out.append(f"{run.name}: ... and {more} more texts (not kept)")
    return out


def _replan_context(m, traj_dir: Path, doc: dict, plan_dir: Path | None,  # type: ignore[no-untyped-def]
                    lead: float):
    """What re-planning in flight needs, from the plan the trajectories came from (--plan, else
    the folder beside them that smooth.yaml names): its landmarks and final assignment."""
    import numpy as np

    from covplan.fly.fly import ReplanContext
    from covplan.fly.replan import ReplanOptions
    from covplan.plan.folder import read_plan

    if plan_dir is None:
        plan_dir = traj_dir.parent / str(doc.get("plan", ""))
        if not (plan_dir / "plan.yaml").exists():
            raise InputError(f"fly.on_vehicle_loss: reconfigure re-plans from the plan the "
                             f"trajectories came from, but {plan_dir} (beside {traj_dir}, named "
                             "in its smooth.yaml) is not a plan folder; give --plan PLAN_DIR")
    plan = read_plan(plan_dir)
    owners = {n: np.nonzero(plan.owner == k)[0] for k, n in enumerate(plan.names)}
    return ReplanContext(m, plan.landmarks, owners, ReplanOptions(lead=lead))


def _read_commands(flight, live) -> None:  # type: ignore[no-untyped-def]
    """Operator commands typed while flying, one a line: ``remove NAME`` takes a vehicle out
    of the team. A thread that ends with stdin."""
    import sys
    import threading

    def read() -> None:
        for line in sys.stdin:
            words = line.split()
            if len(words) == 2 and words[0] in ("remove", "r"):
                flight.remove(words[1])
            elif words:
                err.print(f"[yellow]unknown command {rich_escape(line.strip())!r}[/] (expected: "
                          "remove NAME)")

    threading.Thread(target=read, daemon=True, name="commands").start()


def _geo_from_plan(m, mission_path: Path, traj_dir: Path, doc: dict):  # type: ignore[no-untyped-def]
    """``geo: from-structure`` resolved from the landmarks of the plan the trajectories came
    from (the folder beside them that smooth.yaml names, as `covplan run` writes them)."""
    from covplan.cli.extract import mission_with_geo
    from covplan.plan.folder import read_plan

    plan_dir = traj_dir.parent / str(doc.get("plan", ""))
    if not (plan_dir / "plan.yaml").exists():
        raise InputError(f"{mission_path}: geo: from-structure: fly takes the anchor from the "
                         f"plan's landmarks, but {plan_dir} (beside {traj_dir}, named in its "
                         "smooth.yaml) is not a plan folder")
    return mission_with_geo(m, read_plan(plan_dir).landmarks, str(plan_dir))


#: the live table's abbreviations, said once under it
LEGEND = ("ap: autopilot (AP = ArduPilot); arm: armed; err: tracking error in m (->: to the "
          "start); bat: battery %; link: heartbeat age in s")


class LiveTable:
    """A flight's progress. On a terminal: a live table that fits 80 x 24 for 8 vehicles
    (narrow columns, the abbreviations explained once below it), the rows past what the
    terminal holds summed up in one. Off a terminal and in the --log: plain lines, each
    vehicle's phase changes as they happen and every EVERY s one line of every vehicle's
    phase and error."""

    EVERY = 5.0

    def __init__(self) -> None:
        from rich.live import Live

        self.live = Live(Table(), console=err, refresh_per_second=4, transient=False) \
            if err.is_terminal else None
        self.shown: set[str] = set()  # warnings printed as they came (before arming)
        self.flight = None  # the Flight shown: its team and events
        self.states: dict[str, str] = {}
        self.events = 0
        self.t0 = time.monotonic()
        self.next_line = self.t0 + self.EVERY

    def __enter__(self) -> LiveTable:
        if self.live is not None:
            self.live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.live is not None:
            self.live.__exit__(None, None, None)

    def update(self, runs) -> None:  # type: ignore[no-untyped-def]
        for r in runs:
            for w in r.warnings:
                if w not in self.shown:
                    self.shown.add(w)
                    err.print(f"[yellow]warning:[/] {rich_escape(w)}", soft_wrap=True)
        if plain_lines():
            self._lines(runs)
        if self.live is not None:
            self.live.update(self.table(runs, err.size.height, err.size.width))

    def _lines(self, runs) -> None:  # type: ignore[no-untyped-def]
        events = self.flight.events if self.flight is not None else []
        for e in events[self.events:]:
            say(f"fly: {e}")
        self.events = len(events)
        for r in runs:
            state = f"{_phase(r)} (mode {r.link.mode or '-'}, " \
                    f"{'armed' if r.link.armed else 'disarmed'})"
            if self.states.get(r.name) != state:
                self.states[r.name] = state
                says = r.last_text()
                say(f"fly {r.name}: {state}" + (f'; autopilot says "{says}"' if says else ""))
        now = time.monotonic()
        if now >= self.next_line:
            self.next_line = now + self.EVERY
            say(f"fly [{now - self.t0:.0f} s] " + "; ".join(
                f"{r.name} {_phase(r)} {_error(r) or '-'}" for r in runs))

    def table(self, runs, height: int = 24, width: int = 80) -> Table:  # type: ignore[no-untyped-def]
        """The live table: at most ``height`` lines (the rows that do not fit summed up in
        the last), 80 columns for names of up to 8 characters."""
        import math

        flight = self.flight
        title = "covplan fly"
        if flight is not None and flight.opt.on_vehicle_loss == "reconfigure":
            title += f" - team {' '.join(flight.team)}"
            if flight.busy:
                title += " (reconfiguring)"
        events = list(flight.events[-3:]) if flight is not None else []
        t = Table(title=title, title_justify="left", box=None, padding=(0, 1, 0, 0),
                  pad_edge=False, header_style="bold",
                  caption="\n".join([*events, LEGEND]),
                  caption_justify="left")
        widths = {"vehicle": 8, "ap": 3, "mode": 8, "arm": 3, "phase": 12, "err": 5, "bat": 3,
                  "link": 4}
        says = max(10, width - sum(widths.values()) - len(widths) - 1)
        for col, w in {**widths, "autopilot says": says}.items():
            t.add_column(col, no_wrap=True, min_width=w, max_width=w,
                         justify="right" if col in ("err", "bat", "link") else "left")
        # title, header, caption (the events and the legend in two lines)
        room = max(1, height - 4 - len(events))
        rows = list(runs)
        shown = rows if len(rows) <= room else rows[:room - 1]
        for r in shown:
            age = r.link.heartbeat_age()
            phase = _cut(_phase(r), widths["phase"])
            bat = "" if math.isnan(r.link.battery) else f"{r.link.battery:.0f}"
            name = r.name + ("*" if r.role == "spare" else "")
            ap = {"px4": "PX4", "ardupilot": "AP"}.get(str(r.link.autopilot).lower(),
                                                       str(r.link.autopilot))
            t.add_row(rich_escape(_cut(name, 8)), _cut(ap, 3), rich_escape(_cut(r.link.mode, 8)),
                      "y" if r.link.armed else "n",
                      f"[red]{rich_escape(phase)}[/]" if r.left else rich_escape(phase),
                      _error(r, short=True), bat, "" if math.isinf(age) else f"{age:.1f}",
                      rich_escape(_cut(r.last_text(with_age=True), says)))
        if len(shown) < len(rows):
            rest = rows[len(shown):]
            counts: dict[str, int] = {}
            for r in rest:
                counts[_phase(r)] = counts.get(_phase(r), 0) + 1
            t.add_row(f"+{len(rest)}", "", "", "", _cut(", ".join(f"{k} {n}" for k, n in
                                                             counts.items()), 13),
                      "", "", "", "")
        return t


def _cut(text: str, n: int) -> str:
    """``text`` in at most ``n`` characters (an ellipsis where it was cut)."""
    text = str(text or "")
    return text if len(text) <= n else text[:n - 1] + "…"


def _phase(r) -> str:  # type: ignore[no-untyped-def]
    if r.left:
        return f"left: {r.reason}"
    if r.phase == "waiting for position" and r.waiting_for:
        return f"waiting for {r.waiting_for}"
    return str(r.phase)


def _error(r, short: bool = False) -> str:  # type: ignore[no-untyped-def]
    import math

    if r.phase == "transit":
        if math.isnan(r.start_distance):
            return ""
        return f"->{r.start_distance:.2f}" if short else f"{r.start_distance:.2f} m to start"
    if math.isnan(r.error):
        return ""
    return f"{r.error:.2f}" if short else f"error {r.error:.2f} m"


@app.command("fly")
def fly_cmd(
    traj_dir: Annotated[Path, typer.Argument(help="Trajectory folder from `covplan smooth`.",
                                             show_default=False)],
    mission: Annotated[Path, typer.Option("--mission", "-m", help="Mission YAML (fly settings, "
                                          "vehicles).", show_default=False)],
    output: Annotated[Path | None, typer.Option(
        "-o", "--output", help="Flight folder to write; required, except with --dry-run.")]
    = None,
    vehicle: Annotated[list[str] | None, typer.Option(
        "--vehicle", help="NAME=CONNECTION, overriding the mission (repeatable).")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Connect and report; arm nothing.")]
    = False,
    accel_ff: Annotated[bool, typer.Option("--accel-ff/--no-accel-ff", help="Send the "
                                           "acceleration feed-forward (type_mask 0; without: "
                                           "448).")] = True,
    force: Force = False,
    auto: Annotated[bool, typer.Option("--auto", help="Fly the missions uploaded by `covplan "
                                       "upload` (PX4 MISSION, ArduPilot AUTO), not a stream.")]
    = False,
    spare: Annotated[list[str] | None, typer.Option(
        "--spare", help="NAME=CONNECTION of a spare vehicle that takes off and joins when one "
        "leaves (fly.on_vehicle_loss: reconfigure; repeatable).")] = None,
    plan: Annotated[Path | None, typer.Option(
        "--plan", help="The plan the trajectories came from (reconfigure re-plans from it; "
        "default: the folder beside TRAJ_DIR that its smooth.yaml names).")] = None,
) -> None:
    """Stream the references to every vehicle over MAVLink (PX4 offboard, ArduPilot guided).

    Arms, takes off, flies each vehicle to its start, streams the references on one clock,
    holds the final poses, then lands. A lost link, a tracking error, a mode taken away or
    Ctrl-C sends every vehicle to fly.on_abort; the log is kept. With fly.on_vehicle_loss:
    reconfigure a vehicle that is lost, low on battery, taken by its pilot or removed (type
    `remove NAME` and Enter while flying) leaves the team and the others re-plan.

    Example:  covplan fly traj -m missions/paper_sim.yaml -o flight --dry-run
    """
    with errors():
        if output is None and not dry_run:
            raise InputError("fly: -o FLIGHT_DIR is required (or --dry-run)")
        fly_folder(traj_dir, mission, output, parse_vehicle_overrides(vehicle or []), dry_run,
                   accel_ff, force=force, auto=auto,
                   spares=parse_vehicle_overrides(spare or [], "--spare"), commands=True,
                   plan=plan)
