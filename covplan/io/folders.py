"""Output folders and numbers shared by every stage: the atomic folder writer, the checks of an
output target, and the rounding that keeps YAML and CSV outputs stable for golden files."""

from __future__ import annotations

import contextlib
import csv
import io
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from covplan.errors import InputError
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


def check_folder_target(target: Path) -> Path:
    """Raise InputError unless ``target`` can become a folder; return its parent."""
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{target}: parent folder {parent} does not exist")
    if target.exists() and not target.is_dir():
        raise InputError(f"{target}: exists and is not a folder")
    return parent


@contextlib.contextmanager
def atomic_folder(target: Path) -> Iterator[Path]:
    """Yield a temporary sibling of ``target`` to fill; on success it replaces ``target``
    whole, on failure it is removed and ``target`` is left as it was."""
    target = Path(target)
    parent = check_folder_target(target)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=parent))
    except OSError:
        raise InputError(f"{target}: parent folder {parent} is not writable") from None
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        old = None
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", dir=parent))
            os.replace(target, old / "x")
        os.replace(tmp, target)
        if old is not None:
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_folder(target: Path, files: dict[str, bytes | str | Landmarks]) -> None:
    """Write ``files`` into ``target`` atomically (see atomic_folder)."""
    with atomic_folder(target) as tmp:
        for name, content in files.items():
            if isinstance(content, Landmarks):
                write_landmarks(tmp / name, content)
            elif isinstance(content, bytes):
                (tmp / name).write_bytes(content)
            else:
                (tmp / name).write_text(content)
