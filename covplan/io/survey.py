"""Survey point clouds: LAS/LAZ (ASPRS, read with laspy and its lazrs backend) and E57 (ASTM
E2807, read with pye57), in the projected coordinates surveys deliver them in.

Coordinates are read as float64 and a local origin (``offset``) is subtracted before anything
becomes float32: UTM eastings and northings have six and seven digits, and float32 keeps only
about seven significant digits (centimetres at 500 km). The offset and the scan's coordinate
reference system are recorded in the landmark file's comments (:func:`georef_comments`) and read
back by :func:`georef_from_comments`.

Arrays: points (N, 3) float64 m, in the scan's frame (projected x = easting, y = northing,
z = height) less ``offset``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from covplan.errors import InputError
from covplan.io.geo import Geo

LAS_MAGIC = b"LASF"
E57_MAGIC = b"ASTM-E57"
AUTO_OFFSET_STEP = 100.0  # m: ``offset: auto`` rounds the bounding-box minimum to this


@dataclass(frozen=True)
class SurveyCloud:
    """A survey cloud as read, before the offset: ``points`` (N, 3) float64 m in the file's
    frame; ``crs``: the coordinate reference system as WKT or an authority code such as
    ``EPSG:32633`` (None when the file names none); ``classes``: (N,) ASPRS class per point
    (None for E57, which has no classification)."""

    points: np.ndarray
    crs: str | None
    classes: np.ndarray | None


def sniff(path: Path) -> str | None:
    """"las" or "e57" when the file starts with that format's signature, else None."""
    try:
        with open(path, "rb") as fh:
            magic = fh.read(8)
    except OSError:
        return None
    if magic.startswith(LAS_MAGIC):
        return "las"
    if magic.startswith(E57_MAGIC):
        return "e57"
    return None


def check_las_header(path: Path) -> None:
    """Check the LAS public header block's sizes against the file before laspy reads it:
    laspy trusts the header's counts and loops for minutes on garbage after "LASF"."""
    import struct

    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(227)
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    if len(head) < 227:
        raise InputError(f"{path}: corrupt LAS file (header is {len(head)} bytes, expected 227+)")
    major, minor = head[24], head[25]
    header_size, offset, n_vlr = struct.unpack_from("<HII", head, 94)
    fmt, rec_len = head[104], struct.unpack_from("<H", head, 105)[0]
    if major != 1 or minor > 4:
        raise InputError(f"{path}: corrupt LAS file (version {major}.{minor}, expected 1.0-1.4)")
    if not 227 <= header_size <= offset <= size:
        raise InputError(f"{path}: corrupt or truncated LAS file (header size {header_size}, "
                         f"points at byte {offset}, file {size} bytes)")
    if n_vlr * 54 > offset - header_size:
        raise InputError(f"{path}: corrupt LAS file ({n_vlr} variable-length records do not fit "
                         f"in {offset - header_size} bytes)")
    if (fmt & 0x3F) > 10 or rec_len < 20:
        raise InputError(f"{path}: corrupt LAS file (point format {fmt & 0x3F}, record "
                         f"{rec_len} bytes)")


def read_las(path: Path) -> SurveyCloud:
    """Read a LAS or LAZ file (any version laspy reads; LAZ through lazrs)."""
    import laspy

    check_las_header(path)
    try:
        las = laspy.read(str(path))
        pts = np.column_stack([np.asarray(las.x, dtype=np.float64),
                               np.asarray(las.y, dtype=np.float64),
                               np.asarray(las.z, dtype=np.float64)])
        classes = np.asarray(las.classification, dtype=np.int64)
    except Exception as exc:  # laspy and lazrs raise many types for corrupt files
        raise InputError(f"{path}: corrupt or unreadable LAS/LAZ file ({_first_line(exc)})") from None
    crs = None
    try:
        parsed = las.header.parse_crs()
    except Exception:  # an unparsable CRS record: the points are still good
        parsed = None
    if parsed is not None:
        crs = crs_text(parsed)
    return SurveyCloud(pts, crs, classes)


def read_e57(path: Path) -> SurveyCloud:
    """Read every scan of an E57 file, each placed by its pose (pye57 applies it)."""
    import pye57

    try:
        e57 = pye57.E57(str(path))
        parts = []
        for i in range(e57.scan_count):
            d = e57.read_scan(i, ignore_missing_fields=True, transform=True)
            parts.append(np.column_stack([np.asarray(d["cartesianX"], dtype=np.float64),
                                          np.asarray(d["cartesianY"], dtype=np.float64),
                                          np.asarray(d["cartesianZ"], dtype=np.float64)]))
        e57.close()
    except Exception as exc:  # libE57Format raises its own exception types
        raise InputError(f"{path}: corrupt or unreadable E57 file ({_first_line(exc)})") from None
    if not parts:
        raise InputError(f"{path}: E57 file has no scans")
    return SurveyCloud(np.vstack(parts), None, None)


