"""A small, strict PLY reader and writer (numpy only).

covplan writes its own PLY files so that their bytes are deterministic (no timestamps, fixed
property order) and reads PLY vertex data itself so that a truncated or corrupt file is
reported as such, not silently read short.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from covplan.errors import InputError
from covplan.io.files import LIMITS, check_input_file

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list[tuple[str, str]] = field(default_factory=list)  # (name, dtype)
    lists: list[tuple[str, str, str]] = field(default_factory=list)  # (name, count t, item t)


@dataclass
class PlyHeader:
    fmt: str  # "ascii", "binary_little_endian", "binary_big_endian"
    elements: list[PlyElement]
    comments: list[str]
    data_offset: int

    def element(self, name: str) -> PlyElement | None:
        return next((e for e in self.elements if e.name == name), None)


def read_header(path: Path) -> PlyHeader:
    """Parse a PLY header; raise InputError naming the file on anything malformed (or on
    anything but a regular file within covplan.io.files.LIMITS.structure)."""
    check_input_file(path, "PLY file", LIMITS.structure)
    try:
        with open(path, "rb") as fh:
            head = fh.read(65536)
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder; expected a PLY file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    if not head.startswith(b"ply"):
        raise InputError(f"{path}: not a PLY file (no 'ply' magic)")
    end = head.find(b"end_header")
    if end < 0:
        raise InputError(f"{path}: corrupt PLY header (no end_header)")
    nl = head.find(b"\n", end)
    if nl < 0:
        raise InputError(f"{path}: corrupt PLY header (truncated after end_header)")
    lines = head[:end].decode("ascii", errors="replace").splitlines()[1:]
    fmt = ""
    elements: list[PlyElement] = []
    comments: list[str] = []
    for raw in lines:
        words = raw.split()
        if not words:
            continue
        key = words[0]
        if key == "format" and len(words) >= 2:
            fmt = words[1]
        elif key in ("comment", "obj_info"):
            comments.append(raw.strip()[len(key) :].strip())
        elif key == "element" and len(words) == 3:
            try:
                count = int(words[2])
            except ValueError:
                raise InputError(f"{path}: corrupt PLY header (element count {words[2]!r})") from None
            if count < 0:
                raise InputError(f"{path}: corrupt PLY header (element {words[1]} has count "
                                 f"{count}; expected a count >= 0)")
            if any(e.name == words[1] for e in elements):
                raise InputError(f"{path}: corrupt PLY header (element {words[1]} appears twice)")
            elements.append(PlyElement(words[1], count))
        elif key == "property" and elements:
            if len(words) == 5 and words[1] == "list":
                if words[2] not in _TYPES or words[3] not in _TYPES:
                    raise InputError(f"{path}: corrupt PLY header (property {raw.strip()!r})")
                elements[-1].lists.append((words[4], _TYPES[words[2]], _TYPES[words[3]]))
            elif len(words) == 3 and words[1] in _TYPES:
                if elements[-1].lists:
                    elements[-1].lists.append((words[2], "", _TYPES[words[1]]))
                else:
                    elements[-1].properties.append((words[2], _TYPES[words[1]]))
            else:
                raise InputError(f"{path}: corrupt PLY header (property {raw.strip()!r})")
            el = elements[-1]
            prop_names = [n for n, _ in el.properties] + [n for n, _, _ in el.lists]
            if len(set(prop_names)) != len(prop_names):
                raise InputError(f"{path}: corrupt PLY header (property {prop_names[-1]} of "
                                 f"element {el.name} appears twice)")
        elif key == "property":
            raise InputError(f"{path}: corrupt PLY header (property before any element)")
        else:
            raise InputError(f"{path}: corrupt PLY header (line {raw.strip()!r})")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(f"{path}: corrupt PLY header (format {fmt!r})")
    return PlyHeader(fmt, elements, comments, nl + 1)


def check_integrity(path: Path, header: PlyHeader) -> None:
    """Raise InputError if a PLY's data does not match its header's counts: a binary file
    shorter than the header says (or, with no list properties, of any other length); a text
    file with fewer or more data lines than the elements' counts."""
    if header.fmt == "ascii":
        with open(path, "rb") as fh:
            fh.seek(header.data_offset)
            lines = sum(1 for line in fh if line.strip())
        want = sum(el.count for el in header.elements)
        if lines != want:
            raise InputError(f"{path}: PLY header promises {want} data rows "
                             f"({', '.join(f'{el.count} {el.name}' for el in header.elements)})"
                             f", file has {lines}; expected counts that match the data")
        return
    size = os.path.getsize(path) - header.data_offset
    need = 0
    for el in header.elements:
        if el.lists:
            # Variable-size records: the fixed part alone gives a lower bound.
            fixed = sum(np.dtype(t).itemsize for _, t in el.properties)
            per = fixed + sum(np.dtype(c).itemsize for _, c, _ in el.lists if c)
            need += el.count * per
        else:
            need += el.count * sum(np.dtype(t).itemsize for _, t in el.properties)
    if size < need:
        raise InputError(
            f"{path}: truncated PLY (header promises at least {need} bytes of data, file has {size})"
        )
    if size > need and not any(el.lists for el in header.elements):
        raise InputError(f"{path}: PLY has {size - need} bytes of data beyond what its header "
                         f"promises ({', '.join(f'{el.count} {el.name}' for el in header.elements)}"
                         "); expected counts that match the data")


