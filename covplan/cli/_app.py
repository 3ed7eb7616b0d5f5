"""The shared pieces of covplan's command line: the typer app, the consoles, the error
handling that turns every :class:`covplan.errors.CovplanError` into one line on stderr and its
exit code, progress displays and the early checks of output targets."""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape as rich_escape
from rich.progress import (
    BarColumn,
    Progress,
    SpinnerColumn,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
)

from covplan import __version__
from covplan.cli._usage import CovplanGroup
from covplan.errors import DISK_ERRNOS, CovplanError, DiskError, InputError, disk_error

app = typer.Typer(
    name="covplan",
    cls=CovplanGroup,
    help="Plan and fly cooperative surveillance of 3D structures with a team of camera drones.\n\n"
    "Pipeline: extract (structure -> landmarks) -> plan (coverage) -> smooth (TOPPRA) -> fly.",
    context_settings={"help_option_names": ["-h", "--help"]},
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
class _Log:
    """``--log FILE`` / ``COVPLAN_LOG``: every line the commands print off a terminal, each
    with its UTC time, whatever the terminal shows meanwhile (bars, the live table)."""

    def __init__(self) -> None:
        self.console: Console | None = None
        self.file = None
        self.lock = threading.Lock()

    def open(self, path: str) -> None:
        if self.file is not None:
            return
        try:
            self.file = open(path, "a", encoding="utf-8")  # noqa: SIM115 - closed at exit
        except OSError as exc:
            raise InputError(f"--log {path}: cannot write it ({exc.strerror})") from None
        self.console = Console(file=_Stamped(self), width=PLAIN_WIDTH, color_system=None,
                               highlight=False, soft_wrap=True)

    def write(self, text: str) -> None:
        if self.file is not None:
            with self.lock:
                self.file.write(text)
                self.file.flush()


class _Stamped:
    """A text stream that writes each line to the log with its time in front."""

    def __init__(self, log: _Log) -> None:
        self.log, self.part = log, ""

    def write(self, text: str) -> int:
        lines = (self.part + text).split("\n")
        self.part = lines.pop()
        stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        self.log.write("".join(f"{stamp} {line.rstrip()}\n" for line in lines))
        return len(text)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False


LOG = _Log()

#: the width of tables and lines off a terminal: wide enough that nothing is cut or wrapped
PLAIN_WIDTH = 400


class _Console(Console):
    """A console that, off a terminal, draws tables at their natural width and wraps no
    line (rich would cut both to 80 columns), and copies what it prints to the --log."""

    @property
    def size(self):  # type: ignore[no-untyped-def, override]
        size = super().size
        if not self.is_terminal and self._width is None:
            return size.__class__(PLAIN_WIDTH, size.height)
        return size

    @size.setter
    def size(self, new_size) -> None:  # type: ignore[no-untyped-def]
        Console.size.fset(self, new_size)  # type: ignore[attr-defined]

    def print(self, *objects, **kwargs) -> None:  # type: ignore[no-untyped-def, override]
        super().print(*objects, **kwargs)
        if LOG.console is not None:
            LOG.console.print(*objects, **kwargs)


out = _Console(highlight=False)
err = _Console(stderr=True, highlight=False)


def plain_lines() -> bool:
    """Whether progress goes out as plain lines: off a terminal (no bar is drawn there), or
    into a --log file."""
    return not err.is_terminal or LOG.console is not None


def say(line: str) -> None:
    """One plain progress line: on stderr off a terminal (a terminal shows its bar or
    table instead), and in the --log file."""
    if not err.is_terminal:
        err.print(line, markup=False, highlight=False, soft_wrap=True)
    elif LOG.console is not None:
        LOG.console.print(line, markup=False, highlight=False, soft_wrap=True)


#: Warnings that are numerics' internals (a 0/0 in a masked lane, a deprecation in a
#: dependency): harmless to the user, whose results covplan checks for finiteness itself.
_SILENT = (RuntimeWarning, DeprecationWarning, PendingDeprecationWarning, FutureWarning)

#: set once a command's errors() block has said "interrupted" (main() says it otherwise)
INTERRUPT_SAID = threading.Event()


@contextlib.contextmanager
def errors() -> Iterator[None]:
    """Turn covplan's errors into one line on stderr and an exit code; no traceback.

    Python warnings raised meanwhile (numpy, matplotlib, ...) never reach stderr as such
    (they would name internal source paths): numerics' RuntimeWarnings and deprecations are
    dropped, any other is shown once as ``warning: <message>`` after a successful command."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")  # each warning once per place, not per call
        try:
            yield
        except CovplanError as exc:
            err.print(f"[bold red]error:[/] {rich_escape(str(exc))}", soft_wrap=True)
            raise typer.Exit(exc.exit_code) from None
        except OSError as exc:
            if exc.errno not in DISK_ERRNOS:
                raise
            # a full disk or an I/O error outside the output folders' own handling
            failed = getattr(exc, "covplan_failed", None)
            kept = f"the partial output is kept in {failed}" if failed else ""
            line = str(disk_error(exc, str(exc.filename or "output"), kept))
            err.print(f"[bold red]error:[/] {rich_escape(line)}", soft_wrap=True)
            raise typer.Exit(DiskError.exit_code) from None
        except KeyboardInterrupt:
            err.print("[bold red]interrupted[/]")
            INTERRUPT_SAID.set()
            raise typer.Exit(130) from None
        seen: set[str] = set()
        for w in caught:
            if issubclass(w.category, _SILENT):
                continue
            text = str(w.message).strip().splitlines()[0] if str(w.message).strip() else ""
            if text and text not in seen:
                seen.add(text)
                err.print(f"[yellow]warning:[/] {rich_escape(text)}", soft_wrap=True)


Update = Callable[..., None]  # update(text, completed=None): a progress display's update


class StageLines:
    """Progress off a terminal: rich draws nothing there, so a thread prints the current
    stage as one line on stderr, FIRST_LINE s after the start and then every EVERY s (a
    step that ends sooner prints nothing)."""

    FIRST_LINE = 2.0
    EVERY = 5.0

    def __init__(self, title: str, total: float | None) -> None:
        self.title, self.total = title, total
        self.text, self.completed = "", None
        self.t0 = time.monotonic()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def update(self, text: str = "", completed: float | None = None) -> None:
        self.text, self.completed = text, completed

    def line(self) -> str:
        parts = [self.title]
        if self.total and self.completed is not None:
            parts.append(f"{100 * self.completed / self.total:3.0f}%")
        if self.text:
            parts.append(self.text)
        return f"{' '.join(parts)} [{time.monotonic() - self.t0:.0f} s]"

    def _run(self) -> None:
        wait = self.FIRST_LINE
        while not self.stop.wait(wait):
            say(self.line())
            wait = self.EVERY


@contextlib.contextmanager
def progress_bar(title: str, total: float | None = None) -> Iterator[Update]:
    """A progress display on stderr; yields ``update(text, completed=None)``.

    On a terminal: a rich bar (with ``total``) or spinner. Elsewhere (a pipe, a log file, a
    CI job): stage lines from a background thread (see StageLines); both with --log."""
    lines = StageLines(title, total) if plain_lines() else None
    if lines is not None:
        lines.thread.start()
    try:
        with _bar(title, total, lines) as update:
            yield update
    finally:
        if lines is not None:
            lines.stop.set()
            lines.thread.join()


@contextlib.contextmanager
def _bar(title: str, total: float | None, lines: StageLines | None) -> Iterator[Update]:
    if err.is_terminal:
        cols = [SpinnerColumn(), TextColumn(f"[bold]{title}")]
        if total:
            cols += [BarColumn(), TaskProgressColumn()]
        cols += [TextColumn("{task.description}"), TimeElapsedColumn()]
        with Progress(*cols, console=err, transient=True) as bar:
            task = bar.add_task("", total=total)

            def update(text: str = "", completed: float | None = None) -> None:
                bar.update(task, description=text, completed=completed)
                if lines is not None:
                    lines.update(text, completed)

            yield update
        return
    assert lines is not None
    yield lines.update


@contextlib.contextmanager
def stages(title: str) -> Iterator[Callable[[str], None]]:
    """A progress display for a multi-stage step; yields ``progress(stage_text)``."""
    with progress_bar(title) as update:
        yield lambda text: update(text)


class Background:
    """``fn`` run on a daemon thread (e.g. loading compiled kernels beside input reading);
    ``wait(check)`` waits for it in short slices, calling ``check`` between them so that a
    Ctrl-C is seen at once, and re-raises what ``fn`` raised."""

    def __init__(self, fn: Callable[[], object]) -> None:
        self.error: BaseException | None = None
        self.done = threading.Event()

        def run() -> None:
            try:
                fn()
            except BaseException as exc:  # handed to wait()
                self.error = exc
            finally:
                self.done.set()

        threading.Thread(target=run, daemon=True).start()

    def wait(self, check: Callable[[], None]) -> None:
        while not self.done.wait(0.05):
            check()
        if self.error is not None:
            raise self.error


@contextlib.contextmanager
def interruptible() -> Iterator[Callable[[], None]]:
    """Ctrl-C as a flag while compiled code runs; yields ``check()``, which raises
    KeyboardInterrupt once SIGINT has arrived.

    Python's own handler raises KeyboardInterrupt wherever the interpreter next looks, and
    inside a numba kernel's return that becomes "SystemError: CPUDispatcher ... returned a
    result with an exception set". This handler only records the signal; the work calls
    ``check()`` between kernel calls (a fraction of a second apart), and leaving the block
    restores the previous handler and raises if a signal came after the last check."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: None
        return
    hit = threading.Event()

    def on_sigint(_signum: int, _frame: object) -> None:
        hit.set()

    def check() -> None:
        if hit.is_set():
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield check
    finally:
        signal.signal(signal.SIGINT, previous)
    check()


#: ``--force`` of every command that writes: replace a non-empty output that covplan did not
#: write (or of another kind). An output that is, contains or lies inside an input is refused
#: even then.
Force = Annotated[bool, typer.Option(
    "--force", help="Replace an existing output even if it is not a covplan output of this "
    "kind (never one of the command's inputs).")]


#: The mission of a command, as ``-m/--mission`` (every command that takes one) ...
MissionOption = Annotated[Path | None, typer.Option(
    "--mission", "-m", help="Mission YAML.", show_default=False)]
#: ... or as the first argument (plan, run, sweep: the form they had first)
MissionArgument = Annotated[Path | None, typer.Argument(
    help="Mission YAML (the same as -m MISSION).", show_default=False)]


def pick_mission(positional: Path | None, option: Path | None) -> Path:
    """The mission given as MISSION or as -m MISSION (one of them, once)."""
    if positional is not None and option is not None and positional != option:
        raise InputError(f"give the mission once: {positional} and -m {option}")
    mission = option or positional
    if mission is None:
        raise InputError("give a mission: -m MISSION (e.g. -m missions/paper_sim.yaml)")
    return mission


def deprecated(old: str, new: str) -> None:
    """One note line: ``old`` still works, ``new`` is its name now."""
    err.print(f"[yellow]note:[/] {old} is deprecated; use {new}", soft_wrap=True)


def check_output_file(path: Path, inputs: Iterable[Path | str | None] = (),
                      force: bool = False) -> None:
    """Fail early, before any work, if ``path`` cannot be written: its folder is missing or
    not writable, it is a folder, it is one of ``inputs``, or (unless ``force``) it exists and
    is not a file covplan wrote (a PLY whose header says so)."""
    from covplan.io.folders import check_inputs

    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"{path}: output folder {folder} does not exist")
    if path.is_dir():
        raise InputError(f"{path}: is a folder; expected a file name to write")
    check_inputs(path, inputs)
    if path.exists() and not force and not _written_by_covplan(path):
        raise InputError(f"{path}: exists and was not written by covplan; choose another name, "
                         "or pass --force to replace it")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".covplan-probe-", dir=folder)
    except OSError:
        raise InputError(f"{path}: output folder {folder} is not writable") from None
    os.close(fd)
    os.unlink(tmp)


