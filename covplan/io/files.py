"""Hardened reading of the text files covplan exchanges between stages: YAML (with duplicate
keys refused) and CSV tables (header, field counts, numbers, finiteness), every failure one
:class:`covplan.errors.InputError` line naming the file, the line or key, and what was expected.

Readers of a given file kind (plan.yaml, paths.csv, ...) build on these; they add the checks
that need the kind's meaning (agent sets, index ranges, time order).
"""

from __future__ import annotations

import csv
import io
import math
import os
import stat
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from covplan.errors import InputError

#: Every column name of a CSV file covplan writes. An agent's name becomes a column of
#: coverage.csv (and a value in the others), so none may be one of these.
CSV_COLUMNS = frozenset({
    "agent", "t", "total", "x", "y", "z", "ux", "uy", "uz", "from", "to", "moved", "landmark",
    "vx", "vy", "vz", "ax", "ay", "az", "yaw", "yaw_rate", "pitch", "x_ref", "y_ref", "z_ref",
    "yaw_ref", "pitch_ref"})
#: An agent name: a safe file name on every system (letters, digits, '_', '-', '.' inside).
NAME_PATTERN = r"[A-Za-z0-9](?:[A-Za-z0-9_.-]{0,62}[A-Za-z0-9_-])?"


@dataclass(frozen=True)
class ReadLimits:
    """The largest input file covplan reads, in bytes, by kind. A file beyond its bound is
    refused before it is read (one line giving its size and the bound), so that a mistake (a
    link to /dev/zero's like, a log named as a mission) cannot fill the memory.

    mission: a mission YAML file (hand-written: kilobytes).
    text: any other YAML or CSV file covplan reads (a plan's paths.csv, a flight's logs;
      hundreds of agents at 50 Hz over an hour stay below it).
    structure: a structure or landmark file (a mesh, a LAS/LAZ/E57 survey, a PLY cloud).
    """

    mission: int = 16 * 2**20
    text: int = 2 * 2**30
    structure: int = 16 * 2**30


LIMITS = ReadLimits()

_KIND = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
         (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"))


def _size_text(n: int) -> str:
    for unit, k in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= k:
            return f"{n / k:.3g} {unit}"
    return f"{n} bytes"


def check_input_file(path: Path, what: str = "file", limit: int | None = None) -> int:
    """Refuse, before opening it, anything at ``path`` but a regular file of at most ``limit``
    bytes (symbolic links followed): missing, a folder, a device, a FIFO (which would block
    the open) or a socket are one-line InputErrors naming ``path`` and what it is. Returns the
    file's size in bytes."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{path}: is a folder; expected a {what}")
    if not stat.S_ISREG(st.st_mode):
        kind = next((k for test, k in _KIND if test(st.st_mode)), "not a regular file")
        link = f" (a link to {os.path.realpath(path)})" if os.path.islink(path) else ""
        raise InputError(f"{path}: is {kind}{link}, not a regular file; expected a {what}")
    if limit is not None and st.st_size > limit:
        raise InputError(f"{path}: is {_size_text(st.st_size)}; a {what} may be at most "
                         f"{_size_text(limit)}")
    return int(st.st_size)


def read_bytes_bounded(path: Path, limit: int, what: str = "file") -> bytes:
    """The bytes of the regular file ``path`` (see check_input_file), at most ``limit``; the
    file is opened without blocking and checked again once open (it may have been replaced
    since the check)."""
    path = Path(path)
    check_input_file(path, what, limit)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise InputError(f"{path}: is not a regular file; expected a {what}")
        try:
            data = fh.read(limit + 1)
        except OSError as exc:
            raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    if len(data) > limit:
        raise InputError(f"{path}: is over {_size_text(limit)}, the most a {what} may be")
    return data


def read_text(path: Path, what: str = "file", limit: int | None = None) -> str:
    """The UTF-8 text of ``path`` (at most ``limit`` bytes, LIMITS.text by default); a
    missing file, a folder, a device, FIFO or socket, a file over the bound, unreadable or
    undecodable bytes are one-line InputErrors."""
    path = Path(path)
    data = read_bytes_bounded(path, LIMITS.text if limit is None else limit, what)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise InputError(f"{path}: line {line}: undecodable bytes; expected UTF-8 text") from None
    if "\x00" in text:
        line = text[: text.index("\x00")].count("\n") + 1
        raise InputError(f"{path}: line {line}: NUL byte; expected text")
    return text


class _UniqueKeyLoader(yaml.SafeLoader):
    """yaml's SafeLoader that refuses a mapping with a repeated key (the last would win)."""


def _construct_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False
                       ) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)  # type: ignore[no-untyped-call]
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(
                None, None, "expected a plain key (a mapping or a list is no key)",
                key_node.start_mark) from None
        if key in seen:
            raise DuplicateKeyError(key, key_node.start_mark.line + 1, seen[key])
        seen[key] = key_node.start_mark.line + 1
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG,
                                 _construct_mapping)  # type: ignore[arg-type]


