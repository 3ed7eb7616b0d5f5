"""`covplan upload`: an export folder's missions and fences onto the vehicles, verified."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from covplan.cli._app import app, err, errors, out


@app.command("upload")
def upload_cmd(
    export_dir: Annotated[Path, typer.Argument(help="Export folder from `covplan export`.",
                                               show_default=False)],
    mission: Annotated[Path, typer.Option("--mission", "-m", help="Mission YAML (vehicles' "
                                          "connections).", show_default=False)],
    vehicle: Annotated[list[str] | None, typer.Option(
        "--vehicle", help="NAME=CONNECTION, overriding the mission (repeatable).")] = None,
) -> None:
    """Upload every vehicle's mission and fence over MAVLink, read them back and compare.

    The mission protocol (MISSION_COUNT, MISSION_REQUEST_INT, MISSION_ITEM_INT, MISSION_ACK)
    with retries and timeouts, for the mission and the fence (MAV_MISSION_TYPE_FENCE). Then
    `covplan fly --auto` starts them, or QGroundControl does.

    Example:  covplan upload pier/export -m missions/pier.yaml --vehicle p1=udpin:127.0.0.1:14560 \
--vehicle p2=udpin:127.0.0.1:14561 --vehicle p3=udpin:127.0.0.1:14562
    """
    from covplan.cli.fly import parse_vehicle_overrides
    from covplan.errors import InputError
    from covplan.export.upload import read_export, upload_fleet
    from covplan.fly.mission_protocol import MissionError
    from covplan.fly.signing import vehicle_keys
    from covplan.mission import load_mission

    with errors():
        m = load_mission(mission)
        overrides = parse_vehicle_overrides(vehicle or [])
        _, plans = read_export(export_dir)
        unknown = sorted(set(overrides) - set(plans))
        if unknown:
            raise InputError(f"--vehicle: no vehicle named {', '.join(unknown)} in {export_dir} "
                             f"(vehicles: {', '.join(plans)})")
        conns = {n: v.connection for n, v in m.fly.vehicles.items()}
        conns.update(overrides)
        airborne = frozenset(n for n, v in m.fly.vehicles.items() if v.airborne_start)
        results = upload_fleet(export_dir, conns, max_transit=m.fly.max_transit,
                               airborne=airborne, keys=vehicle_keys(m.fly, plans))
        t = Table(title=f"covplan upload {export_dir}", title_justify="left")
        for col in ("vehicle", "autopilot", "mission items", "heights", "fence items",
                    "fence altitude", "parameters", "resent", "read back"):
            t.add_column(col)
        for r in results:
            resent = sum(s.resent + s.duplicates for s in (r.mission, r.fence) if s is not None)
            t.add_row(r.name, r.autopilot, "" if r.mission is None else str(r.mission.items),
                      "" if r.mission is None else ("above home" if r.ground is None else
                                                    f"on {r.ground:.2f} m AMSL"),
                      "" if r.fence is None else str(r.fence.items),
                      "" if r.fence_alt is None else f"{r.fence_alt[0]} {r.fence_alt[1]:g} m",
                      " ".join(f"{k} {v:g}" for k, v in r.params.items()),
                      str(resent),
                      "[green]identical[/]" if r.ok else "[red]failed[/]")
        out.print(t)
        for r in results:
            for text in r.statustexts:
                err.print(f"[dim]{r.name}: {text}[/]")
            for d in r.differences[:10]:
                err.print(f"{r.name}: read-back differs: {d}")
        refused = [line for r in results for line in r.refused]
        if refused:
            raise MissionError("\n  ".join(["upload refused (nothing sent to them):", *refused]))
        bad = [r for r in results if not r.ok]
        if bad:
            first = bad[0]
            why = first.error or f"the read-back differs ({first.differences[0]})"
            raise MissionError(f"upload failed for {', '.join(r.name for r in bad)}: "
                               f"{first.name}: {why}")
