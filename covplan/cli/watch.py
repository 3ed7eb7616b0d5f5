"""`covplan watch`: the ground side of a `covplan agent` team: observe, command, record."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Annotated

import typer

from covplan.cli._app import Force, app, check_output_folder, err, errors, out
from covplan.cli.agent import (
    Connect,
    Credentials,
    Landmarks,
    Lease,
    Listen,
    Mission,
    Password,
    Prefix,
    User,
    bus_options,
)


def _render(obs, smp) -> str:  # type: ignore[no-untyped-def]
    parts = []
    for r in obs.table():
        p = r["p"]
        pos = "-" if p is None else f"{p[0]:.2f},{p[1]:.2f},{p[2]:.2f}"
        cov = "-" if r["cov"] is None else f"{r['cov']:.4g}"
        cert = {True: "cert", False: "", None: ""}[r["cert"]]
        parts.append(f"{r['agent']}[{r['state']}] {pos} cov {cov} owns {r['owns']} "
                     f"ex {r['exchanges']}/{r['moved']} {cert}".rstrip())
    return (f"t={smp.t:.2f} s  " + " | ".join(parts) +
            f"  | held by no one {smp.dead_held}, in flight {smp.doubles}")


def _table(obs, smp):  # type: ignore[no-untyped-def]
    from rich.table import Table

    t = Table(title=f"covplan watch  t={smp.t:.2f} s  held by no one: {smp.dead_held}  "
              f"hand-overs in flight: {smp.doubles}", title_justify="left")
    for c in ("agent", "state", "position (m)", "cov", "owns", "exchanges/moved", "certified"):
        t.add_column(c)
    for r in obs.table():
        p = r["p"]
        t.add_row(r["agent"], r["state"], "-" if p is None else
                  f"{p[0]:.2f} {p[1]:.2f} {p[2]:.2f}", "-" if r["cov"] is None else
                  f"{r['cov']:.5g}", str(r["owns"]), f"{r['exchanges']}/{r['moved']}",
                  "yes" if r["cert"] else "")
    return t


@app.command("watch")
def watch_cmd(
    mission: Mission,
    output: Annotated[Path, typer.Option(
        "-o", "--output", help="Folder to write. Agents that fly (their flight messages "
        "heard): covplan fly's flight folder, with the plan folder OUTPUT-plan and the "
        "references flown OUTPUT-traj beside it (covplan report OUTPUT reads all three). "
        "Agents that only plan: a plan folder of what was observed.")] = Path("watch"),
    landmarks: Landmarks = None,
    listen: Listen = None,
    connect: Connect = None,
    user: User = None,
    password: Password = None,
    credentials: Credentials = None,
    lease: Lease = 3.0,
    prefix: Prefix = None,
    timeout: Annotated[float | None, typer.Option(
        help="Wall s after which to stop watching (default: until certified or abort).",
        min=0.0)] = None,
    stop_agents: Annotated[bool, typer.Option(
        "--stop-agents", help="Once the team is certified, tell every agent to stop.")] = False,
    keep_watching: Annotated[bool, typer.Option(
        "--keep-watching", help="Do not end at the certificate (only at abort, timeout or "
        "end of input).")] = False,
    force: Force = False,
) -> None:
    """Observe a `covplan agent` team over Zenoh: the live table (poses, coverage, owners,
    exchanges, certificate state); operator commands on stdin: `remove NAME`, `abort`, `stop`
    (and, for agents run with --fault-control, `partition uav1,uav2 uav3,uav4 SECONDS`).
    Ends at the team's certificate (agents that fly: once every agent has left after it, so
    that their flights' ends are recorded), or abort, timeout, every agent gone. Writes, when the
    agents fly vehicles: OUTPUT, the flight folder covplan fly writes (flight.csv, flight.yaml,
    from the agents' flight messages), OUTPUT-plan (the plan folder of what was observed,
    with ownership.csv: the ownership check of every sample) and OUTPUT-traj (the references
    the agents streamed); when they only plan: OUTPUT, that plan folder.

    Example:  covplan watch -m missions/paper_sim.yaml -o out/watch --connect tcp/127.0.0.1:7447
    """
    with errors():
        from covplan.agent.record import sibling_names
        from covplan.agent.watch import Observer, WatchOptions
        from covplan.cli.extract import load_landmarks_for
        from covplan.io.folders import folder_kind, write_folder
        from covplan.mission import load_mission
        from covplan.plan.folder import plan_files

        m = load_mission(mission)
        inputs = [mission, landmarks]
        # what OUTPUT becomes is known at the end (agents that fly, or only plan): either kind
        had = folder_kind(output) if output.is_dir() else None
        check_output_folder(output, had if had in ("plan", "flight") else "flight", inputs, force)
        beside = sibling_names(output)
        for path, kind in zip(beside, ("plan", "traj"), strict=True):
            check_output_folder(path, kind, inputs, force)
        lm, source = load_landmarks_for(m, landmarks)
        bus = bus_options(listen, connect, user, password, credentials, lease)
        obs = Observer(m, lm, WatchOptions(prefix=prefix, grace=lease + 1.2, bus=bus))
        obs.start()
        said: list[str] = []
        done = threading.Event()
        reason = ["timeout"]
        ended = [""]  # why the watch is to end once every agent has left (agents that fly)

        def commands() -> None:
            for line in sys.stdin:
                words = line.split()
                if not words:
                    continue
                if words[0] == "remove" and len(words) == 2 and words[1] in obs.names:
                    obs.command("remove", words[1])
                    err.print(f"remove {words[1]} sent")
                elif words[0] == "partition" and len(words) >= 4:
                    try:
                        groups = [w.split(",") for w in words[1:-1]]
                        obs.partition(groups, float(words[-1]))
                        err.print(f"partition {' | '.join(words[1:-1])} for {words[-1]} s sent")
                    except ValueError as exc:
                        err.print(f"{exc}; expected partition NAMES NAMES... SECONDS")
                elif words[0] in ("abort", "stop") and len(words) == 1:
                    obs.command(words[0])
                    reason[0] = f"{words[0]} by the operator"
                    if not obs.flew():
                        done.set()
                        return
                    ended[0] = reason[0]  # agents that fly: until their flights have ended
                    err.print(f"{words[0]} sent; watching until every agent has left (its "
                              "vehicle's flight ended; Ctrl-C to end now)")
                else:
                    err.print(f"unknown command {line.strip()!r}; expected remove NAME, abort, "
                              "stop or partition NAMES NAMES... SECONDS")

        threading.Thread(target=commands, daemon=True).start()
        t0 = time.monotonic()
        next_line = 0.0
        live = None
        if out.is_terminal:
            from rich.live import Live

            live = Live(console=out, refresh_per_second=4)
            live.start()
        try:
            while not done.is_set():
                smp = obs.sample()
                with obs.lock:
                    new = obs.events[len(said):]
                for e in new:
                    said.append(e)
                    err.print(f"{e} at t={smp.t:.2f} s")
                now = time.monotonic()
                if live is not None:
                    live.update(_table(obs, smp))
                elif now >= next_line:
                    out.print(_render(obs, smp), soft_wrap=True)
                    next_line = now + 1.0
                if not keep_watching and not ended[0] and obs.team_certified():
                    ended[0] = f"team certified at t={smp.t:.2f} s"
                    reason[0] = ended[0]
                    if stop_agents:
                        obs.command("stop")
                    if not obs.flew():
                        break
                    # agents that fly: their flights' ends are recorded too
                    err.print(f"{ended[0]}; watching until every agent has left (its "
                              "vehicle's flight ended)" + ("" if stop_agents else
                                                            ": stop them with `stop`"))
                if obs.all_gone():
                    reason[0] = (f"{ended[0]}; " if ended[0] else "") + \
                        f"every agent left by t={smp.t:.2f} s"
                    break
                if timeout is not None and now - t0 > timeout:
                    reason[0] = (f"{ended[0]}; " if ended[0] else "") + \
                        f"timeout ({timeout:g} s)"
                    break
                time.sleep(obs.opt.sample_period)
        except KeyboardInterrupt:
            reason[0] = "interrupted"
        finally:
            if live is not None:
                live.stop()
        time.sleep(0.2)  # the stop command leaves before the session closes
        obs.close()
        if not any(mb.seen for mb in obs.members):
            from covplan.errors import InputError

            raise InputError(f"watch: no agent of {m.name} was heard on "
                             f"{', '.join(connect or []) or 'no endpoint'}; nothing written")
        res = obs.result(reason[0])
        files = plan_files(res, lm, m.name, m.source, source)
        files["ownership.csv"] = obs.ownership_csv()
        runs: list = []
        if obs.flew():
            from covplan.agent.flight import fly_options
            from covplan.agent.record import flight_folders

            fo = fly_options(m)
            starts = {n: (obs.start_P[k], obs.start_U[k]) for k, n in enumerate(obs.names)}
            runs = obs.flight_runs(reason[0])
            folders = flight_folders(runs, starts, output, files, fo.fly, fo.follow.speed,
                                     fo.follow.accel, fo.follow.yaw_rate, reason[0])
        else:
            folders = [(output, files, "plan")]
        for path, content, kind in folders:  # the flight folder, naming the others, last
            # OUTPUT was checked above as either kind: a plan folder may become a flight one
            write_folder(path, content, kind, inputs,
                         force or (path == output and had in ("plan", "flight")))
        worst = max(s.dead_held for s in obs.samples)
        what = (f"flight folder {output} (plan {folders[0][0]}, references {folders[1][0]}: "
                f"{', '.join(r.name + ' ' + r.status for r in runs)})"
                if len(folders) > 1 else f"plan folder {output}")
        out.print(f"{reason[0]}; {'certified' if res.converged else 'not certified'} "
                  f"({res.reason}); total Cov {res.total:.6g}; {len(obs.samples)} samples, "
                  f"most landmarks held by no one {worst}; written to {what}", soft_wrap=True)