def _first_line(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:200] if text else type(exc).__name__


def crs_text(crs) -> str:  # type: ignore[no-untyped-def]
    """A pyproj CRS as ``AUTH:CODE`` when it has one, else as one-line WKT."""
    auth = crs.to_authority(min_confidence=90)
    if auth is not None:
        return f"{auth[0]}:{auth[1]}"
    return " ".join(crs.to_wkt().split())


def auto_offset(points: np.ndarray) -> np.ndarray:
    """(3,) m: the bounding-box minimum, each axis rounded towards zero to 100 m (so UTM
    coordinates lose their leading digits and a scan near the origin keeps its coordinates)."""
    lo = points.min(axis=0)
    return np.trunc(lo / AUTO_OFFSET_STEP) * AUTO_OFFSET_STEP + 0.0  # + 0.0: no -0.0


def georef_comments(offset: np.ndarray, crs: str | None) -> list[str]:
    """Landmark-file comment lines that record the local origin and the CRS."""
    lines = ["offset " + " ".join(_fmt(x) for x in offset)]
    if crs:
        lines.append(f"crs {crs}")
    return lines


def _fmt(x: float) -> str:
    return repr(float(x)) if not float(x).is_integer() else str(int(x))


@dataclass(frozen=True)
class Georef:
    """What a landmark file says about where it is: ``offset`` (3,) m subtracted from the
    source's coordinates, ``crs`` the source's CRS (None when unknown)."""

    offset: tuple[float, float, float]
    crs: str | None
    crs_sidecar: str | None = None  # the sidecar holding the CRS, and why it was not read


def georef_from_comments(comments: tuple[str, ...] | list[str]) -> Georef | None:
    """The offset and CRS recorded by :func:`georef_comments`, or None if there is none."""
    offset = None
    crs = None
    missing = None
    for c in comments:
        if c.startswith("offset "):
            try:
                vals = [float(x) for x in c.split()[1:]]
            except ValueError:
                continue
            if len(vals) == 3 and all(math.isfinite(v) for v in vals):
                offset = (vals[0], vals[1], vals[2])
        elif c.startswith("crs "):
            crs = c[4:].strip() or None
        elif c.startswith("crs_wkt "):  # a sidecar read_landmarks could not put back
            missing = c[8:].strip()
    if offset is None:
        return None
    return Georef(offset, crs, missing if crs is None else None)


def geo_from_georef(ref: Georef, where: str) -> Geo:
    """The mission's geo anchor at a landmark file's local origin: the offset point converted
    from the source's CRS to WGS84 (pyproj), heading = the azimuth of the projected +x axis
    (grid east), which differs from 90 by the meridians' convergence (about 1-2 degrees at
    the edge of a UTM zone). alt = the offset's z (the survey's heights, taken as AMSL).

    ``where`` names the landmark source in the error when the CRS is missing or unknown."""
    import pymap3d
    import pyproj

    if ref.crs is None and ref.crs_sidecar is not None:
        raise InputError(f"{where}: geo: from-structure needs the structure's coordinate reference "
                         f"system, which the landmark file keeps in its sidecar "
                         f"{ref.crs_sidecar}; keep that file beside the PLY")
    if ref.crs is None:
        raise InputError(f"{where}: geo: from-structure needs the structure's coordinate reference "
                         "system, and the landmark file records none (a LAS file with a CRS "
                         "record gives one)")
    try:
        crs = pyproj.CRS.from_user_input(ref.crs)
        to_wgs = pyproj.Transformer.from_crs(crs, "EPSG:4326", always_xy=True)
    except pyproj.exceptions.CRSError as exc:
        raise InputError(f"{where}: crs {ref.crs[:80]!r}: not a coordinate reference system "
                         f"pyproj knows ({_first_line(exc)})") from None
    x, y, z = ref.offset
    if crs.is_geographic:
        raise InputError(f"{where}: crs {ref.crs[:80]!r} is geographic (degrees); geo: "
                         "from-structure expects projected coordinates in metres")
    lon0, lat0 = to_wgs.transform(x, y)
    lon1, lat1 = to_wgs.transform(x + 100.0, y)
    if not all(math.isfinite(v) for v in (lon0, lat0, lon1, lat1)):
        raise InputError(f"{where}: offset {list(ref.offset)} lies outside crs {ref.crs[:80]!r}")
    az, _, _ = pymap3d.geodetic2aer(lat1, lon1, z, lat0, lon0, z)
    return Geo(float(lat0), float(lon0), float(z), float(az) % 360.0)