class DuplicateKeyError(yaml.YAMLError):
    def __init__(self, key: Any, line: int, first: int) -> None:
        super().__init__(f"duplicate key {key!r}")
        self.key, self.line, self.first = key, line, first


def parse_yaml(text: str, source: Path | str) -> Any:
    """Parse YAML text (safe types only, duplicate keys refused) or raise InputError."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except DuplicateKeyError as exc:
        raise InputError(f"{source}: line {exc.line}: duplicate key '{exc.key}' (first at line "
                         f"{exc.first}); expected each key once") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None)
        why = f" ({problem})" if problem else ""
        raise InputError(f"{source}: not valid YAML{where}{why}") from None
    except (ValueError, OverflowError, RecursionError) as exc:  # e.g. an impossible timestamp
        raise InputError(f"{source}: not valid YAML ({type(exc).__name__})") from None


def load_yaml(path: Path, what: str = "YAML file") -> Any:
    """Read and parse a YAML file (see parse_yaml)."""
    return parse_yaml(read_text(path, what), path)


def yaml_mapping(path: Path, what: str, required: tuple[str, ...] = ()) -> dict[str, Any]:
    """A YAML file that must hold a mapping with ``required`` keys."""
    doc = load_yaml(path, what)
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected a mapping (a {what}), got {kind_of(doc)}")
    for key in required:
        if key not in doc:
            raise InputError(f"{path}: {key}: missing required key")
    return doc


def kind_of(v: Any) -> str:
    """What a parsed YAML value is, for a message: 'a number (3)', 'a list of 2', ..."""
    if v is None:
        return "nothing"
    if isinstance(v, bool):
        return f"a boolean ({v})"
    if isinstance(v, (int, float)):
        return f"a number ({v})"
    if isinstance(v, str):
        return f"a string ({v[:40]!r})"
    if isinstance(v, (list, tuple)):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return "a mapping"
    return type(v).__name__


def get(doc: Any, key: str, path: Path, where: str = "") -> Any:
    """``doc[key]`` where ``doc`` must be a mapping holding ``key``."""
    here = f"{where}.{key}" if where else key
    if not isinstance(doc, dict):
        raise InputError(f"{path}: {where or 'top level'}: expected a mapping, got {kind_of(doc)}")
    if key not in doc:
        raise InputError(f"{path}: {here}: missing required key")
    return doc[key]


def number(v: Any, path: Path, where: str, *, lo: float | None = None, finite: bool = True,
           optional: bool = False) -> float | None:
    """A YAML value that must be a number (finite; >= lo)."""
    if v is None and optional:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{path}: {where}: expected a number, got {kind_of(v)}")
    x = float(v)
    if finite and not math.isfinite(x):
        raise InputError(f"{path}: {where}: expected a finite number, got {v}")
    if lo is not None and not x >= lo:
        raise InputError(f"{path}: {where}: expected a number >= {lo:g}, got {v}")
    return x


def string(v: Any, path: Path, where: str) -> str:
    if not isinstance(v, str) or not v:
        raise InputError(f"{path}: {where}: expected a non-empty string, got {kind_of(v)}")
    return v


def vector(v: Any, path: Path, where: str, n: int = 3) -> list[float]:
    if not isinstance(v, list) or len(v) != n:
        raise InputError(f"{path}: {where}: expected {n} numbers, got {kind_of(v)}")
    return [number(x, path, f"{where}[{i}]") for i, x in enumerate(v)]  # type: ignore[misc]


def unique_names(names: list[str], path: Path, where: str) -> None:
    seen: set[str] = set()
    for i, n in enumerate(names):
        if n in seen:
            raise InputError(f"{path}: {where}[{i}]: duplicate agent name '{n}'")
        seen.add(n)


# ----------------------------------------------------------------------------- CSV


class Table:
    """A CSV file read whole and checked for shape: ``header`` and numbered ``rows``
    (``(line, fields)``, every row with as many fields as the header)."""

    def __init__(self, path: Path, header: list[str], rows: list[tuple[int, list[str]]]) -> None:
        self.path, self.header, self.rows = path, header, rows

    def fail(self, line: int, msg: str) -> InputError:
        return InputError(f"{self.path}: line {line}: {msg}")

    def number(self, line: int, col: int, text: str, *, finite: bool = True,
               empty_ok: bool = False) -> float:
        """Field ``col`` of ``line`` as a float; empty gives NaN when ``empty_ok``."""
        if text == "" and empty_ok:
            return math.nan
        try:
            x = float(text)
        except ValueError:
            raise self.fail(line, f"column '{self.header[col]}': expected a number, got "
                            f"{text[:40]!r}") from None
        if finite and not math.isfinite(x):
            raise self.fail(line, f"column '{self.header[col]}': expected a finite number, got "
                            f"{text!r}")
        return x

    def integer(self, line: int, col: int, text: str, lo: int, hi: int) -> int:
        """Field ``col`` as a whole number in [lo, hi)."""
        try:
            k = int(text)
        except ValueError:
            raise self.fail(line, f"column '{self.header[col]}': expected a whole number, got "
                            f"{text[:40]!r}") from None
        if not lo <= k < hi:
            raise self.fail(line, f"column '{self.header[col]}': expected a whole number in "
                            f"{lo}..{hi - 1}, got {k}")
        return k

    def name(self, line: int, col: int, text: str, names: list[str] | set[str]) -> str:
        if text not in names:
            raise self.fail(line, f"column '{self.header[col]}': unknown agent {text[:40]!r}; "
                            f"expected one of {', '.join(sorted(names))}")
        return text

    def agents(self, names: list[str], col: int = 0) -> list[str]:
        """Column ``col`` of every row, each checked to be one of ``names``."""
        known = set(names)
        return [row[col] if row[col] in known else self.name(ln, col, row[col], names)
                for ln, row in self.rows]

    def matrix(self, start: int = 0, finite: bool = True, empty_ok: bool = False
               ) -> np.ndarray:
        """(rows, columns from ``start``) float64 of every row at once (NaN for an empty field
        when ``empty_ok``); a bad field is reported as ``number`` reports it, with its line."""
        cells = [row[start:] for _, row in self.rows]
        if not cells:
            return np.zeros((0, len(self.header) - start))
        text = np.array(cells, dtype=object)
        empty = text == ""
        try:
            with np.errstate(all="ignore"):
                out = np.where(empty, "nan", text).astype(np.float64)
        except (ValueError, OverflowError):
            out = None
        bad = np.zeros(text.shape, dtype=bool) if out is None else \
            (~np.isfinite(out) & ~empty if finite else np.zeros(text.shape, dtype=bool))
        if not empty_ok:
            bad |= empty
        if out is None or bad.any():  # find the first bad field, row by row, for its line
            for (line, row), flags in zip(self.rows, bad, strict=True):
                for c in range(start, len(row)):
                    if out is None or flags[c - start]:
                        self.number(line, c, row[c], finite=finite, empty_ok=empty_ok)
        assert out is not None
        return out

    def numbers(self, start: int = 0, finite: bool = True, empty_ok: bool = False
                ) -> Iterator[tuple[int, list[str], list[float]]]:
        """Each row with its fields from ``start`` on as floats."""
        for line, row in self.rows:
            yield line, row, [self.number(line, c, row[c], finite=finite, empty_ok=empty_ok)
                              for c in range(start, len(row))]


def read_table(path: Path, columns: list[str] | None = None, what: str = "CSV file",
               min_rows: int = 0) -> Table:
    """Read a CSV file; ``columns``: the exact header expected (None: any non-empty one)."""
    path = Path(path)
    text = read_text(path, what)
    try:
        raw = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as exc:
        raise InputError(f"{path}: not a valid CSV file ({exc})") from None
    if not raw or not raw[0]:
        raise InputError(f"{path}: empty file; expected a header line "
                         f"{','.join(columns) if columns else ''}".rstrip())
    header = raw[0]
    if columns is not None and header != columns:
        raise InputError(f"{path}: line 1: expected columns {','.join(columns)}, got "
                         f"{','.join(header)[:200]}")
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise InputError(f"{path}: line 1: column '{dup}' appears twice")
    rows = []
    for k, row in enumerate(raw[1:], start=2):
        if not row:
            continue
        if len(row) != len(header):
            raise InputError(f"{path}: line {k}: expected {len(header)} fields, got {len(row)}")
        rows.append((k, row))
    if len(rows) < min_rows:
        raise InputError(f"{path}: expected at least {min_rows} data rows, got {len(rows)}")
    return Table(path, header, rows)
