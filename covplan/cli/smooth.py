"""`covplan smooth`: a plan folder -> a trajectory folder."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from covplan.cli._app import Force, app, check_output_folder, err, errors, out, progress_bar
from covplan.errors import InputError


@app.command("smooth")
def smooth_cmd(
    plan_dir: Annotated[Path, typer.Argument(help="Plan folder from `covplan plan`.",
                                             show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Trajectory folder to write.")]
    = Path("traj"),
    mission: Annotated[Path | None, typer.Option(
        "--mission", "-m", help="Mission YAML: its `smooth` settings.")] = None,
    speed: Annotated[float | None, typer.Option(help="Speed-norm bound, m/s (default: 0.5).")] = None,
    accel: Annotated[float | None, typer.Option(help="Acceleration-norm bound, m/s^2 (default: "
                                                "1.0).")]
    = None,
    yaw_rate: Annotated[float | None, typer.Option(help="Yaw-rate bound, rad/s (default: 1.0).")] = None,
    rate: Annotated[float | None, typer.Option(help="Sampling rate of the references, "
                                               "10-1000 Hz (default: 200).")] = None,
    sync: Annotated[str | None, typer.Option(
        help="auto | always | never: retime the agents whose paths interact with one common "
        "time map (auto: where retiming each on its own brings a pair under rho; default: auto).")]
    = None,
    force: Force = False,
) -> None:
    """Time-parameterize the plan's paths with TOPPRA into position-velocity-yaw references.

    The speed bound holds on the norm; acceleration and yaw rate are bounded; every agent
    starts and ends at rest; all agents share one mission clock on which they are kept at
    least rho apart (departures are delayed where needed).

    Example:  covplan smooth plan -o traj -m missions/paper_sim.yaml
    """
    from covplan.mission import load_mission
    from covplan.mission.smooth import RATE_RANGE, SYNC
    from covplan.smooth.smooth import SmoothOptions

    with errors():
        opt = SmoothOptions()
        if mission is not None:
            opt = SmoothOptions.from_mission(load_mission(mission).smooth)
        for key, val in (("speed", speed), ("accel", accel), ("yaw_rate", yaw_rate),
                         ("rate", rate)):
            if val is not None:
                if not 0 < val < float("inf"):
                    raise InputError(f"--{key.replace('_', '-')}: expected a value > 0, got {val:g}")
                opt = dataclasses.replace(opt, **{key: val})
        if rate is not None and not RATE_RANGE[0] <= rate <= RATE_RANGE[1]:
            raise InputError(f"--rate: expected {RATE_RANGE[0]:g} to {RATE_RANGE[1]:g} Hz (the "
                             f"rates a position controller takes references at), got {rate:g}")
        if sync is not None:
            if sync not in SYNC:
                raise InputError(f"--sync: expected one of {', '.join(SYNC)}, got {sync!r}")
            opt = dataclasses.replace(opt, sync=sync)
        inputs = [plan_dir, mission]
        check_output_folder(output, "traj", inputs, force)
        print_smooth_summary(smooth_folder(plan_dir, output, opt, inputs, force), output)


def smooth_folder(plan_dir: Path, output: Path, opt, inputs=(), force: bool = False,  # type: ignore[no-untyped-def]
                  shown: Path | None = None):
    """Read a plan folder, smooth it, write the trajectory folder; the SmoothResult.
    ``inputs`` / ``force``: the output-folder rule (covplan.io.folders). A plan that is not
    certified gives one warning line (naming ``shown``, else ``plan_dir``) and is recorded
    in smooth.yaml's plan_certificate.

    rho, the plan's own closest approach and the agents that left come from plan.yaml."""
    from covplan.io.folders import write_folder
    from covplan.plan.folder import certificate_failures, read_plan
    from covplan.smooth.folder import traj_files
    from covplan.smooth.smooth import smooth

    plan = read_plan(plan_dir)
    failed = certificate_failures(plan.doc)
    rho = float(plan.doc.get("parameters", {}).get("collision", {}).get("rho", 0.0))
    sep = plan.doc.get("separation", {}).get("min_between_agents")
    leavers = {a["name"] for a in plan.doc["agents"] if a.get("present") is False}
    with progress_bar("smooth", 1.0) as update:
        res = smooth(plan.names, plan.paths, leavers, rho,
                     float("inf") if sep is None else float(sep), opt, update)
        update("writing", 1.0)
        write_folder(output, traj_files(res, opt, plan_dir, leavers, failed), "traj",
                     [plan_dir, *inputs], force)
    if failed:  # (after the folder is in: a smooth that fails says only why)
        warn_uncertified(shown or plan_dir, failed)
    return res


def warn_uncertified(where: Path, failed: list[str]) -> None:
    """One warning line: the plan at ``where`` is not certified, and which checks failed."""
    err.print(f"[yellow]warning:[/] {where}: the plan is not certified (Voronoi "
              f"certificate: {'; '.join(failed)})", soft_wrap=True)


def print_smooth_summary(res, output: Path) -> None:  # type: ignore[no-untyped-def]
    import numpy as np

    t = Table(title=f"covplan smooth -> {output}", title_justify="left")
    for col in ("agent", "depart (s)", "duration (s)", "length (m)", "waypoints", "max speed",
                "max accel", "max yaw rate", "max deviation"):
        t.add_column(col, justify="left" if col == "agent" else "right")
    for a in res.agents:
        t.add_row(a.name, f"{a.start + a.delay:.2f}", f"{a.duration:.2f}", f"{a.length:.2f}",
                  "hold" if a.hold else str(a.waypoints),
                  f"{np.linalg.norm(a.velocity, axis=1).max():.3f}",
                  f"{np.linalg.norm(a.acceleration, axis=1).max():.3f}",
                  f"{np.abs(a.yaw_rate).max():.3f}", f"{a.max_deviation * 100:.1f} cm")
    out.print(t)
    if res.min_pair:
        out.print(f"closest pair on the mission clock: {res.min_pair[0]}-{res.min_pair[1]} "
                  f"{res.min_separation:.3f} m at t={res.min_t:.2f} s (required "
                  f"{res.required_separation:.3g} m)")
    for note in res.resolutions:
        err.print(f"[yellow]note:[/] {note}")
    out.print(f"smoothed in {res.seconds:.2f} s")
