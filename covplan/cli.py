"""covplan's command line: parse, load, call one library function, write, report.

Every :class:`covplan.errors.CovplanError` becomes one line on stderr and its exit code.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from covplan import __version__
from covplan.errors import CovplanError, InputError

app = typer.Typer(
    name="covplan",
    help="Plan and fly cooperative surveillance of 3D structures with a team of camera drones.\n\n"
    "Pipeline: extract (structure -> landmarks) -> plan (coverage) -> smooth (TOPPRA) -> fly.",
    context_settings={"help_option_names": ["-h", "--help"]},
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
out = Console(highlight=False)
err = Console(stderr=True, highlight=False)


@contextlib.contextmanager
def errors() -> Iterator[None]:
    """Turn covplan's errors into one line on stderr and an exit code; no traceback."""
    try:
        yield
    except CovplanError as exc:
        err.print(f"[bold red]error:[/] {exc}", soft_wrap=True)
        raise typer.Exit(exc.exit_code) from None
    except KeyboardInterrupt:
        err.print("[bold red]interrupted[/]")
        raise typer.Exit(130) from None


@contextlib.contextmanager
def stages(title: str) -> Iterator[callable]:  # type: ignore[valid-type]
    """A rich progress display for a multi-stage step; yields ``progress(stage_text)``."""
    with Progress(SpinnerColumn(), TextColumn("[bold]{task.description}"), TimeElapsedColumn(),
                  console=err, transient=True) as bar:
        task = bar.add_task(title, total=None)

        def progress(text: str) -> None:
            bar.update(task, description=f"{title}: {text}")

        yield progress


def check_output_file(path: Path) -> None:
    """Fail early, before any work, if ``path`` cannot be written."""
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"{path}: output folder {folder} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".covplan-probe-", dir=folder)
    except OSError:
        raise InputError(f"{path}: output folder {folder} is not writable") from None
    os.close(fd)
    os.unlink(tmp)


def version_callback(value: bool) -> None:
    if value:
        out.print(f"covplan {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=version_callback,
                                          is_eager=True, help="Print the version and exit.")]
    = False,
) -> None:
    """covplan: cooperative coverage planning for 3D structures."""


@app.command("extract")
def extract_cmd(
    input: Annotated[Path | None, typer.Argument(  # noqa: UP007 - typer needs Optional
        help="Mesh (PLY, OBJ, STL, OFF, glTF) or point cloud (PLY, PCD, XYZ, PTS). "
        "Defaults to the mission's structure.path.", show_default=False)] = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="Landmark PLY to write.")]
    = Path("landmarks.ply"),
    mission: Annotated[Path | None, typer.Option(  # noqa: UP007
        "--mission", "-m", help="Mission YAML whose structure settings to use.")] = None,
    voxel: Annotated[float | None, typer.Option(  # noqa: UP007
        help="Voxel edge in m (level of detail).")] = None,
    k: Annotated[int | None, typer.Option(help="Neighbours for PCA normals.")] = None,  # noqa: UP007
    z_min: Annotated[float | None, typer.Option(help="Keep landmarks at z >= this (m).")]  # noqa: UP007
    = None,
    z_max: Annotated[float | None, typer.Option(help="Keep landmarks at z <= this (m).")]  # noqa: UP007
    = None,
    max_landmarks: Annotated[int | None, typer.Option(  # noqa: UP007
        help="Refuse to write more landmarks than this.")] = None,
    ascii: Annotated[bool, typer.Option("--ascii", help="Write a text PLY.")] = False,
) -> None:
    """Turn a mesh or a scan into landmarks: points with outward unit normals.

    Voxel-grid level of detail, PCA normals from the k nearest neighbours, oriented outwards
    (on non-convex structures too), optional crop.

    Example:  covplan extract examples/u_scan.ply -o u.ply --voxel 0.25 --k 12
    """
    from covplan.extract import extract
    from covplan.landmarks import write_landmarks
    from covplan.mission import Crop, ExtractOptions, load_mission

    with errors():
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
        check_output_file(output)
        with stages("extract") as progress:
            result = extract(input, options, progress)
            t = time.perf_counter()
            progress(f"writing {output.name}")
            write_landmarks(output, result.landmarks, ascii=ascii)
            result.seconds["write"] = time.perf_counter() - t
        print_extract_summary(input, output, options, result)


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
    t.add_row("voxel / k", f"{options.voxel:g} m / {options.k}")
    t.add_row("ambiguous normals",
              f"{o.ambiguous} of {o.total} {unit} (by rays {o.by_rays}, by neighbours "
              f"{o.by_neighbours}, undecided {o.undecided})")
    t.add_row("seconds", f"{result.seconds['total']:.2f} (" + ", ".join(
        f"{k} {v:.2f}" for k, v in result.seconds.items() if k != "total") + ")")
    out.print(t)
    for w in result.warnings:
        err.print(f"[yellow]warning:[/] {w}")


def main() -> None:
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
