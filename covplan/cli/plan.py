"""`covplan plan`: a mission + landmarks -> a plan folder."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from covplan.cli._app import (
    Background,
    Force,
    MissionArgument,
    MissionOption,
    app,
    check_number,
    check_output_folder,
    err,
    errors,
    interruptible,
    out,
    pick_mission,
    progress_bar,
    stages,
)
from covplan.cli._cluster import Insecure, check_cluster
from covplan.cli._cluster import Security as SweepSecurity
from covplan.cli.extract import load_landmarks_for, mission_inputs, mission_with_geo
from covplan.errors import NotConvergedError


@app.command("plan")
def plan_cmd(
    mission_arg: MissionArgument = None,
    mission_opt: MissionOption = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="Plan folder to write.")]
    = Path("plan"),
    landmarks: Annotated[Path | None, typer.Option(
        help="Landmark PLY to plan on (default: the mission's landmarks, else extract).")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed (default: planner.seed).")] = None,
    duration: Annotated[float | None, typer.Option(
        help="Simulated time limit in s (default: planner.duration).")] = None,
    record_every: Annotated[int | None, typer.Option(
        help="Keep every N-th integration step in paths.csv (default: every step, or as few "
        "as keep the recorded paths within 1,000,000 rows, said when so).", min=1)] = None,
    strict: Annotated[bool, typer.Option("--strict", help="Exit 3 if the team does not "
                                         "converge to a Voronoi tessellation.")] = False,
    starts: Annotated[int, typer.Option(
        help="Best of K runs: run 0 from the mission's starts, runs 1..K-1 from seeded "
        "perturbations of them; keeps the highest total Cov (runs on Dask).", min=1)] = 1,
    scheduler: Annotated[str | None, typer.Option(
        help="Address of a running dask scheduler for --starts, e.g. tls://host:8786 with "
        "--security (default: an embedded cluster).")] = None,
    security: SweepSecurity = None,
    insecure: Insecure = False,
    workers: Annotated[int | None, typer.Option(
        help="Worker processes of the embedded cluster for --starts (default: one per "
        "core).", min=1)] = None,
    force: Force = False,
) -> None:
    """Run the paper's distributed coverage algorithm offline until a Voronoi tessellation.

    Each agent climbs the gradient of its own coverage; agents exchange landmarks pairwise;
    collision avoidance keeps them apart. Writes plan.yaml, paths.csv, coverage.csv,
    exchanges.csv, assignment.csv and landmarks.ply into the plan folder. Ctrl-C stops
    within a second, writes nothing and exits 130.

    With --starts K the plan is the best of K runs; plan.yaml's `starts` lists every run's
    Cov and the one kept.

    Example:  covplan plan -m missions/paper_sim.yaml -o plan
    """
    with errors():
        mission = pick_mission(mission_arg, mission_opt)
        check_number("--duration", duration, lo=0.0, lo_open=True)  # its work: budget.py
        check_number("--seed", seed, lo=0, hi=2**32 - 1)
        tls = check_cluster(scheduler, security, insecure) if starts > 1 else None
        # The compiled kernels load (about a second of compiler work that no signal can
        # interrupt) on a thread while the inputs are read; the planner's modules are
        # imported there, and here only once it is done.
        loading = Background(_load_planner)
        from covplan.mission import load_mission
        from covplan.plan.budget import recording

        m = load_mission(mission)
        inputs = [*mission_inputs(m), landmarks]
        check_output_folder(output, "plan", inputs, force)
        every, note = recording(m, duration, record_every)  # bounded work, before any
        if note:
            err.print(f"[yellow]note:[/] {note}", soft_wrap=True)
        with stages("plan") as progress:
            lm, source = load_landmarks_for(m, landmarks, progress)
            m = mission_with_geo(m, lm, source)
            progress("loading the compiled kernels")
            with interruptible() as check:
                loading.wait(check)
            from covplan.plan.planner import plan, validate

            validate(m, lm)  # a bad start is one line, before the planner's progress
        if starts > 1:
            result = best_of_k(m, lm, source, output, starts, seed, duration, every,
                               (scheduler, workers, tls, insecure), inputs, force)
            if strict and not result.converged:
                raise NotConvergedError(f"{mission}: the best of {starts} starts did not converge "
                                        f"({result.reason}); the plan was written to {output}")
            return
        total = m.planner.duration if duration is None else duration
        t0 = time.perf_counter()
        with progress_bar("plan", total) as update, interruptible() as check:

            def tick(t: float, _dur: float, cov: float) -> None:
                check()
                update(f"t={t:.1f}/{total:g} s  Cov {cov:.6g}", t)

            result = plan(m, lm, seed=seed, duration=duration, record_every=every,
                          progress=tick, surface=sight_surface(m, lm))
        wall = time.perf_counter() - t0
        from covplan.io.folders import write_folder
        from covplan.plan.folder import plan_files

        write_folder(output, plan_files(result, lm, m.name, m.source, source), "plan", inputs,
                     force)
        print_plan_summary(result, output, len(lm), wall)
        if strict and not result.converged:
            raise NotConvergedError(f"{mission}: did not converge ({result.reason}); the plan "
                                    f"was written to {output}")


def best_of_k(m, lm, source: str, output: Path, starts: int, seed: int | None,  # type: ignore[no-untyped-def]
              duration: float | None, record_every: int, where: tuple,
              inputs: list, force: bool):  # type: ignore[no-untyped-def]
    """`covplan plan --starts K`: K runs as Dask tasks, the best one written. ``where``: the
    fields of the :class:`covplan.sweep.sweep.Cluster` to run them on."""
    from covplan.cli.sweep import run_progress
    from covplan.io.folders import write_folder
    from covplan.plan.folder import plan_files
    from covplan.sweep.folder import starts_plan_yaml
    from covplan.sweep.sweep import Cluster, best_of_starts

    t0 = time.perf_counter()
    bar, done = run_progress("plan --starts")
    with bar:
        res = best_of_starts(m, lm, starts, seed=seed, duration=duration,
                             record_every=record_every, cluster=Cluster(*where),
                             done=done)
    wall = time.perf_counter() - t0
    best = res.best
    files = plan_files(best.plan, lm, m.name, m.source, source)
    files["plan.yaml"] = starts_plan_yaml(str(files["plan.yaml"]), res)
    write_folder(output, files, "plan", inputs, force)
    print_plan_summary(best.plan, output, len(lm), wall)
    covs = ", ".join(f"{r.total_cov:.6g}" + ("*" if r.run.index == res.kept else "")
                     for r in res.runs)
    out.print(f"best of {starts} starts ({res.where}): kept run {res.kept}; Cov per run: {covs}")
    return best.plan


def _load_planner() -> None:
    """Load the planner's compiled kernels (run on a thread, beside the input reading),
    compiled first on a cold cache (compile_planner)."""
    from covplan.plan.planner import warm_up

    compile_planner()
    warm_up()


def compile_planner() -> None:
    """On a cold cache (a fresh install): say so on one line and compile the planner's
    kernels into the cache, in two processes where there are two cores
    (covplan.plan._numba.compile_ahead). Runs nothing compiled in this process."""
    import os

    from covplan.plan import _numba, kernels

    # every plan integrates (advance) and sums one pose's coverage (agent_sum): once those
    # two are in the cache, so is what the warm-up compiles (they are in one source file)
    if not _numba.cache_is_warm(kernels, ("advance", "agent_sum")):
        processes = min(2, os.cpu_count() or 1)
        err.print(f"compiling the planner's kernels once, about "
                  f"{_numba.compile_estimate(processes):.0f} s", soft_wrap=True)
        if processes > 1:
            _numba.compile_ahead(processes)


def sight_surface(m, lm):  # type: ignore[no-untyped-def]
    """The structure for planner.line_of_sight (covplan.io.surface.Surface): the mission's
    mesh, else through the landmarks; None when the mission plans without line of sight."""
    from covplan.io.surface import structure_surface

    if not m.planner.line_of_sight:
        return None
    if m.structure is None:
        return structure_surface(None, lm)
    from covplan.io.survey import UNIT_FACTORS

    units = m.structure.options.units  # a mesh carries no CRS: structure.units or metres
    return structure_surface(m.structure.path, lm, m.structure.options.offset,
                             UNIT_FACTORS.get(units, 1.0))


def print_plan_summary(result, output: Path, m: int, wall: float) -> None:  # type: ignore[no-untyped-def]
    import numpy as np

    counts = np.bincount(result.owner, minlength=len(result.names))
    t = Table(title=f"covplan plan -> {output}", title_justify="left")
    for col in ("agent", "position (m)", "direction", "landmarks", "cov", "gradient p/u", "held"):
        t.add_column(col, justify="right" if col not in ("agent",) else "left")
    for i, name in enumerate(result.names):
        if not result.present[i]:
            t.add_row(name, "(left)", "", "", "", "", "")
            continue
        p, u = result.positions[i], result.directions[i]
        g = result.gradients[i]
        t.add_row(name, f"{p[0]:.2f} {p[1]:.2f} {p[2]:.2f}", f"{u[0]:.2f} {u[1]:.2f} {u[2]:.2f}",
                  str(counts[i]), f"{result.covs[i]:.5g}", f"{g[0]:.1e} / {g[1]:.1e}",
                  "yes" if result.held[i] else "")
    out.print(t)
    status = "[green]converged[/]" if result.converged else "[yellow]not converged[/]"
    moved = sum(e.moved for e in result.exchanges)
    out.print(f"{status}: {result.reason}")
    out.print(f"total Cov {result.total:.6g} over {m} landmarks; {len(result.exchanges)} exchanges "
              f"moved {moved} landmarks; max vis gap {result.max_vis_gap:.3g} (min_gain "
              f"{result.params['planner']['exchange']['min_gain']}); "
              f"{result.steps} steps in {wall:.2f} s")
    if result.min_separation_pair:
        a, b = result.min_separation_pair
        out.print(f"closest agents: {a}-{b} {result.min_separation:.3f} m at "
                  f"t={result.min_separation_t:.2f} s; closest to the structure "
                  f"{result.min_structure_distance:.3f} m")
