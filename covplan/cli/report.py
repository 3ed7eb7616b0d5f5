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
    """See and trust a plan before anything flies: verdicts, the paper's figures and an audit.

    Leads with four verdicts (certificate, safety, tracking, seen), each green, amber or red
    with its thresholds; then footprint (Fig. 1), snapshots (Fig. 2), coverage (Fig. 3),
    trajectories (Fig. 7), flight_coverage (Fig. 8), report.html, audit.yaml and unseen.ply.

    Example:  covplan report out -m missions/frost_lab.yaml -o out/report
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


LEVEL_STYLE = {"green": "bold green", "amber": "bold yellow", "red": "bold red",
               "grey": "bold"}


def print_audit(doc: dict, output: Path, files: list[Path]) -> None:
    """The verdicts first (as report.html and audit.yaml's ``verdicts`` word them), then the
    per-agent table, then what was written. Lines are never cut (soft wrap)."""
    from rich.console import Console
    from rich.markup import escape
    from rich.measure import Measurement

    from covplan.report.verdicts import degrees, metres, pct

    out.print(f"covplan report -> {output}", soft_wrap=True)
    width = max(len(v["what"]) for v in doc["verdicts"])
    for v in doc["verdicts"]:
        lv = v["verdict"]
        out.print(f"{v['what'].capitalize():<{width}}  [{LEVEL_STYLE[lv]}]{lv.upper():<5}[/]  "
                  f"{escape(v['summary'])}", soft_wrap=True)
        for d in v["details"]:
            out.print(f"    {escape(d)}", soft_wrap=True)
        out.print(f"    [dim]{escape(v['thresholds'])}[/]", soft_wrap=True)
    t = Table(title="per agent", title_justify="left")
    for col in ("agent", "landmarks", "stand-off median (min to max)", "D",
                "view angle median / p90", "seen by owner"):
        t.add_column(col, no_wrap=True)
    for a in doc["agents"]:
        s, v = a["standoff"], a["view_angle_deg"]
        t.add_row(a["name"], str(a["landmarks"]),
                  f"{metres(s['median'])} ({metres(s['min'])} to {metres(s['max'])})",
                  metres(s["D"]), f"{degrees(v['median'])} / {degrees(v['p90'])}",
                  pct(a["seen_by_owner"]))
    # at its natural width, never cut to the console's (80 columns off a terminal)
    natural = Measurement.get(out, out.options.update(max_width=1000), t).maximum
    wide = Console(file=out.file, width=max(out.width, natural), highlight=False,
                   force_terminal=out.is_terminal, no_color=out.no_color)
    wide.print(t)
    out.print(f"unseen by every agent: {doc['coverage']['unseen']} -> unseen.ply (surface: "
              f"{doc['surface']})", soft_wrap=True)
    out.print("wrote " + ", ".join(f.name for f in files), soft_wrap=True)
