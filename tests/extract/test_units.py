"""Survey units (issue 26): a LAS in US survey feet, one in international feet (a compound
CRS mixing them with metres), GeoTIFF keys, an E57 with scaled-integer coordinates and a CRS
in feet, and structure.units for files and meshes with no CRS: each extracted to its size in
metres, the factor recorded, shown by --stats and used back by geo: from-structure."""

from __future__ import annotations

import uuid
from pathlib import Path

import laspy
import numpy as np
import pye57
import pyproj
import pytest
from cp_helpers import ROOT, write_las
from cp_helpers import make_examples as mx
from pye57 import libe57
from typer.testing import CliRunner

from covplan.cli import app
from covplan.errors import InputError
from covplan.extract.extract import extract, resolve_geo
from covplan.io.landmarks import read_landmarks
from covplan.io.survey import georef_from_comments
from covplan.mission import ExtractOptions, parse_mission

runner = CliRunner()
US_FT = 1200.0 / 3937.0
FT = 0.3048
#: the issue's building: 60 x 40 x 45 ft
SIZE_FT = np.array([60.0, 40.0, 45.0])
#: a site in Nebraska's state plane, in US survey feet (easting, northing, height)
NEBRASKA_FT = np.array([1_650_000.0, 520_000.0, 1_200.0])


def _building(size: np.ndarray, seed: int = 0) -> np.ndarray:
    """A noisy scan (no floor) of a box of ``size`` (any unit), ~30 000 points."""
    v, f = mx.prism(np.array([[0, 0], [size[0], 0], [size[0], size[1]], [0, size[1]]]),
                    0.0, float(size[2]))
    return mx.scan(v, f, 30_000, 0.002 * size.max() / 60, seed)


def _extent(r) -> np.ndarray:  # type: ignore[no-untyped-def]
    return r.bbox_max - r.bbox_min


CASES = [
    # (crs, unit of x/y, unit of z, name)
    ("EPSG:6880", US_FT, US_FT, "us-ft"),           # NAD83(2011) / Nebraska (ftUS)
    ("EPSG:2223", FT, FT, "ft"),                    # NAD83 / Arizona Central (ft)
    ("EPSG:6880+8228", US_FT, FT, "us-ft / ft"),    # + NAVD88 height (ft): a compound mix
    ("EPSG:2236+5703", US_FT, 1.0, "us-ft / m"),    # Florida East (ftUS) + NAVD88 height (m)
]


@pytest.mark.parametrize("crs,fh,fv,name", CASES, ids=[c[0] for c in CASES])
def test_las_in_feet_is_extracted_to_its_size_in_metres(tmp_path, crs, fh, fv, name):
    size_file = SIZE_FT * np.array([1, 1, fh / fv])  # heights in their own unit
    pts = _building(size_file) + NEBRASKA_FT
    path = tmp_path / "scan.las"
    write_las(path, pts, crs)
    r = extract(path, ExtractOptions(voxel=0.5, k=10))
    assert r.units.name == name and r.units.source == "crs"
    assert r.units.horizontal == pytest.approx(fh, rel=1e-12)
    assert r.units.vertical == pytest.approx(fv, rel=1e-12)
    want = SIZE_FT * fh  # 60 x 40 x 45 ft in metres: 18.29 x 12.19 x 13.72
    np.testing.assert_allclose(_extent(r), want, atol=0.05)
    # voxel 0.5 means metres: landmark spacing about half a metre, not 0.15 m (half a foot)
    d = np.sort(np.linalg.norm(r.landmarks.positions[:, None] - r.landmarks.positions[None, :200],
                               axis=2), axis=0)[1]
    assert 0.3 < float(np.median(d)) < 0.7
    # the offset is in metres, and geo: from-structure gets the CRS's own units back
    out = tmp_path / "lm.ply"
    res = runner.invoke(app, ["extract", str(path), "-o", str(out), "--voxel", "0.5",
                              "--stats"])
    assert res.exit_code == 0, res.output
    assert name in res.output and f"{fh:.10g}" in res.output
    lm = read_landmarks(out)
    ref = georef_from_comments(lm.comments)
    assert ref.horizontal == pytest.approx(fh) and ref.vertical == pytest.approx(fv)
    m = parse_mission({"agents": [{"name": "a", "position": [40, 0, 5]}],
                       "geo": "from-structure", "landmarks": str(out)}, tmp_path / "m.yaml")
    geo = resolve_geo(m, lm, str(out)).geo
    horiz = pyproj.CRS(crs).sub_crs_list[0] if "+" in crs else pyproj.CRS(crs)
    to_wgs = pyproj.Transformer.from_crs(horiz, "EPSG:4326", always_xy=True)
    lon, lat = to_wgs.transform(ref.offset[0] / fh, ref.offset[1] / fh)
    assert geo.lat == pytest.approx(lat, abs=1e-9) and geo.lon == pytest.approx(lon, abs=1e-9)
    # and the local origin lies at the scan's corner, in metres
    lon0, lat0 = to_wgs.transform(*(pts.min(axis=0)[:2]))
    assert abs(lat0 - lat) < 200 / 111e3 and abs(lon0 - lon) < 200 / 80e3