def check_number(option: str, value: float | None, *, lo: float | None = None,
                 lo_open: bool = False, hi: float | None = None) -> None:
    """A numeric command-line option must be finite and within [lo, hi] (lo excluded when
    ``lo_open``); None (not given) passes."""
    import math

    if value is None:
        return
    bound = []
    if lo is not None:
        bound.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        bound.append(f"<= {hi:.10g}")
    want = "a finite number" + (f" {' and '.join(bound)}" if bound else "")
    if not math.isfinite(value) or (lo is not None and (value <= lo if lo_open else value < lo)) \
            or (hi is not None and value > hi):
        raise InputError(f"{option}: expected {want}, got {value:g}")


def version_callback(value: bool) -> None:
    if value:
        out.print(f"covplan {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=version_callback,
                                          is_eager=True, help="Print the version and exit.")]
    = False,
    log: Annotated[Path | None, typer.Option(
        "--log", envvar="COVPLAN_LOG", help="Also write every progress, phase and summary line, "
        "each with its UTC time, to this file (appended; any command takes it: covplan plan "
        "--log plan.log ...).", show_envvar=True)] = None,
) -> None:
    """covplan: cooperative coverage planning for 3D structures."""
    if log is not None:
        with errors():
            LOG.open(str(log))


def _written_by_covplan(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            head = fh.read(512)
    except OSError:
        return False
    return head.startswith(b"ply") and b"comment generated by covplan" in head


def check_output_folder(path: Path, kind: str = "output",
                        inputs: Iterable[Path | str | None] = (), force: bool = False) -> None:
    """Fail before any work if ``path`` may not become a covplan folder of ``kind`` (see
    covplan.io.folders: the one rule for output folders)."""
    from covplan.io.folders import check_folder_target

    check_folder_target(Path(path), kind, inputs, force)
