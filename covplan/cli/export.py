"""`covplan export`: a trajectory folder -> QGroundControl plans, autopilot missions, map files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from covplan.cli._app import Force, app, check_output_folder, err, errors, out


def geo_from_landmarks(m, traj):  # type: ignore[no-untyped-def]
    """``geo: from-structure`` resolved as plan resolved it: from the landmarks the trajectories
    were planned on (the plan folder's landmarks.ply beside TRAJ_DIR), else the mission's."""
    from covplan.cli.extract import load_landmarks_for, mission_with_geo

    planned = traj.folder.parent / str(traj.doc.get("plan", "")) / "landmarks.ply"
    lm, source = load_landmarks_for(m, planned if planned.is_file() else None)
    return mission_with_geo(m, lm, source)


@app.command("export")
def export_cmd(
    traj_dir: Annotated[Path, typer.Argument(help="Trajectory folder from `covplan smooth`.",
                                             show_default=False)],
    mission: Annotated[Path, typer.Option("--mission", "-m", help="Mission YAML (needs `geo`).",
                                          show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Export folder to write.",
                                         show_default=False)],
    fmt: Annotated[str, typer.Option("--format", help="Comma-separated: qgc, mission, kml, "
                                     "geojson.")] = "qgc,mission,kml,geojson",
    autopilot: Annotated[str | None, typer.Option(help="Autopilot of the missions: px4 | "
                                                "ardupilot (default: export.autopilot).")]
    = None,
    tolerance: Annotated[float | None, typer.Option(help="Largest deviation of the waypoint path "
                                                    "from the trajectory, m (default: 0.1).")] = None,
    speed: Annotated[float | None, typer.Option(help="Leg speed, m/s (default: each "
                                                "vehicle's mean).")]
    = None,
    stagger: Annotated[float | None, typer.Option(help="Vehicle k starts k * STAGGER s later "
                                                  "(default: 0).")] = None,
    capture: Annotated[bool | None, typer.Option("--capture/--no-capture", help="A camera "
                                                 "capture at the final pose.")] = None,
    force: Force = False,
) -> None:
    """Write every vehicle's mission for QGroundControl / MAVProxy / Mission Planner, and maps.

    Waypoints thinned from the smoothed trajectory (within --tolerance), heading and camera
    pitch per waypoint, the trajectory's speed, the final pose held for fly.hold s, then
    fly.on_finish; the planner's keep-in box as a geofence. The separation between vehicles
    is re-checked along the waypoint legs at the exported speeds (a mission follows waypoints,
    not the TOPPRA clock): every place it falls below rho is reported, with a --stagger that
    restores it.

    Example:  covplan export pier/traj -m missions/pier.yaml -o pier/export
    """
    from covplan.errors import InputError
    from covplan.export.export import export_fleet, parse_formats, place
    from covplan.export.items import ExportOptions
    from covplan.io.folders import write_folder
    from covplan.mission import AUTOPILOTS, load_mission
    from covplan.smooth.folder import read_trajectories

    with errors():
        formats = parse_formats(fmt)
        if autopilot is not None and autopilot not in AUTOPILOTS:
            raise InputError(f"--autopilot: expected px4 or ardupilot, got {autopilot!r}")
        for key, val in (("tolerance", tolerance), ("speed", speed)):
            if val is not None and not val > 0:
                raise InputError(f"--{key}: expected a value > 0, got {val:g}")
        if stagger is not None and stagger < 0:
            raise InputError(f"--stagger: expected a value >= 0, got {stagger:g}")
        m = load_mission(mission)
        opt = ExportOptions.from_mission(m, autopilot=autopilot, tolerance=tolerance, speed=speed,
                                         stagger=stagger, capture=capture)
        traj = read_trajectories(traj_dir)
        cert = traj.doc.get("plan_certificate")
        if isinstance(cert, dict) and cert.get("passed") is False:
            from covplan.cli.smooth import warn_uncertified

            warn_uncertified(traj_dir, [str(f) for f in cert.get("failed") or []])
        if m.geo is None and m.geo_from_structure:
            m = geo_from_landmarks(m, traj)
        check_output_folder(output, "export", [traj_dir, mission], force)
        res = export_fleet(traj, m, opt, formats)
        write_folder(output, res.files, "export", [traj_dir, mission], force)
        t = Table(title=f"covplan export -> {output} ({opt.autopilot})", title_justify="left")
        for col in ("vehicle", "items", "waypoints", "speed", "start delay", "modelled duration"):
            t.add_column(col, justify="left" if col == "vehicle" else "right")
        for vm in res.vehicles:
            t.add_row(vm.name, str(len(vm.items)), str(len(vm.waypoints)), f"{vm.speed:g} m/s",
                      f"{vm.delay:g} s", f"{res.separation.durations[vm.name]:.1f} s")
        out.print(t)
        sep = res.separation
        if sep.pair:
            out.print(f"closest pair along the waypoint legs: {sep.pair[0]}-{sep.pair[1]} "
                      f"{sep.min_distance:.3f} m at t={sep.t:.1f} s (rho {sep.rho:g} m)")
        for c in sep.below:
            where = place(c.where, m)
            err.print(f"[yellow]warning:[/] {c.a} and {c.b} come within {c.distance:.2f} m "
                      f"(< rho {sep.rho:g} m) at t={c.t:.1f} s (from {c.t_from:.1f} to "
                      f"{c.t_to:.1f} s) near world ({c.where[0]:.2f}, {c.where[1]:.2f}, "
                      f"{c.where[2]:.2f}) m, lat {where['lat']:.7f} lon {where['lon']:.7f}",
                      soft_wrap=True)
        if sep.below:
            hint = (f"--stagger {res.suggested_stagger:g} restores rho along the modelled legs"
                    if res.suggested_stagger is not None else
                    "no stagger up to 120 s restores it: re-plan or lower the speed")
            err.print(f"[yellow]warning:[/] the missions follow waypoints at a speed, not the "
                      f"smoothed clock; {hint}", soft_wrap=True)
        out.print(f"wrote {', '.join(sorted(res.files))}")
