"""`covplan sweep`: how many drones, at what stand-off — many plans on Dask -> a sweep folder."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from covplan.cli._app import (
    Force,
    MissionArgument,
    MissionOption,
    StageLines,
    app,
    check_output_folder,
    deprecated,
    err,
    errors,
    out,
    pick_mission,
    plain_lines,
    say,
    stages,
)
from covplan.cli._cluster import Insecure, Security, check_cluster
from covplan.cli.extract import load_landmarks_for
from covplan.errors import InputError


def parse_counts(text: str) -> tuple[int, ...]:
    """``2:12`` (inclusive), ``2:12:2`` (a step) or ``4,8,12`` -> fleet sizes."""
    try:
        if ":" in text:
            parts = [int(x) for x in text.split(":")]
            if len(parts) not in (2, 3) or parts[0] > parts[1] or (len(parts) == 3 and parts[2] < 1):
                raise ValueError
            values = list(range(parts[0], parts[1] + 1, parts[2] if len(parts) == 3 else 1))
        else:
            values = [int(x) for x in text.split(",")]
    except ValueError:
        raise InputError(f"--agents: expected a range like 2:12 (or 2:12:2) or a list like "
                         f"4,8,12, got {text!r}") from None
    if not values or min(values) < 1:
        raise InputError(f"--agents: expected fleet sizes >= 1, got {text!r}")
    return tuple(sorted(set(values)))


def parse_floats(text: str, option: str) -> tuple[float, ...]:
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        raise InputError(f"{option}: expected numbers separated by commas like 3,4,5, got "
                         f"{text!r}") from None
    return tuple(dict.fromkeys(values))


def run_progress(title: str):  # type: ignore[no-untyped-def]
    """A rich bar on stderr counting finished runs; off a terminal (or into the --log) the
    same on a timer: a line every few seconds (cli._app.StageLines: after FIRST_LINE s, then
    every EVERY s) with what the bar shows (the share done, finished of total runs, the time
    left at the pace so far, the elapsed time), whether or not a run finished meanwhile,
    and one when the last run finishes. Returns (bar, done callback); the timer runs while
    the bar is entered."""
    import contextlib

    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    progress = Progress(SpinnerColumn(), TextColumn(f"[bold]{title}"), BarColumn(),
                        MofNCompleteColumn(), TextColumn("runs"), TimeElapsedColumn(),
                        TimeRemainingColumn(), console=err, transient=True)
    task = progress.add_task(title, total=None)
    lines = StageLines(title, None) if plain_lines() else None
    t0 = time.monotonic()

    def done(finished: int, total: int) -> None:
        progress.update(task, completed=finished, total=total)
        if lines is None:
            return
        lines.total = total
        lines.update(_runs_text(finished, total, time.monotonic() - t0), finished)
        if finished == total:
            say(lines.line())

    @contextlib.contextmanager
    def bar():  # type: ignore[no-untyped-def]
        if lines is not None:
            lines.thread.start()
        try:
            with progress:
                yield
        finally:
            if lines is not None:
                lines.stop.set()
                lines.thread.join()

    return bar(), done


def _runs_text(finished: int, total: int, elapsed: float) -> str:
    """``3 of 40 runs, about 25 s left`` (the time left at the pace so far; none before the
    first run has finished)."""
    text = f"{finished} of {total} runs"
    if 0 < finished < total:
        text += f", about {elapsed * (total - finished) / finished:.0f} s left"
    return text


@app.command("sweep")
def sweep_cmd(
    mission_arg: MissionArgument = None,
    mission_opt: MissionOption = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="Sweep folder to write.")]
    = Path("sweep"),
    agents: Annotated[str, typer.Option(help="Fleet sizes: a range 2:12 (2:12:2) or a list 4,8.")]
    = "2:12",
    seed_count: Annotated[int, typer.Option(
        "--seed-count", help="Seeds per combination (starts and planner).", min=1)] = 4,
    standoff: Annotated[str | None, typer.Option(
        "--standoff", help="Stand-offs D in m, e.g. 3,4,5 (default: the mission's "
        "footprint.D).")] = None,
    target_seen: Annotated[float, typer.Option(
        help="Share of landmarks seen by any agent a fleet must reach.")] = 0.9,
    duration: Annotated[float | None, typer.Option(
        help="Simulated time limit per run in s (default: planner.duration).")] = None,
    landmarks: Annotated[Path | None, typer.Option(
        help="Landmark PLY to plan on (default: the mission's landmarks, else extract).")]
    = None,
    scheduler: Annotated[str | None, typer.Option(
        help="Address of a running dask scheduler, e.g. tls://host:8786 with --security "
        "(tcp:// only on this machine unless --insecure; default: an embedded cluster on this "
        "machine).")] = None,
    security: Security = None,
    insecure: Insecure = False,
    workers: Annotated[int | None, typer.Option(
        help="Worker processes of the embedded cluster (default: one per core); with "
        "--scheduler, how many workers to wait for.", min=1)] = None,
    force: Force = False,
    seeds_old: Annotated[int | None, typer.Option("--seeds", hidden=True, min=1)] = None,
    d_old: Annotated[str | None, typer.Option("--D", hidden=True)] = None,
) -> None:
    """Plan and audit every fleet size x stand-off x seed; recommend the smallest fleet
    that sees --target-seen of the structure.

    Each run is a Dask task: by default on an embedded cluster of one single-threaded worker
    process per core, or on the workers of --scheduler. Writes sweep.csv, timing.csv,
    sweep.yaml, sweep.png and best/<n>/ (the best plan of each fleet size, with its
    mission.yaml) into the sweep folder. Ctrl-C keeps the finished runs.

    Example:  covplan sweep -m missions/paper_sim.yaml -o sweep --agents 2:3 --seed-count 2 --duration 20
    """
    from covplan.mission import load_mission
    from covplan.sweep.folder import write_sweep
    from covplan.sweep.sweep import Cluster, SweepOptions, sweep

    with errors():
        mission = pick_mission(mission_arg, mission_opt)
        if seeds_old is not None:
            deprecated("--seeds", "--seed-count")
            seed_count = seeds_old
        if d_old is not None:
            deprecated("--D", "--standoff")
            standoff = d_old
        m = load_mission(mission)
        tls = check_cluster(scheduler, security, insecure, m.sweep.security)
        counts = parse_counts(agents)
        Ds = parse_floats(standoff, "--standoff") if standoff is not None else None
        if Ds is not None and not all(0 < d < float("inf") for d in Ds):
            raise InputError(f"--standoff: expected stand-offs > 0 m, got {standoff}")
        inputs = [mission, landmarks]
        check_output_folder(output, "sweep", inputs, force)
        with stages("sweep") as progress:
            lm, source = load_landmarks_for(m, landmarks, progress)
        options = SweepOptions(counts, seed_count, Ds, target_seen, duration)
        bar, done = run_progress("sweep")
        with bar:
            res = sweep(m, lm, options, Cluster(scheduler, workers, tls, insecure), done,
                        started=lambda where: err.print(f"sweep: {where}"))
        write_sweep(output, res, m, lm, source, inputs, force)
        print_sweep_summary(res, output)
        if res.interrupted:
            err.print(f"[yellow]interrupted:[/] {len(res.results)} of {len(res.runs)} runs "
                      f"finished; the partial sweep was written to {output}")
            raise typer.Exit(130)


def print_sweep_summary(res, output: Path) -> None:  # type: ignore[no-untyped-def]
    t = Table(title=f"covplan sweep -> {output} ({res.where})", title_justify="left")
    for col in ("agents", "D (m)", "best seed", "seen by any", "seen by owner", "Cov",
                "converged"):
        t.add_column(col, justify="right")
    for r in res.best_per_combination():
        t.add_row(str(r.run.agents), f"{r.run.D:g}", str(r.run.seed), f"{100 * r.seen_by_any:.1f}%",
                  f"{100 * r.seen_by_owner:.1f}%", f"{r.total_cov:.6g}",
                  "yes" if r.converged else "no")
    out.print(t)
    rec = res.recommendation()
    if rec is not None:
        out.print(f"[green]recommended:[/] {rec.run.agents} agents at D = {rec.run.D:g} m "
                  f"(seed {rec.run.seed}) see {100 * rec.seen_by_any:.1f}% of the landmarks; "
                  f"plan in {output / 'best' / str(rec.run.agents)}")
    else:
        out.print(f"[yellow]no recommendation:[/] no fleet's best run reaches "
                  f"{100 * res.options.target_seen:g}% seen (see {output / 'sweep.yaml'})")
    wall = sum(r.wall for r in res.ordered())
    out.print(f"{len(res.results)} of {len(res.runs)} runs, {wall:.1f} s of planning")