def read_vertices(path: Path, header: PlyHeader | None = None
                  ) -> tuple[dict[str, np.ndarray], PlyHeader]:
    """Read the ``vertex`` element of a PLY (which must come first) as named columns.
    ``header``: one already read and checked (else it is read and checked here)."""
    if header is None:
        header = read_header(path)
        check_integrity(path, header)
    if not header.elements or header.elements[0].name != "vertex":
        raise InputError(f"{path}: PLY has no leading 'vertex' element")
    vert = header.elements[0]
    if vert.lists:
        raise InputError(f"{path}: PLY vertex element has list properties")
    names = [n for n, _ in vert.properties]
    if header.fmt == "ascii":
        with open(path, "rb") as fh:
            fh.seek(header.data_offset)
            rows = []
            for _ in range(vert.count):
                line = fh.readline()
                if not line:
                    raise InputError(f"{path}: truncated PLY (expected {vert.count} vertex rows)")
                rows.append(line)
        for k, line in enumerate(rows):
            if len(line.split()) != len(names):
                raise InputError(f"{path}: vertex {k}: expected {len(names)} numbers "
                                 f"({' '.join(names)}), got {len(line.split())}")
        try:
            data = np.loadtxt(rows, dtype=np.float64, ndmin=2) if rows else np.zeros((0, len(names)))
        except (ValueError, UnicodeDecodeError):
            raise InputError(f"{path}: corrupt PLY vertex data (expected numbers)") from None
        cols = {n: data[:, i] for i, n in enumerate(names)}
    else:
        order = "<" if header.fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(n, order + t) for n, t in vert.properties])
        with open(path, "rb") as fh:
            fh.seek(header.data_offset)
            buf = fh.read(dtype.itemsize * vert.count)
        if len(buf) < dtype.itemsize * vert.count:
            raise InputError(f"{path}: truncated PLY (vertex data ends early)")
        arr = np.frombuffer(buf, dtype=dtype, count=vert.count)
        with np.errstate(invalid="ignore", over="ignore"):  # garbage is caught by the callers
            cols = {n: arr[n].astype(np.float64) for n in names}
    return cols, header


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename."""
    atomic_write_files([(path, data)])


def atomic_write_files(items: list[tuple[Path, bytes]]) -> None:
    """Write several files that belong together (a PLY and its sidecar): every one to a
    temporary file beside it first, then the renames in the given order (put the file that
    refers to the others last), so a failure while writing leaves every old file as it was."""
    tmps: list[str] = []
    try:
        for path, data in items:
            folder = path.parent if str(path.parent) else Path(".")
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
            tmps.append(tmp)
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.chmod(tmp, 0o666 & ~_umask())
        for (path, _), tmp in zip(items, tmps, strict=True):
            os.replace(tmp, path)
    except BaseException:
        for tmp in tmps:
            if os.path.exists(tmp):
                os.unlink(tmp)
        raise


#: Longest header line a PLY covplan writes may have, in characters with its newline. RPly
#: (the reader inside Open3D and others) refuses, or overflows its buffer on, lines of 1,024
#: and more; keeping every line under 1,000 leaves a margin.
HEADER_LINE_MAX = 999


def header_comment(text: str) -> str:
    """``text`` made safe as one PLY comment: ASCII (other characters as ``\\uXXXX``), no
    line breaks or control characters, and cut (ending in "...") so that ``comment <text>``
    fits HEADER_LINE_MAX with its newline. Comments that must survive whole (a CRS) are
    shortened by their writer beforehand (see covplan.io.landmarks)."""
    clean = "".join(c if " " <= c <= "~" else ("?" if ord(c) < 128 else f"\\u{ord(c):04x}")
                    for c in text)
    room = HEADER_LINE_MAX - len("comment \n")
    return clean if len(clean) <= room else clean[: room - 3] + "..."


def encode_vertices(columns: dict[str, np.ndarray], comments: list[str], ascii: bool) -> bytes:
    """Encode float32 vertex columns (in the given order) as a PLY file."""
    names = list(columns)
    count = len(next(iter(columns.values()))) if columns else 0
    fmt = "ascii" if ascii else "binary_little_endian"
    lines = ["ply", f"format {fmt} 1.0"]
    lines += [f"comment {header_comment(c)}" for c in comments]
    lines.append(f"element vertex {count}")
    lines += [f"property float {n}" for n in names]
    lines.append("end_header")
    head = ("\n".join(lines) + "\n").encode("ascii")
    table = np.column_stack([np.asarray(columns[n], dtype=np.float32) for n in names])
    if ascii:
        body = "".join(" ".join(f"{v:.7g}" for v in row) + "\n" for row in table.tolist())
        return head + body.encode("ascii")
    dtype = np.dtype([(n, "<f4") for n in names])
    rec = np.empty(count, dtype=dtype)
    for i, n in enumerate(names):
        rec[n] = table[:, i]
    return head + rec.tobytes()
