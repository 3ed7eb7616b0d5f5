"""`covplan extract`: a mesh or a scan -> a landmark file."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from covplan.cli._app import Force, app, check_number, check_output_file, err, errors, out, stages
from covplan.errors import InputError


@app.command("extract")
def extract_cmd(
    input: Annotated[Path | None, typer.Argument(
        help="Mesh (PLY, OBJ, STL, OFF, glTF) or point cloud (PLY, LAS, LAZ, E57, PCD, XYZ, PTS). "
        "Defaults to the mission's structure.path.", show_default=False)] = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="Landmark PLY to write.")]
    = Path("landmarks.ply"),
    mission: Annotated[Path | None, typer.Option(
        "--mission", "-m", help="Mission YAML: its structure settings.")] = None,
    voxel: Annotated[float | None, typer.Option(
        help="Voxel edge in m (level of detail).")] = None,
    k: Annotated[int | None, typer.Option(help="Neighbours for PCA normals.")] = None,
    z_min: Annotated[float | None, typer.Option(help="Keep landmarks at z >= this (m).")]
    = None,
    z_max: Annotated[float | None, typer.Option(help="Keep landmarks at z <= this (m).")]
    = None,
    max_landmarks: Annotated[int | None, typer.Option(
        help="Refuse to write more landmarks than this.")] = None,
    units: Annotated[str | None, typer.Option(
        help="Units of the input's coordinates: auto (the file's CRS; else m), m, ft or us-ft "
        "(overrides the CRS; structure.units).")] = None,
    ascii: Annotated[bool, typer.Option("--ascii", help="Write a text PLY.")] = False,
    force: Force = False,
    stats: Annotated[bool, typer.Option(
        "--stats", help="Print landmark statistics: count, spacing, ambiguous normals and how "
        "each was settled, edge refits, dropped points and landmarks.")] = False,
) -> None:
    """Turn a mesh or a scan into landmarks: points with outward unit normals.

    Survey clouds (LAS/LAZ, E57) are read in float64 and shifted by the mission's
    structure.offset (auto: to 100 m). Voxel-grid level of detail, PCA normals from the k
    nearest neighbours (refit at edges), oriented outwards (on non-convex structures too),
    the ground face dropped, optional crop.

    Example:  covplan extract examples/u_scan.ply -o u.ply --voxel 0.25 --k 12
    """
    from covplan.extract.extract import extract
    from covplan.io.landmarks import write_landmarks
    from covplan.mission import Crop, ExtractOptions, load_mission

    with errors():
        check_number("--voxel", voxel, lo=0.0, lo_open=True)
        check_number("--k", k, lo=3)
        check_number("--z-min", z_min)
        check_number("--z-max", z_max)
        check_number("--max-landmarks", max_landmarks, lo=1)
        options = ExtractOptions()
        if mission is not None:
            m = load_mission(mission)
            if m.structure is not None:
                options = m.structure.options
                if input is None:
                    input = m.structure.path
        if input is None:
            raise InputError("extract: give an INPUT file, or a --mission with structure.path")
        changes: dict = {}
        if voxel is not None:
            changes["voxel"] = voxel
        if k is not None:
            changes["k"] = k
        if max_landmarks is not None:
            changes["max_landmarks"] = max_landmarks
        if units is not None:
            from covplan.mission.structure import UNITS

            if units not in UNITS:
                raise InputError(f"--units: expected one of {', '.join(UNITS)}, got {units!r}")
            changes["units"] = units
        if z_min is not None or z_max is not None:
            crop = options.crop
            changes["crop"] = dataclasses.replace(
                crop, z_min=crop.z_min if z_min is None else z_min,
                z_max=crop.z_max if z_max is None else z_max)
            c = changes["crop"]
            if c.z_min is not None and c.z_max is not None and c.z_min >= c.z_max:
                raise InputError(f"--z-max: expected a value above z-min ({c.z_min:g}), got "
                                 f"{c.z_max:g}")
        options = dataclasses.replace(options, **changes)
        assert isinstance(options.crop, Crop)
        check_output_file(output, [input, mission], force)
        with stages("extract") as progress:
            result = extract(input, options, progress)
            t = time.perf_counter()
            progress(f"writing {output.name}")
            write_landmarks(output, result.landmarks, ascii=ascii)
            result.seconds["write"] = time.perf_counter() - t
        print_extract_summary(input, output, options, result)
        if stats:
            print_extract_stats(result)


def print_extract_summary(src: Path, dst: Path, options, result) -> None:  # type: ignore[no-untyped-def]
    o = result.orientation
    unit = "faces" if result.kind == "mesh" else "normals"
    t = Table(title=f"covplan extract: {src.name} -> {dst}", show_header=False, title_justify="left")
    t.add_column(style="bold")
    t.add_column()
    what = "triangles" if result.kind == "mesh" else "points"
    t.add_row("input", f"{result.kind}, {result.input_count} {what}")
    t.add_row("landmarks", str(len(result.landmarks)))
    lo, hi = result.bbox_min, result.bbox_max
    t.add_row("bounding box", f"[{lo[0]:.3f}, {lo[1]:.3f}, {lo[2]:.3f}] .. "
              f"[{hi[0]:.3f}, {hi[1]:.3f}, {hi[2]:.3f}] m")
    if result.offset.any() or result.crs:
        off = ", ".join(f"{x:.3f}" for x in result.offset)
        t.add_row("offset", f"[{off}] m subtracted" + (f" (crs {_short(result.crs)})"
                                                      if result.crs else ""))
    t.add_row("units", _units_text(result.units))
    t.add_row("voxel / k", f"{options.voxel:g} m / {options.k}")
    if result.dropped_class:
        t.add_row("classes", f"{', '.join(map(str, options.classes))}: {result.dropped_class} "
                  "points of other classes left out")
    if options.drop_underside:
        t.add_row("ground face", f"{result.dropped_underside} landmarks dropped (facing down "
                  "within one voxel of the lowest point)")
    t.add_row("ambiguous normals",
              f"{o.ambiguous} of {o.total} {unit} (by rays {o.by_rays}, by neighbours "
              f"{o.by_neighbours}, undecided {o.undecided})")
    t.add_row("seconds", f"{result.seconds['total']:.2f} (" + ", ".join(
        f"{k} {v:.2f}" for k, v in result.seconds.items() if k != "total") + ")")
    out.print(t)
    for w in result.warnings:
        err.print(f"[yellow]warning:[/] {w}")


_UNIT_SOURCE = {"crs": "from the CRS", "geotiff keys": "from the GeoTIFF keys",
                "structure.units": "from structure.units", "default": "none named: metres"}


def _units_text(u) -> str:  # type: ignore[no-untyped-def]
    """The units converted from, e.g. "us-ft, converted to m (x, y 0.3048006096 m per unit,
    z 0.3048006096 m per unit; from the CRS)"."""
    where = _UNIT_SOURCE.get(u.source, u.source)
    if u.is_metres():
        return f"m ({where})"
    return (f"{u.name}, converted to m (x, y {u.horizontal:.10g} m per unit, z "
            f"{u.vertical:.10g} m per unit; {where})")


