"""Output folders and numbers shared by every stage: the atomic folder writer, the checks of an
output target, and the rounding that keeps YAML and CSV outputs stable for golden files."""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from covplan import __version__
from covplan.errors import DISK_ERRNOS, CovplanError, DiskError, InputError, disk_error
from covplan.io.landmarks import Landmarks, write_landmarks
from covplan.io.ply import _umask


def sig(x: float, digits: int = 9) -> float | None:
    """A float rounded to ``digits`` significant digits (stable YAML); None for NaN."""
    x = float(x)
    if not np.isfinite(x):
        return None if np.isnan(x) else x
    return float(f"{x:.{digits}g}")


def vec(v: np.ndarray, digits: int = 9) -> list[float | None]:
    return [sig(x, digits) for x in np.asarray(v).ravel()]


def csv_text(header: list[str], rows: list[list[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def fmt(x: float, decimals: int = 6) -> str:
    return "" if not np.isfinite(x) else f"{x:.{decimals}f}"


# ----------------------------------------------------------------------------- output folders
#
# The one rule for every folder covplan writes (`-o DIR`):
#   * DIR may be replaced only when it is empty or is a covplan folder of the same kind (its
#     marker file, MARKER, names the kind); any other non-empty DIR is refused unless force;
#   * an output that is, contains or lies inside one of the command's inputs is always refused;
#   * the new folder is built whole in a temporary sibling and renamed into place; the old one
#     is moved aside first and removed only after the new one is in place. When DIR is the
#     current directory or one of its parents (or the rename says EBUSY, a mount point), the
#     folder itself cannot be renamed away: its *contents* are swapped instead (old entries
#     into a hidden backup inside DIR, new entries in, backup removed), so `-o .` works;
#   * writability (of DIR's parent, and of DIR for a content swap) is checked before any work;
#   * every temporary name carries the writing process's id and host (``.DIR.new-<pid>.<h>-*``,
#     ``.DIR.old-<pid>.<h>-*``, inside DIR ``.covplan-new-<pid>.<h>-*``, ``.covplan-old-...``),
#     so the next command on DIR tells the leftovers of a killed one from a live one's work:
#     it restores the old DIR when a kill between the swap's two renames left none, and
#     removes the rest, naming each (recover_leftovers);
#   * a full disk or an I/O error while writing is one DiskError line naming the file and
#     what was kept.

MARKER = ".covplan.yaml"
FOLDER_FORMAT = 1
#: Every kind of folder covplan writes. ``output`` is the default of callers that do not say.
KINDS = ("plan", "traj", "flight", "report", "run", "sweep", "export", "output")
#: A folder's kind told from the file that defines it (for callers that do not pass one).
_KIND_OF_FILE = {"plan.yaml": "plan", "smooth.yaml": "traj", "flight.yaml": "flight",
                 "audit.yaml": "report"}


def marker_text(kind: str) -> str:
    """The marker file of a folder of ``kind`` (deterministic: no time, no host, no path)."""
    return f"# written by covplan: what this folder is\nkind: {kind}\nformat: {FOLDER_FORMAT}\n" \
           f"covplan: {__version__}\n"


def folder_kind(folder: Path) -> str | None:
    """The kind a covplan marker in ``folder`` names, or None (no marker, or not readable)."""
    p = Path(folder) / MARKER
    try:
        doc = yaml.safe_load(p.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return None
    kind = doc.get("kind") if isinstance(doc, dict) else None
    return kind if kind in KINDS else None


def _resolve(p: Path | str) -> Path:
    return Path(os.path.abspath(Path(p).expanduser().resolve()))


def _holds_cwd(target: Path) -> bool:
    cwd = _resolve(Path.cwd())
    return cwd == target or target in cwd.parents


def check_inputs(target: Path, inputs: Iterable[Path | str | None], shown: Path | None = None
                 ) -> None:
    """Raise InputError if ``target`` is, contains or lies inside one of ``inputs``."""
    t = _resolve(target)
    shown = shown or target
    for raw in inputs:
        if raw is None:
            continue
        inp = _resolve(raw)
        if t == inp:
            raise InputError(f"{shown}: is an input of this command ({raw}); covplan never "
                             "writes over its own input: choose another output")
        if t in inp.parents:
            raise InputError(f"{shown}: contains an input of this command ({raw}); replacing it "
                             "would destroy that input: choose another output folder")
        if inp in t.parents and inp.is_dir():
            raise InputError(f"{shown}: lies inside an input folder of this command ({raw}); "
                             "choose an output outside it")


class LeftoverWarning(UserWarning):
    """What recover_leftovers found and did (the CLI shows it as one warning line)."""


_OWNER = re.compile(r"(?P<pid>\d+)\.(?P<host>[0-9a-f]{6})-")


def _owner() -> str:
    """``<pid>.<host>``: who makes a temporary (the host as 6 hex digits of a hash of its
    name, so that a process of another machine sharing the folder is never taken as dead)."""
    import hashlib
    import socket

    host = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:6]
    return f"{os.getpid()}.{host}"


def _pid_of(name: str, prefix: str) -> int | None:
    """The process id a temporary's name carries; -1 for one of another host (alive, as far
    as this one can tell); None for a name without one (an older covplan's)."""
    m = _OWNER.match(name[len(prefix):])
    if m is None:
        return None
    if m.group("host") != _owner().split(".")[1]:
        return -1
    return int(m.group("pid"))


def _alive(pid: int | None) -> bool:
    """Whether the process that made a temporary may still be working on it (a name
    without a process id is from an older covplan: taken as dead)."""
    if pid is None:
        return False
    if pid == -1 or pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove(path: Path) -> bool:
    shutil.rmtree(path, ignore_errors=True)
    return not path.exists()


def recover_leftovers(target: Path) -> list[str]:
    """Find and undo what an interrupted earlier write of ``target`` left (a SIGKILL, a power
    cut): returns one note per thing done, each also issued as a LeftoverWarning.

    * ``.T.old-*`` holding the old folder while ``T`` is missing (killed between the swap's
      two renames): the old folder is put back;
    * ``.T.old-*`` beside a ``T`` (killed after the swap, before the old copy was removed)
      and ``.T.new-*`` (an unfinished new folder): removed;
    * inside ``T``, an interrupted content swap: its backup's entries put back (every entry
      of the new folder that was already moved in taken out again), then removed.
    Temporaries of a process still running are left alone."""
    real = _resolve(target)
    parent = real.parent
    notes: list[str] = []
    if not parent.is_dir():
        return notes
    new_p, old_p = f".{real.name}.new-", f".{real.name}.old-"
    try:
        found = sorted(e for e in parent.iterdir() if e.name.startswith((new_p, old_p)))
    except OSError:
        return notes
    olds = [e for e in found if e.name.startswith(old_p) and not _alive(_pid_of(e.name, old_p))]
    news = [e for e in found if e.name.startswith(new_p) and not _alive(_pid_of(e.name, new_p))]
    shown = Path(target)
    if not os.path.lexists(real):
        keep = [e for e in olds if (e / "x").is_dir()]
        if keep:
            best = max(keep, key=lambda e: (e / "x").stat().st_mtime)
            os.replace(best / "x", real)
            olds.remove(best)
            _remove(best)
            notes.append(f"{shown}: restored the previous folder from {best.name} (an earlier "
                         "command was stopped between the two renames of its swap)")
    for e in olds:
        if _remove(e):
            notes.append(f"{shown}: removed {e.name}, the previous folder an interrupted "
                         "command left behind")
    for e in news:
        if _remove(e):
            notes.append(f"{shown}: removed {e.name}, the unfinished output of an interrupted "
                         "command")
    if real.is_dir():
        notes += _recover_content_swap(real, shown)
    for n in notes:
        warnings.warn(n, LeftoverWarning, stacklevel=2)
    return notes


_DONE = ".covplan-moved-all"  # in a content swap's backup: every old entry is in it


def _recover_content_swap(real: Path, shown: Path) -> list[str]:
    notes: list[str] = []
    try:
        entries = list(real.iterdir())
    except OSError:
        return notes
    def stale(prefix: str) -> list[Path]:
        return sorted(e for e in entries if e.name.startswith(prefix) and e.is_dir()
                      and not _alive(_pid_of(e.name, prefix)))
    backups, news, dels = stale(".covplan-old-"), stale(".covplan-new-"), stale(".covplan-del-")
    hidden = {e.name for e in backups + news + dels}
    for backup in backups:
        if (backup / _DONE).exists():  # every old entry was out: what is in real is new
            for e in real.iterdir():
                if e.name not in hidden:
                    (shutil.rmtree if e.is_dir() and not e.is_symlink() else os.unlink)(e)
        for e in backup.iterdir():
            if e.name != _DONE:
                os.replace(e, real / e.name)
        _remove(backup)
        notes.append(f"{shown}: put back the previous contents from {backup.name} (an earlier "
                     "command was stopped while swapping this folder's contents)")
    for e in news + dels:
        if _remove(e):
            notes.append(f"{shown}: removed {e.name}, left by an interrupted command")
    return notes


def staging_dir(target: Path) -> Path:
    """Where the new folder for ``target`` is built: beside it, or inside it when it holds
    the current directory (its contents are swapped then, see swap_into_place)."""
    real = _resolve(target)
    return real if real.is_dir() and _holds_cwd(real) else real.parent


def check_folder_target(target: Path, kind: str = "output", inputs: Iterable[Path | str | None]
                        = (), force: bool = False, ignore: Iterable[str] = ()) -> Path:
    """Raise InputError unless ``target`` may become (or be replaced by) a covplan folder of
    ``kind`` under the rule above; checks writability too. ``ignore``: entry names of
    ``target`` that are covplan's own work in progress. Returns the staging folder (see
    staging_dir)."""
    if kind not in KINDS:
        raise ValueError(f"unknown folder kind {kind!r}; expected one of {KINDS}")
    target = Path(target)
    inputs = list(inputs)
    try:
        recover_leftovers(target)
        for inp in inputs:  # an input folder a killed swap left only in its .X.old-* copy
            if inp is not None and not os.path.lexists(inp):
                recover_leftovers(Path(inp))
    except OSError as exc:
        raise InputError(f"{target}: cannot clean up after an interrupted earlier command "
                         f"({exc.strerror})") from None
    real = _resolve(target)
    parent = real.parent
    shown_parent = target.parent if str(target.parent) not in ("", ".") else parent
    if real == parent:
        raise InputError(f"{target}: the root folder cannot be an output folder")
    if not parent.is_dir():
        raise InputError(f"{target}: parent folder {shown_parent} does not exist")
    if target.exists() and not target.is_dir():
        raise InputError(f"{target}: exists and is not a folder; expected a folder to write "
                         "(or a new name)")
    check_inputs(target, inputs)
    if target.is_dir():
        try:
            entries = sorted(e.name for e in real.iterdir() if e.name not in set(ignore))
        except OSError as exc:
            raise InputError(f"{target}: cannot read the folder ({exc.strerror})") from None
        if entries and not force:
            have = folder_kind(real)
            if have is None:
                shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
                raise InputError(f"{target}: not empty and not a covplan folder (holds {shown}); "
                                 "choose an empty or new folder, or pass --force to replace it")
            if have != kind:
                raise InputError(f"{target}: is a covplan {have} folder, not a {kind} folder; "
                                 "choose another folder, or pass --force to replace it")
    stage = staging_dir(target)
    try:
        probe = tempfile.mkdtemp(prefix=".covplan-probe-", dir=stage)
    except OSError:
        what = f"folder {target}" if stage == real else f"parent folder {shown_parent}"
        raise InputError(f"{target}: {what} is not writable") from None
    os.rmdir(probe)
    return stage


def _swap_contents(tmp: Path, target: Path) -> None:
    """Replace the entries of ``target`` by those of ``tmp``, the old ones kept in a hidden
    backup inside ``target`` until every new one is in (for a folder that cannot be renamed)."""
    backup = Path(tempfile.mkdtemp(prefix=f".covplan-old-{_owner()}-", dir=target))
    moved: list[str] = []
    placed: list[str] = []
    try:
        for e in sorted(target.iterdir()):
            if e != backup and e != tmp:
                os.replace(e, backup / e.name)
                moved.append(e.name)
        (backup / _DONE).touch()  # from here on, recovery takes what is in target as new
        for e in sorted(tmp.iterdir()):
            os.replace(e, target / e.name)
            placed.append(e.name)
    except BaseException:
        for name in placed:
            os.replace(target / name, tmp / name)
        for name in moved:
            os.replace(backup / name, target / name)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(backup / _DONE)
        os.rmdir(backup)
        raise
    gone = backup.with_name(".covplan-del-" + backup.name[len(".covplan-old-"):])
    os.replace(backup, gone)  # a kill while removing it leaves nothing recovery would put back
    shutil.rmtree(gone)
    os.rmdir(tmp)


def swap_into_place(tmp: Path, target: Path) -> None:
    """Put the finished folder ``tmp`` at ``target``; the old ``target`` stays whole until
    the new one is in place, then is removed."""
    real = _resolve(target)
    if not real.exists():
        os.replace(tmp, real)
        return
    if _holds_cwd(real):
        _swap_contents(tmp, real)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{real.name}.old-{_owner()}-", dir=real.parent))
    try:
        os.replace(real, old / "x")
    except OSError as exc:
        os.rmdir(old)
        if exc.errno in (errno.EBUSY, errno.EXDEV, errno.EINVAL):
            _swap_contents(tmp, real)
            return
        raise
    try:
        os.replace(tmp, real)
    except BaseException:
        os.replace(old / "x", real)
        os.rmdir(old)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _make_stage(target: Path, stage: Path) -> Path:
    name = _resolve(target).name
    who = _owner()
    prefix = f".covplan-new-{who}-" if stage == _resolve(target) else f".{name}.new-{who}-"
    try:
        return Path(tempfile.mkdtemp(prefix=prefix, dir=stage))
    except OSError:
        raise InputError(f"{target}: cannot create a temporary folder in {stage.name or stage}"
                         " (not writable?)") from None


def _infer_kind(files: dict[str, Any] | None) -> str:
    for name, kind in _KIND_OF_FILE.items():
        if files and name in files:
            return kind
    return "output"


@contextlib.contextmanager
def atomic_folder(target: Path, kind: str | None = None, inputs: Iterable[Path | str | None] = (),
                  force: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling of ``target`` to fill; on success it gets the marker of
    ``kind`` and replaces ``target`` whole (the rule above); on failure it is removed and
    ``target`` is left as it was. ``inputs``: the command's inputs, which the output may not
    be, contain or lie inside; ``force``: replace a non-empty folder that is not a covplan
    folder of ``kind``."""
    target = Path(target)
    kind = kind or "output"
    inputs = list(inputs)
    tmp = _make_stage(target, check_folder_target(target, kind, inputs, force))
    before = "is unchanged" if os.path.lexists(target) else "was not created"
    try:
        yield tmp
        (tmp / MARKER).write_text(marker_text(kind))
        os.chmod(tmp, 0o777 & ~_umask())
        check_folder_target(target, kind, inputs, force, {tmp.name})  # nothing new meanwhile
        try:
            swap_into_place(tmp, target)
        except OSError as exc:
            raise InputError(f"{target}: cannot put the new folder in place ({exc.strerror}); "
                             "the old one is unchanged") from None
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        disk = _as_disk_error(exc, tmp, target, f"{target} {before}")
        if disk is not None:
            raise disk from None
        raise


def _shown_path(path: str | os.PathLike[str] | None, tmp: Path, target: Path) -> str:
    """``path`` (a file in the temporary folder ``tmp``, or in a temporary folder inside it)
    as the user knows it: under ``target``, each temporary name replaced by its folder's."""
    if path is None:
        return str(target)
    p = Path(os.path.abspath(path))
    try:
        rel = p.relative_to(_resolve(tmp))
    except ValueError:
        return str(path)
    parts = [m.group(1) if (m := re.fullmatch(r"\.(.+)\.new-.*", s)) else s for s in rel.parts]
    return str(Path(target, *parts))


def _as_disk_error(exc: BaseException, tmp: Path, target: Path, kept: str) -> DiskError | None:
    """A failure of the disk while building ``tmp`` for ``target`` as one DiskError line
    naming the file (as it would have been under ``target``) and ``kept``; None for others."""
    if isinstance(exc, DiskError):
        path = getattr(exc, "covplan_path", None)
        why = getattr(exc, "covplan_why", str(exc))
        shown = _shown_path(path, tmp, target)
        out = DiskError(f"{shown}: {why}; {kept}" if kept else f"{shown}: {why}")
        out.covplan_path, out.covplan_why = path, why  # type: ignore[attr-defined]
        return out
    if isinstance(exc, OSError) and exc.errno in DISK_ERRNOS:
        out = disk_error(exc, _shown_path(exc.filename, tmp, target), kept)
        if exc.filename is None:  # a write() says no file: the folder it went into
            out.covplan_path = str(_resolve(target))  # type: ignore[attr-defined]
        return out
    return None


def failed_name(target: Path) -> Path:
    """Where a failed build of ``target`` is kept: ``<target>.failed-<n>``, the first n free."""
    real = _resolve(target)
    n = 1
    while (real.parent / f"{real.name}.failed-{n}").exists():
        n += 1
    return real.parent / f"{real.name}.failed-{n}"


@contextlib.contextmanager
def staged_folder(target: Path, kind: str, inputs: Iterable[Path | str | None] = (),
                  force: bool = False) -> Iterator[Path]:
    """Like atomic_folder, but a failure keeps the partial folder for inspection beside
    ``target`` as ``<target>.failed-<n>`` (see failed_name; a ``FAILED.txt`` inside says why)
    and leaves ``target`` exactly as it was. The exception is re-raised with
    ``exc.covplan_failed`` set to that path."""
    target = Path(target)
    inputs = list(inputs)
    tmp = _make_stage(target, check_folder_target(target, kind, inputs, force))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        (tmp / MARKER).write_text(marker_text(kind))
        check_folder_target(target, kind, inputs, force, {tmp.name})
        try:
            swap_into_place(tmp, target)
        except OSError as exc:
            raise InputError(f"{target}: cannot put the new folder in place ({exc.strerror}); "
                             "the old one is unchanged") from None
    except BaseException as exc:
        if tmp.exists() and not any(tmp.iterdir()):  # failed before it made anything
            shutil.rmtree(tmp, ignore_errors=True)
        elif tmp.exists():
            dest = failed_name(target)
            why = str(exc) if isinstance(exc, CovplanError) else type(exc).__name__
            with contextlib.suppress(OSError):
                (tmp / "FAILED.txt").write_text(f"this run of covplan failed: {why}\n")
            try:
                os.replace(tmp, dest)
                exc.covplan_failed = dest  # type: ignore[attr-defined]
            except OSError:
                shutil.rmtree(tmp, ignore_errors=True)
        disk = _as_disk_error(exc, tmp, target, "")
        if disk is not None:  # the caller adds what was kept, as for any failure (cli/run.py)
            failed = getattr(exc, "covplan_failed", None)
            if failed is not None:
                disk.covplan_failed = failed  # type: ignore[attr-defined]
            raise disk from None
        raise


def write_folder(target: Path, files: dict[str, bytes | str | Landmarks], kind: str | None = None,
                 inputs: Iterable[Path | str | None] = (), force: bool = False) -> None:
    """Write ``files`` into ``target`` atomically (see atomic_folder). ``kind`` defaults to the
    one the files tell (plan.yaml: plan, smooth.yaml: traj, flight.yaml: flight, ...)."""
    with atomic_folder(target, kind or _infer_kind(files), inputs, force) as tmp:
        for name, content in files.items():
            if isinstance(content, Landmarks):
                write_landmarks(tmp / name, content)
            elif isinstance(content, bytes):
                (tmp / name).write_bytes(content)
            else:
                (tmp / name).write_text(content)