def test_geotiff_keys_give_the_units_when_the_crs_names_no_code(tmp_path):
    """A LAS 1.2 with GeoTIFF keys only for the units (user-defined CRS, ProjLinearUnits =
    US survey foot): converted from the keys."""
    pts = _building(SIZE_FT)
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([0.01] * 3)
    header.offsets = np.floor(pts.min(axis=0))
    keys = laspy.vlrs.known.GeoKeyDirectoryVlr()
    keys.geo_keys_header.key_directory_version = 1
    keys.geo_keys_header.key_revision = 1
    keys.geo_keys_header.minor_revision = 0
    entries = []
    for key_id, value in ((1024, 1), (3072, 32767), (3076, 9003), (4099, 9003)):
        e = laspy.vlrs.geotiff.GeoKeyEntryStruct()
        e.id, e.tiff_tag_location, e.count, e.value_offset = key_id, 0, 1, value
        entries.append(e)
    keys.geo_keys = entries
    keys.geo_keys_header.number_of_keys = len(entries)
    header.vlrs.append(keys)
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    path = tmp_path / "keys.las"
    las.write(str(path))
    r = extract(path, ExtractOptions(voxel=0.5, k=10))
    assert r.units.name == "us-ft" and r.units.source == "geotiff keys"
    np.testing.assert_allclose(_extent(r), SIZE_FT * US_FT, atol=0.05)


def _write_e57_scaled(path: Path, pts: np.ndarray, scale: float, crs: str = "") -> None:
    """An E57 whose coordinates are scaled integers (``scale`` per step) and whose
    coordinateMetadata is ``crs``."""
    e = pye57.E57.__new__(pye57.E57)
    e.path = str(path)
    e.image_file = libe57.ImageFile(str(path), "w")
    imf = e.image_file
    imf.extensionsAdd("", libe57.E57_V1_0_URI)
    root = imf.root()
    root.set("formatName", libe57.StringNode(imf, "ASTM E57 3D Imaging Data File"))
    root.set("guid", libe57.StringNode(imf, f"{{{uuid.UUID(int=1)}}}"))
    root.set("versionMajor", libe57.IntegerNode(imf, libe57.E57_FORMAT_MAJOR))
    root.set("versionMinor", libe57.IntegerNode(imf, libe57.E57_FORMAT_MINOR))
    root.set("coordinateMetadata", libe57.StringNode(imf, crs))
    root.set("data3D", libe57.VectorNode(imf, True))
    root.set("images2D", libe57.VectorNode(imf, True))
    scan = libe57.StructureNode(imf)
    scan.set("guid", libe57.StringNode(imf, f"{{{uuid.UUID(int=2)}}}"))
    proto = libe57.StructureNode(imf)
    q = np.round(pts / scale)
    lo, hi = int(q.min()) - 1, int(q.max()) + 1
    for c in ("cartesianX", "cartesianY", "cartesianZ"):
        proto.set(c, libe57.ScaledIntegerNode(imf, lo, lo, hi, scale, 0.0))
    points = libe57.CompressedVectorNode(imf, proto, libe57.VectorNode(imf, True))
    scan.set("points", points)
    root["data3D"].append(scan)
    arrays, buffers = e.make_buffers(["cartesianX", "cartesianY", "cartesianZ"], len(pts))
    for i, c in enumerate(("cartesianX", "cartesianY", "cartesianZ")):
        arrays[c][:] = pts[:, i]
    w = points.writer(buffers)
    w.write(len(pts))
    w.close()
    imf.close()


