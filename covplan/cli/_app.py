"""The shared pieces of covplan's command line: the typer app, the consoles, the error
handling that turns every :class:`covplan.errors.CovplanError` into one line on stderr and its
exit code, progress displays and the early checks of output targets."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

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


def check_output_folder(path: Path) -> None:
    """Fail before any work if ``path`` cannot become a folder."""
    from covplan.io.folders import check_folder_target

    check_folder_target(Path(path))
