"""`covplan run`: the whole pipeline into one folder."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated

import typer

from covplan.cli._app import (
    Background,
    Force,
    MissionArgument,
    MissionOption,
    app,
    check_number,
    err,
    errors,
    interruptible,
    out,
    pick_mission,
    progress_bar,
    stages,
)
from covplan.cli.extract import load_landmarks_for, mission_inputs, mission_with_geo
from covplan.cli.fly import fly_folder
from covplan.cli.plan import compile_planner
from covplan.cli.sim import free_udp_ports, sim_vehicles
from covplan.cli.smooth import smooth_folder
from covplan.errors import CovplanError, InputError, NotConvergedError


@app.command("run")
def run_cmd(
    mission_arg: MissionArgument = None,
    mission_opt: MissionOption = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="Output folder.")] = Path("out"),
    landmarks: Annotated[Path | None, typer.Option(
        help="Landmark PLY to plan on (default: the mission's landmarks, else extract).")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed (default: planner.seed).")] = None,
    duration: Annotated[float | None, typer.Option(
        help="Simulated time limit in s (default: planner.duration).")] = None,
    sim: Annotated[bool, typer.Option("--sim", help="Fly a simulated fleet started here.")]
    = False,
    autopilot: Annotated[str, typer.Option(help="Autopilot to simulate (with --sim): px4 | "
                                           "ardupilot.")]
    = "px4",
    strict: Annotated[bool, typer.Option("--strict", help="Exit 3 before smoothing if the "
                                         "plan is not certified (a Voronoi tessellation).")]
    = False,
    force: Force = False,
) -> None:
    """The whole pipeline: extract -> plan -> smooth -> fly, into OUT/{landmarks.ply, plan/,
    traj/, flight/}.

    The whole output is built in a temporary folder beside OUT and swapped in at the end: a
    failed run leaves OUT as it was and its partial output in OUT.failed-N. A plan that is
    not certified is a warning (recorded in traj/smooth.yaml), or with --strict stops the
    run before smoothing (exit 3).

    Example:  covplan run -m missions/frost_lab.yaml -o out --sim
    """
    with errors():
        from covplan.io.folders import staged_folder
        from covplan.mission import load_mission

        mission = pick_mission(mission_arg, mission_opt)
        check_number("--duration", duration, lo=0.0, lo_open=True)
        check_number("--seed", seed, lo=0, hi=2**32 - 1)
        # a cold cache compiles meanwhile, in other processes: kernels run on this thread only
        # (parallel kernels run from a second thread leave a second OpenMP team spinning
        # beside the flight's links)
        loading = Background(compile_planner)

        if autopilot not in ("px4", "ardupilot"):
            raise InputError(f"--autopilot: expected px4 or ardupilot, got {autopilot!r}")
        m = load_mission(mission)
        inputs = [*mission_inputs(m), landmarks]
        before = "is unchanged" if output.exists() else "was not created"
        try:
            with staged_folder(output, "run", inputs, force) as tmp:
                _run_into(tmp, output, m, mission, sim, autopilot, strict,
                          Stages(landmarks, seed, duration, loading))
        except CovplanError as exc:
            failed = getattr(exc, "covplan_failed", None)
            if failed is not None:
                exc.args = (f"{exc} (the run failed: {output} {before}; the partial output is "
                            f"in {output.parent / failed.name})", *exc.args[1:])
            raise


@dataclasses.dataclass(frozen=True)
class Stages:
    """What `covplan run` passes on to its stages: the landmark file (None: the mission's),
    the planner's seed and simulated duration in s (None: the mission's), and the kernels
    loading in the background (None: loaded on first use)."""

    landmarks: Path | None = None
    seed: int | None = None
    duration: float | None = None
    loading: Background | None = None


def _run_into(tmp: Path, output: Path, m, mission: Path, sim: bool, autopilot: str,  # type: ignore[no-untyped-def]
              strict: bool = False, given: Stages = Stages()) -> None:
    """The pipeline into ``tmp`` (the run folder being built); messages name ``output``."""
    from covplan.cli.plan import sight_surface
    from covplan.fly.sim import SimFleet, SimOptions
    from covplan.io.folders import write_folder
    from covplan.io.landmarks import write_landmarks
    from covplan.plan.budget import recording
    from covplan.plan.folder import plan_files
    from covplan.smooth.smooth import SmoothOptions

    lm_path = tmp / "landmarks.ply"
    with stages("extract") as progress:
        lm, source = load_landmarks_for(m, given.landmarks, progress)
        m = mission_with_geo(m, lm, source)
        write_landmarks(lm_path, lm)
    out.print(f"extract: {len(lm)} landmarks -> {output / 'landmarks.ply'}")
    every, note = recording(m, given.duration, None)
    if note:
        err.print(f"[yellow]note:[/] {note}", soft_wrap=True)
    total = m.planner.duration if given.duration is None else given.duration
    with progress_bar("plan", total) as update, interruptible() as check:
        if given.loading is not None:
            update("compiling the planner's kernels")
            given.loading.wait(check)
        from covplan.plan.planner import plan

        def tick(t: float, _dur: float, cov: float) -> None:
            check()  # Ctrl-C between kernel calls
            update(f"t={t:.1f}/{total:g} s  Cov {cov:.6g}", t)

        result = plan(m, lm, seed=given.seed, duration=given.duration, record_every=every,
                      progress=tick, surface=sight_surface(m, lm))
        write_folder(tmp / "plan", plan_files(result, lm, m.name, m.source, source), "plan")
    out.print(f"plan: {'converged' if result.converged else 'NOT converged'} ({result.reason})"
              f" -> {output / 'plan'}")
    if strict:
        from covplan.plan.folder import certificate_failures, read_plan_yaml

        failed = certificate_failures(read_plan_yaml(tmp / "plan" / "plan.yaml")[0])
        if failed:
            raise NotConvergedError(f"{mission}: the plan is not certified (Voronoi "
                                    f"certificate: {'; '.join(failed)}); --strict stops the "
                                    "run before smoothing")
    res = smooth_folder(tmp / "plan", tmp / "traj", SmoothOptions.from_mission(m.smooth),
                        shown=output / "plan")
    out.print(f"smooth: {len(res.agents)} agents, closest pair {res.min_separation:.2f} m -> "
              f"{output / 'traj'}")
    overrides: dict[str, str] = {}
    fleet = None
    if sim:
        names = [a.name for a in res.agents]
        ports = free_udp_ports(len(names))
        starts = {a.name: tuple(a.position[0]) for a in res.agents}
        origins = {n: v.origin for n, v in m.fly.vehicles.items()}
        fleet = SimFleet(sim_vehicles(names, starts, ports, origins, m.geo),
                         SimOptions(autopilot=autopilot, ready_delay=1.0)).start()
        overrides = {n: f"udpin:127.0.0.1:{port}" for n, port in zip(names, ports,
                                                                    strict=True)}
    try:
        fly_folder(tmp / "traj", mission, tmp / "flight", overrides, False,
                   shown=output / "flight")
    finally:
        if fleet is not None:
            fleet.stop()
