"""Survey point clouds: LAS/LAZ (ASPRS, read with laspy and its lazrs backend) and E57 (ASTM
E2807, read with pye57), in the projected coordinates surveys deliver them in.

Coordinates are read as float64 and a local origin (``offset``) is subtracted before anything
becomes float32: UTM eastings and northings have six and seven digits, and float32 keeps only
about seven significant digits (centimetres at 500 km). The offset and the scan's coordinate
reference system are recorded in the landmark file's comments (:func:`georef_comments`) and read
back by :func:`georef_from_comments`.

Units: the CRS names the coordinates' linear units (pyproj's axis info; a compound CRS may
give heights in another unit than eastings and northings, and a CRS with no vertical part
gives heights in its horizontal unit, as LAS readers take them); GeoTIFF keys
ProjLinearUnits / VerticalUnits fill in when the CRS says nothing. The points are converted
to metres in float64 before anything else (:class:`Units`), and the factors are recorded with
the offset, so that ``geo: from-structure`` converts the local origin back into the CRS's own
units.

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
#: metres per unit of the ``structure.units`` names
UNIT_FACTORS = {"m": 1.0, "ft": 0.3048, "us-ft": 1200.0 / 3937.0}
#: EPSG unit codes of GeoTIFF's ProjLinearUnits (3076) and VerticalUnits (4099) keys
_EPSG_UNITS = {9001: "m", 9002: "ft", 9003: "us-ft"}


@dataclass(frozen=True)
class Units:
    """The linear units of a structure's coordinates: ``horizontal`` and ``vertical`` in
    metres per unit (1 for metres), ``name`` (m, ft, us-ft, or two names for a mix such as
    "us-ft / m"), ``source`` what said so ("crs", "geotiff keys", "structure.units",
    "default")."""

    horizontal: float = 1.0
    vertical: float = 1.0
    name: str = "m"
    source: str = "default"

    @property
    def factors(self) -> np.ndarray:
        """(3,) metres per unit of x, y, z."""
        return np.array([self.horizontal, self.horizontal, self.vertical])

    def is_metres(self) -> bool:
        return self.horizontal == 1.0 and self.vertical == 1.0


def unit_name(factor: float) -> str:
    """m, ft or us-ft for their factors (to 1e-9), else the factor as "<f> m"."""
    for name, f in UNIT_FACTORS.items():
        if abs(factor - f) <= 1e-9 * f:
            return name
    return f"{factor:.10g} m"


def units_named(name: str, source: str) -> Units:
    f = UNIT_FACTORS[name]
    return Units(f, f, name, source)


def _units_of(h: float | None, v: float | None, source: str) -> Units | None:
    if h is None:
        return None
    v = h if v is None else v
    name = unit_name(h) if abs(h - v) <= 1e-9 * h else f"{unit_name(h)} / {unit_name(v)}"
    return Units(float(h), float(v), name, source)


def crs_units(crs) -> Units | None:  # type: ignore[no-untyped-def]
    """The linear units a pyproj CRS gives x, y (its projected axes) and z (its vertical
    part, or a third "up" axis; the horizontal unit when it has neither); None when its
    horizontal axes are not linear (a geographic CRS, in degrees)."""
    def source(c):  # type: ignore[no-untyped-def]
        return c.source_crs if getattr(c, "is_bound", False) and c.source_crs is not None else c

    crs = source(crs)
    parts = [source(c) for c in crs.sub_crs_list] if crs.is_compound else [crs]
    h = v = None
    for part in parts:
        if part.is_geographic and not part.is_vertical:
            return None
        for ax in part.axis_info:
            factor = ax.unit_conversion_factor
            if not factor or not math.isfinite(factor) or factor <= 0:
                continue
            if part.is_vertical or ax.direction in ("up", "down"):
                v = float(factor) if v is None else v
            elif h is None:
                h = float(factor)
    return _units_of(h, v, "crs")


def geotiff_units(header) -> Units | None:  # type: ignore[no-untyped-def]
    """The ProjLinearUnits and VerticalUnits GeoTIFF keys of a LAS header, if it has them."""
    keys: dict[int, int] = {}
    for vlr in list(getattr(header, "vlrs", [])):
        for key in getattr(vlr, "geo_keys", None) or []:
            if key.tiff_tag_location == 0:  # the value is the key's own
                keys[int(key.id)] = int(key.value_offset)
    h = _EPSG_UNITS.get(keys.get(3076, 0))
    v = _EPSG_UNITS.get(keys.get(4099, 0))
    if h is None:
        return None
    return _units_of(UNIT_FACTORS[h], UNIT_FACTORS[v] if v else None, "geotiff keys")


@dataclass(frozen=True)
class SurveyCloud:
    """A survey cloud as read, before the offset: ``points`` (N, 3) float64 m in the file's
    frame; ``crs``: the coordinate reference system as WKT or an authority code such as
    ``EPSG:32633`` (None when the file names none); ``classes``: (N,) ASPRS class per point
    (None for E57, which has no classification)."""

    points: np.ndarray
    crs: str | None
    classes: np.ndarray | None
    units: Units | None = None  # what the file says (None: nothing)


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
    units = None
    try:
        parsed = las.header.parse_crs()
    except Exception:  # an unparsable CRS record: the points are still good
        parsed = None
    if parsed is not None:
        crs = crs_text(parsed)
        units = crs_units(parsed)
    if units is None:
        units = geotiff_units(las.header)
    return SurveyCloud(pts, crs, classes, units)


def read_e57(path: Path) -> SurveyCloud:
    """Read every scan of an E57 file, each placed by its pose (pye57 applies it, and the
    scale and offset of coordinates stored as scaled integers). The file's CRS, when its
    ``coordinateMetadata`` names one pyproj knows, gives the units (E57 itself says metres)."""
    import pye57
    import pyproj

    try:
        e57 = pye57.E57(str(path))
        parts = []
        for i in range(e57.scan_count):
            d = e57.read_scan(i, ignore_missing_fields=True, transform=True)
            parts.append(np.column_stack([np.asarray(d["cartesianX"], dtype=np.float64),
                                          np.asarray(d["cartesianY"], dtype=np.float64),
                                          np.asarray(d["cartesianZ"], dtype=np.float64)]))
        try:
            meta = str(e57.root["coordinateMetadata"].value()).strip()
        except Exception:  # the element is optional
            meta = ""
        e57.close()
    except Exception as exc:  # libE57Format raises its own exception types
        raise InputError(f"{path}: corrupt or unreadable E57 file ({_first_line(exc)})") from None
    if not parts:
        raise InputError(f"{path}: E57 file has no scans")
    crs = units = None
    if meta:
        try:
            parsed = pyproj.CRS.from_user_input(meta)
        except pyproj.exceptions.CRSError:  # free text: no CRS
            parsed = None
        if parsed is not None:
            crs, units = crs_text(parsed), crs_units(parsed)
    return SurveyCloud(np.vstack(parts), crs, None, units)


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


def georef_comments(offset: np.ndarray, crs: str | None, units: Units | None = None
                    ) -> list[str]:
    """Landmark-file comment lines that record the local origin (m), the CRS and, when the
    source was not in metres, its units (``units <name> <m per x, y unit> <m per z unit>``)."""
    lines = ["offset " + " ".join(_fmt(x) for x in offset)]
    if crs:
        lines.append(f"crs {crs}")
    if units is not None and not units.is_metres():
        lines.append(f"units {units.name.replace(' ', '')} {units.horizontal!r} "
                     f"{units.vertical!r}")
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
    horizontal: float = 1.0  # m per unit of the CRS's x and y (see Units)
    vertical: float = 1.0  # m per unit of its heights


def georef_from_comments(comments: tuple[str, ...] | list[str]) -> Georef | None:
    """The offset and CRS recorded by :func:`georef_comments`, or None if there is none."""
    offset = None
    crs = None
    missing = None
    h = v = 1.0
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
        elif c.startswith("units "):
            try:
                fh, fv = (float(x) for x in c.split()[2:4])
            except ValueError:
                continue
            if math.isfinite(fh) and math.isfinite(fv) and fh > 0 and fv > 0:
                h, v = fh, fv
    if offset is None:
        return None
    return Georef(offset, crs, missing if crs is None else None, h, v)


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
    # the offset is in metres (extract converted the source's units); the CRS wants its own
    x, y, z = ref.offset[0] / ref.horizontal, ref.offset[1] / ref.horizontal, ref.offset[2]
    if crs.is_geographic:
        raise InputError(f"{where}: crs {ref.crs[:80]!r} is geographic (degrees); geo: "
                         "from-structure expects projected coordinates")
    lon0, lat0 = to_wgs.transform(x, y)
    lon1, lat1 = to_wgs.transform(x + 100.0 / ref.horizontal, y)
    if not all(math.isfinite(v) for v in (lon0, lat0, lon1, lat1)):
        raise InputError(f"{where}: offset {list(ref.offset)} lies outside crs {ref.crs[:80]!r}")
    az, _, _ = pymap3d.geodetic2aer(lat1, lon1, z, lat0, lon0, z)
    return Geo(float(lat0), float(lon0), float(z), float(az) % 360.0)
