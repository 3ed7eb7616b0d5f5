"""`covplan report`: figures and a coverage audit of any folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from covplan.cli._app import Force, app, check_output_folder, errors, out, stages


@app.command("report")
def report_cmd(
    path: Annotated[Path, typer.Argument(help="A plan, trajectory or flight folder, or the "
                                         "output folder of `covplan run`.", show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Report folder to write.")]
    = Path("report"),
    mission: Annotated[Path | None, typer.Option(
        "--mission", "-m", help="Mission YAML: per-agent footprints, camera, structure mesh.")]
    = None,
    fmt: Annotated[str, typer.Option("--format", help="Figure format: png | svg.")] = "png",
    html: Annotated[bool, typer.Option("--html/--no-html", help="Write report.html.")] = True,
    force: Force = False,
) -> None:
    """See and trust a plan before anything flies: the paper's figures and a coverage audit.

    footprint (Fig. 1), snapshots (Fig. 2), coverage (Fig. 3), trajectories (Fig. 7),
    flight_coverage (Fig. 8), report.html, audit.yaml and unseen.ply.

    Example:  covplan report out -m missions/paper_sim.yaml -o out/report
    """
    from covplan.io.folders import atomic_folder
    from covplan.mission import load_mission
    from covplan.report.report import find_folders, make_report

    with errors():
        m = load_mission(mission) if mission is not None else None
        inputs = [*find_folders(path), mission,
                  m.structure.path if m is not None and m.structure else None]
        check_output_folder(output, "report", inputs, force)
        with atomic_folder(output, "report", inputs, force) as tmp, \
                stages("report") as progress:
            doc, files = make_report(path, m, tmp, fmt, html, progress)
        print_audit(doc, output, [output / f.name for f in files])


def print_audit(doc: dict, output: Path, files: list[Path]) -> None:
    t = Table(title=f"covplan report -> {output}", title_justify="left")
    for col in ("agent", "landmarks", "stand-off median (min-max)", "D", "view angle median/p90",
                "seen by owner"):
        t.add_column(col)
    for a in doc["agents"]:
        s, v = a["standoff"], a["view_angle_deg"]
        t.add_row(a["name"], str(a["landmarks"]), f"{s['median']} ({s['min']}-{s['max']}) m",
                  f"{s['D']:g}", f"{v['median']} / {v['p90']} deg", f"{a['seen_by_owner']:.1%}")
    out.print(t)
    c, v, sf = doc["coverage"], doc["voronoi"], doc["safety"]
    out.print(f"Voronoi certificate: {'passed' if v['passed'] else '[red]FAILED[/]'} (max vis gap "
              f"{v['max_vis_gap']}, max gradient {v['max_gradient']})")
    out.print(f"seen: {c['seen_by_owner']:.1%} of {c['landmarks']} landmarks by their owner, "
              f"{c['seen_by_any']:.1%} by any agent; {c['unseen']} unseen -> unseen.ply "
              f"(surface: {doc['surface']})")
    why = c.get("unseen_by_owner_why")
    if why:
        out.print("not seen by their owner, why: " + ", ".join(
            f"{k.replace('_', ' ')} {n}" for k, n in why.items()))
    if c.get("standoff_outside_band"):
        out.print(f"[yellow]median stand-off outside the camera's band:[/] "
                  f"{', '.join(c['standoff_outside_band'])}")
    for kind in ("planned", "smoothed", "flown"):
        if kind in sf:
            k = sf[kind]
            out.print(f"safety ({kind}): closest agents {k['between_agents']} m "
                      f"{k['pair'] or ''}, closest to the structure {k['to_structure']} m "
                      f"(rho {sf['rho']:g})")
    out.print(f"safety: {'passed' if sf['passed'] else '[red]FAILED[/]'}"
              + "".join(f"; {f}" for f in sf.get("failures", [])), soft_wrap=True)
    out.print("wrote " + ", ".join(f.name for f in files))