def test_e57_with_scaled_coordinates_is_extracted_to_its_size_in_metres(tmp_path):
    size = SIZE_FT * FT  # a building of 18.3 x 12.2 x 13.7 m, stored in 1 mm steps
    path = tmp_path / "m.e57"
    _write_e57_scaled(path, _building(size) + [300.0, 200.0, 0.0], 0.001)
    e57 = pye57.E57(str(path))
    proto = libe57.StructureNode(e57.data3d[0]["points"].prototype())
    assert libe57.ScaledIntegerNode(proto.get("cartesianX")).scale() == 0.001  # 1 mm steps
    e57.close()
    r = extract(path, ExtractOptions(voxel=0.5, k=10))
    assert r.units.name == "m" and r.units.source == "default"
    np.testing.assert_allclose(_extent(r), size, atol=0.05)
    # an E57 whose coordinateMetadata is a CRS in US survey feet: converted by it
    path = tmp_path / "ft.e57"
    _write_e57_scaled(path, _building(SIZE_FT) + NEBRASKA_FT, 0.01,
                      pyproj.CRS("EPSG:6880").to_wkt())
    r = extract(path, ExtractOptions(voxel=0.5, k=10))
    assert r.units.name == "us-ft" and r.crs == "EPSG:6880"
    np.testing.assert_allclose(_extent(r), SIZE_FT * US_FT, atol=0.05)


def test_structure_units_overrides_and_fills_in(tmp_path):
    """No CRS (a PLY cloud, a mesh): metres unless structure.units says; a CRS can be
    overridden; a bad value is one line."""
    pts = _building(SIZE_FT)
    ply = tmp_path / "ft.ply"
    mx.write_ply_cloud(ply, pts, "a building in feet, no CRS")
    assert extract(ply, ExtractOptions(voxel=0.5, k=10)).units.source == "default"
    r = extract(ply, ExtractOptions(voxel=0.5, k=10, units="ft"))
    assert r.units.source == "structure.units"
    np.testing.assert_allclose(_extent(r), SIZE_FT * FT, atol=0.05)
    las = tmp_path / "m.las"
    write_las(las, pts, "EPSG:6880")
    r = extract(las, ExtractOptions(voxel=0.5, k=10, units="m"))  # the user knows better
    np.testing.assert_allclose(_extent(r), SIZE_FT, atol=0.05)
    # a mesh, through a mission
    mesh = ROOT / "examples" / "l_building.ply"
    doc = {"structure": {"path": str(mesh), "voxel": 1.0, "units": "us-ft"},
           "agents": [{"name": "a", "position": [40, 0, 5]}]}
    m = parse_mission(doc, tmp_path / "m.yaml")
    assert m.structure.options.units == "us-ft"
    r_ft = extract(mesh, m.structure.options)
    r_m = extract(mesh, ExtractOptions(voxel=1.0))
    np.testing.assert_allclose(_extent(r_ft), _extent(r_m) * US_FT, rtol=1e-9)
    doc["structure"]["units"] = "feet"
    with pytest.raises(InputError, match=r"structure\.units: expected one of auto, m, ft, "
                       r"us-ft, got 'feet'"):
        parse_mission(doc, tmp_path / "m.yaml")
    res = runner.invoke(app, ["extract", str(ply), "-o", str(tmp_path / "o.ply"), "--units",
                              "yard"])
    assert res.exit_code == 2 and "--units: expected one of" in res.output