def _short(text: str | None, n: int = 60) -> str:
    text = text or ""
    return text if len(text) <= n else text[: n - 3] + "..."


def print_extract_stats(result) -> None:  # type: ignore[no-untyped-def]
    """``--stats``: one row per figure, with its share where one applies."""
    from covplan.extract.extract import landmark_spacing

    o = result.orientation
    n = len(result.landmarks)
    unit = "faces" if result.kind == "mesh" else "landmarks"
    t = Table(title="landmark statistics", title_justify="left")
    t.add_column("figure", style="bold")
    t.add_column("count", justify="right")
    t.add_column("share", justify="right")
    t.add_column("note")

    def share(a: int, b: int) -> str:
        return f"{a / b:.1%}" if b else "-"

    t.add_row("landmarks", str(n), "", f"median spacing {landmark_spacing(result.landmarks.positions):.3f} m")
    u = result.units
    t.add_row("units", u.name, "", f"factor to metres: x, y {u.horizontal:.10g}, z "
              f"{u.vertical:.10g} ({_UNIT_SOURCE.get(u.source, u.source)})")
    t.add_row("ambiguous normals", str(o.ambiguous), share(o.ambiguous, o.total),
              f"of {o.total} {unit} the exterior test could not settle")
    t.add_row("  settled by ray escape", str(o.by_rays), share(o.by_rays, o.ambiguous), "")
    t.add_row("  settled by neighbours", str(o.by_neighbours), share(o.by_neighbours, o.ambiguous),
              "")
    t.add_row("  undecided", str(o.undecided), share(o.undecided, o.ambiguous),
              "kept a default sign")
    if result.kind == "cloud":
        t.add_row("edge refits", str(result.edge_refits), share(result.edge_refits, n),
                  "normals taken from their own face next to an edge")
    t.add_row("dropped: ground face", str(result.dropped_underside),
              share(result.dropped_underside, n + result.dropped_underside), "of the landmarks")
    t.add_row("dropped: other classes", str(result.dropped_class),
              share(result.dropped_class, result.input_count + result.dropped_class),
              "of the input points")
    out.print(t)



def mission_inputs(mission) -> list[Path]:  # type: ignore[no-untyped-def]
    """The files a mission reads: itself, its landmarks, structure and obstacle file."""
    return [p for p in (mission.source, mission.landmarks,
                        mission.structure.path if mission.structure else None) if p is not None]


def load_landmarks_for(mission, landmarks: Path | None, progress=None):  # type: ignore[no-untyped-def]
    """The landmark set of a mission: a file given on the command line or in the mission,
    else extracted from the mission's structure with its settings. Returns (landmarks,
    description of the source). First checks that no agent starts or joins inside the
    structure (when it is a closed mesh)."""
    from covplan.extract.extract import extract
    from covplan.extract.inside import check_outside_structure
    from covplan.io.landmarks import read_landmarks

    check_outside_structure(mission)
    src = landmarks or mission.landmarks
    if src is not None:
        return read_landmarks(src), str(src)
    if mission.structure is None:
        raise InputError(f"{mission.source}: the mission has neither 'landmarks' nor 'structure' "
                         "to take landmarks from")
    res = extract(mission.structure.path, mission.structure.options, progress)
    return res.landmarks, f"extracted from {mission.structure.path.name}"


def mission_with_geo(mission, lm, source: str):  # type: ignore[no-untyped-def]
    """The mission with ``geo: from-structure`` resolved from the landmarks' recorded offset
    and CRS (unchanged otherwise)."""
    from covplan.extract.extract import resolve_geo

    return resolve_geo(mission, lm, source)
