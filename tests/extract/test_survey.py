"""Survey inputs: LAS 1.4 / LAZ written with laspy, E57 written with pye57, in UTM-like
coordinates; the local offset, the class filter, the recorded CRS, the ground face, and the
edge-accuracy goal on the bundled survey examples."""

from __future__ import annotations

import datetime
from pathlib import Path

import laspy
import numpy as np
import pyproj
import pytest
from cp_helpers import ROOT, angles_deg, true_normals
from cp_helpers import make_examples as mx
from hypothesis import given, settings
from hypothesis import strategies as st

from covplan.errors import InputError
from covplan.extract.extract import extract, read_structure, resolve_geo
from covplan.extract.geometry import voxel_centroids
from covplan.io.landmarks import read_landmarks, write_landmarks
from covplan.io.survey import auto_offset, georef_from_comments
from covplan.mission import ExtractOptions, parse_mission

UTM = np.array([512345.0, 5412345.0, 231.0])  # m: a site in UTM zone 32N (7-digit northing)


def _block_scan(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A noisy scan of a 6 x 4 x 3 m block (local m) and its ASPRS classes: building 6 and
    a ground apron (class 2)."""
    v, f = mx.prism(np.array([[0, 0], [6, 0], [6, 4], [0, 4]], float), 0.0, 3.0)
    pts = mx.scan(v, f, 6000, 0.003, seed)
    rng = np.random.default_rng(seed)
    ground = np.column_stack([rng.uniform(-2, 8, 800), rng.uniform(-2, -0.5, 800),
                              rng.normal(0, 0.003, 800)])
    return np.vstack([pts, ground]), np.r_[np.full(len(pts), 6), np.full(len(ground), 2)]


def _write_las(path: Path, pts: np.ndarray, classes: np.ndarray, crs: str | None = None,
               version: str = "1.4", point_format: int = 6) -> None:
    header = laspy.LasHeader(point_format=point_format, version=version)
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.floor(pts.min(axis=0) / 1000) * 1000
    header.creation_date = datetime.date(2026, 1, 1)
    if crs is not None:
        header.add_crs(pyproj.CRS.from_user_input(crs))
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    las.classification = classes.astype(np.uint8)
    las.write(str(path))


@pytest.mark.parametrize("name", ["scan.las", "scan.laz"])
def test_las_and_laz_positions_survive_to_the_millimetre(tmp_path, name):
    local, cls = _block_scan()
    world = np.round((local + UTM) * 1000) / 1000  # what a 1 mm-scale file can hold
    path = tmp_path / name
    _write_las(path, world, cls, "EPSG:25832")
    raw = read_structure(path)
    assert raw.kind == "cloud" and raw.crs == "EPSG:25832"
    np.testing.assert_allclose(raw.points, world, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(raw.classes, cls)
    # float32 on the raw coordinates would lose it: a 7-digit northing keeps 0.5 m steps
    assert np.abs(world.astype(np.float32).astype(np.float64) - world).max() > 0.01

    r = extract(path, ExtractOptions(voxel=0.25, k=10, drop_underside=False))
    np.testing.assert_array_equal(r.offset, [512300.0, 5412300.0, 200.0])
    out = tmp_path / "lm.ply"
    write_landmarks(out, r.landmarks)
    lm = read_landmarks(out)  # float32 on disk
    ref = georef_from_comments(lm.comments)
    assert ref is not None and ref.crs == "EPSG:25832"
    want, _ = voxel_centroids(world - r.offset, 0.25)  # float64 all the way
    back = lm.positions + np.array(ref.offset)
    np.testing.assert_allclose(back, want + r.offset, rtol=0, atol=1e-3)


def test_las_version_and_format_read_by_content(tmp_path):
    """A LAS 1.2 file with point format 1 and a misleading name is read by its signature."""
    local, cls = _block_scan(1)
    path = tmp_path / "scan.dat"
    _write_las(path, local + UTM, cls, version="1.2", point_format=1)
    raw = read_structure(path)
    np.testing.assert_allclose(raw.points, np.round((local + UTM) * 1000) / 1000, atol=1e-6)
    assert raw.crs is None


def test_classes_keep_only_the_building(tmp_path):
    local, cls = _block_scan()
    path = tmp_path / "scan.laz"
    _write_las(path, local + UTM, cls)
    every = extract(path, ExtractOptions(voxel=0.25, k=10))
    building = extract(path, ExtractOptions(voxel=0.25, k=10, classes=(6,)))
    assert building.dropped_class == int((cls == 2).sum())
    assert every.dropped_class == 0
    # the ground apron lies outside the block's footprint: only the unfiltered run has it
    apron = lambda r: (r.landmarks.positions[:, 1] + r.offset[1] - UTM[1] < -0.4).sum()  # noqa: E731
    assert apron(every) > 20 and apron(building) == 0
    assert any(c == "classes 6" for c in building.landmarks.comments)
    with pytest.raises(InputError, match=r"no point of class 9; the file has classes 2, 6"):
        extract(path, ExtractOptions(voxel=0.25, classes=(9,)))
    mx.write_ply_cloud(tmp_path / "s.ply", local, "no classes")
    with pytest.raises(InputError, match="no per-point classification"):
        extract(tmp_path / "s.ply", ExtractOptions(voxel=0.25, classes=(6,)))


def test_e57_positions_survive_to_the_millimetre(tmp_path):
    """E57 keeps each scan in its scanner's frame (pye57 writes single-precision points, as
    scanners do) and places it by its pose; reading applies the pose in float64."""
    import pye57

    local, _ = _block_scan(2)
    local = local.astype(np.float32).astype(np.float64)  # what the file can hold
    half = len(local) // 2
    stations = [UTM + [1.0, 2.0, 0.0], UTM + [5.0, 1.0, 0.0]]  # two scanner positions
    path = tmp_path / "scan.e57"
    e57 = pye57.E57(str(path), mode="w")
    for part, station in ((local[:half], stations[0]), (local[half:], stations[1])):
        rel = part - (station - UTM)
        e57.write_scan_raw({"cartesianX": rel[:, 0].copy(), "cartesianY": rel[:, 1].copy(),
                            "cartesianZ": rel[:, 2].copy()},
                           rotation=np.array([1.0, 0.0, 0.0, 0.0]), translation=station)
    e57.close()
    world = local + UTM
    raw = read_structure(path)
    assert raw.kind == "cloud" and raw.classes is None
    np.testing.assert_allclose(raw.points, world, rtol=0, atol=1e-4)
    r = extract(path, ExtractOptions(voxel=0.25, k=10, drop_underside=False))
    out = tmp_path / "lm.ply"
    write_landmarks(out, r.landmarks)
    lm = read_landmarks(out)
    want, _ = voxel_centroids(world - r.offset, 0.25)
    np.testing.assert_allclose(lm.positions + r.offset, want + r.offset, rtol=0, atol=1e-3)


def test_explicit_offset_and_auto_offset(tmp_path):
    local, cls = _block_scan()
    path = tmp_path / "scan.las"
    _write_las(path, local + UTM, cls)
    r = extract(path, ExtractOptions(voxel=0.25, k=10, offset=(512000.0, 5412000.0, 0.0)))
    np.testing.assert_array_equal(r.offset, [512000.0, 5412000.0, 0.0])
    assert 340 < r.landmarks.positions[:, 0].min() < 346
    assert auto_offset(np.array([[-10.0, 5.0, 0.2], [3.0, 250.0, 9.0]])).tolist() == [0.0, 0.0, 0.0]
    assert auto_offset(np.array([[-250.0, 123456.7, 50.0]])).tolist() == [-200.0, 123400.0, 0.0]


def test_corrupt_las_is_one_input_error(tmp_path):
    local, cls = _block_scan()
    good = tmp_path / "good.laz"
    _write_las(good, local + UTM, cls)
    data = good.read_bytes()
    cases = {
        "head.laz": data[:300],  # cut inside the variable-length records
        "half.laz": data[: len(data) // 2],  # cut inside the compressed points
        "junk.las": b"LASF" + bytes(range(256)) * 4,  # a signature and garbage
        "short.las": b"LASF" + bytes(100),
    }
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(InputError, match=rf"{name}: corrupt"):
            read_structure(tmp_path / name)
    fake = tmp_path / "fake.e57"
    fake.write_bytes(b"not an e57 file at all")
    with pytest.raises(InputError, match=r"fake.e57: not an E57 file"):
        read_structure(fake)
    bad = tmp_path / "bad.e57"
    bad.write_bytes(b"ASTM-E57" + bytes(2000))
    with pytest.raises(InputError, match=r"bad.e57: corrupt or unreadable E57 file"):
        read_structure(bad)


def test_ground_face_dropped_overhang_kept(tmp_path):
    """The pier's foot faces the ground and goes; the hammerhead's underside, 8 m up, stays."""
    v, f = mx.pier()
    path = tmp_path / "pier.ply"
    mx.write_ply_mesh(path, v, f)
    keep = extract(path, ExtractOptions(voxel=0.4, drop_underside=False)).landmarks
    r = extract(path, ExtractOptions(voxel=0.4))
    down = keep.normals[:, 2] < -np.sin(np.radians(60))
    foot = down & (keep.positions[:, 2] < 0.4)
    assert foot.sum() > 20 and (down & (keep.positions[:, 2] > 7.9)).sum() > 40
    assert r.dropped_underside == foot.sum() == len(keep) - len(r.landmarks)
    assert (r.landmarks.normals[:, 2] < -0.9).sum() == (down & ~foot).sum()
    assert r.landmarks.positions[r.landmarks.normals[:, 2] < -0.9, 2].min() > 7.9


@settings(max_examples=8, deadline=None)
@given(st.floats(1.0, 6.0), st.floats(0.5, 2.0), st.sampled_from([0.25, 0.4]))
def test_only_the_ground_face_goes(tmp_path_factory, column, cap, voxel):
    """Any hammerhead higher than a voxel keeps its underside; the foot always goes; and a
    dropped landmark both faces down and sits within a voxel of the lowest point."""
    v, f = mx.capped_loft([(mx._rect(-1, -1, 1, 1), 0.0), (mx._rect(-1, -1, 1, 1), column)],
                          mx._rect(-1.5, -3, 1.5, 3), cap)
    path = tmp_path_factory.mktemp("u") / "m.ply"
    mx.write_ply_mesh(path, v, f)
    every = extract(path, ExtractOptions(voxel=voxel, drop_underside=False)).landmarks
    kept = extract(path, ExtractOptions(voxel=voxel)).landmarks
    left = {tuple(p) for p in kept.positions}
    gone = np.array([tuple(p) not in left for p in every.positions])
    assert gone.any()
    assert (every.normals[gone, 2] < -np.sin(np.radians(60))).all()
    assert (every.positions[gone, 2] <= voxel).all()
    overhang = (kept.normals[:, 2] < -0.9) & (kept.positions[:, 2] > column - voxel)
    assert overhang.sum() >= 0.5 * (3 * 6 - 2 * 2) / voxel**2  # half the overhang's area
    assert len(every) - len(kept) == gone.sum()


def test_geo_from_structure(tmp_path):
    """geo: from-structure anchors the world at the landmark file's offset, converted from
    its CRS: at UTM 32N's central meridian (9 deg E) grid east is true east; 300 m east of it
    grid north is rotated by the meridians' convergence, about dlon * sin(lat)."""
    mission = {"structure": {"path": "x.laz"}, "geo": "from-structure",
               "agents": [{"name": "a", "position": [0, 0, 1]}]}
    m = parse_mission(mission, tmp_path / "m.yaml")
    assert m.geo is None and m.geo_from_structure
    with pytest.raises(InputError, match="geo: expected a mapping"):
        parse_mission({**mission, "geo": "from-strcture"}, tmp_path / "m.yaml")

    local, cls = _block_scan()
    for east, heading in ((500000.0, 90.0), (500300.0, None)):
        path = tmp_path / "g.laz"
        _write_las(path, local + [east, 5400200.0, 0.0], cls, "EPSG:25832")
        lm = extract(path, ExtractOptions(voxel=0.5, k=10,
                                          offset=(east, 5400200.0, 0.0))).landmarks
        geo = resolve_geo(m, lm, "g.laz").geo
        assert geo is not None
        lon, lat = pyproj.Transformer.from_crs("EPSG:25832", "EPSG:4326",
                                               always_xy=True).transform(east, 5400200.0)
        assert geo.lat == pytest.approx(lat, abs=1e-9) and geo.lon == pytest.approx(lon, abs=1e-9)
        if heading is not None:
            assert geo.lon == pytest.approx(9.0, abs=1e-9)
            assert geo.heading == pytest.approx(90.0, abs=1e-6)
        else:
            gamma = (geo.lon - 9.0) * np.sin(np.radians(geo.lat))
            assert gamma > 0 and geo.heading == pytest.approx(90.0 + gamma, abs=1e-4)
    mx.write_ply_cloud(tmp_path / "s.ply", local, "no crs")
    lm = extract(tmp_path / "s.ply", ExtractOptions(voxel=0.5, k=10)).landmarks
    with pytest.raises(InputError, match="records none"):
        resolve_geo(m, lm, "s.ply")


SURVEY_GOAL = 0.97  # share of wall and roof landmarks within 30 deg on the noisy scans


@pytest.mark.parametrize("name", sorted(mx.SURVEY))
def test_edge_accuracy_on_the_bundled_scans(name):
    """The bundled noisy LAZ scans (5 mm noise, ~80 points/m^2) at voxel 0.4 m, k 10: at
    least 0.97 of wall and roof landmarks within 30 deg of the true normal, none inwards."""
    v, f = mx.SURVEY[name]()
    offset = mx.PIER_UTM if name == "pier" else None  # the pier's scan is in UTM 32N
    r = extract(ROOT / "examples" / f"{name}_scan.laz",
                ExtractOptions(voxel=0.4, k=10, classes=(6,), offset=offset))
    lm = r.landmarks
    tn = true_normals(v, f, lm.positions)
    ang = angles_deg(lm.normals, tn)
    wall_roof = tn[:, 2] > -np.sin(np.radians(60))
    assert (ang[wall_roof] < 30).mean() >= SURVEY_GOAL, (ang[wall_roof] < 30).mean()
    assert (ang[wall_roof] > 120).sum() == 0
    assert r.edge_refits > 0.1 * len(lm)


def test_a_mesh_in_utm_is_shifted_like_its_landmarks(tmp_path):
    """An OBJ in UTM coordinates: landmarks and the structure the report draws
    (local_structure) share one local frame, and the landmarks lie on its surface."""
    from covplan.extract.extract import local_structure

    v, f = mx.pier()
    path = tmp_path / "pier.obj"
    mx.write_obj(path, v + UTM, f)
    opts = ExtractOptions(voxel=0.4)
    r = extract(path, opts)
    raw, offset, _ = local_structure(path, opts)
    np.testing.assert_array_equal(offset, r.offset)
    want = v + UTM - offset  # open3d reorders the vertices and reads them as float32
    np.testing.assert_allclose(raw.points.min(0), want.min(0), atol=1e-4)
    np.testing.assert_allclose(raw.points.max(0), want.max(0), atol=1e-4)
    from covplan.io import _o3d

    o = _o3d.o3d()
    scene = o.t.geometry.RaycastingScene()
    scene.add_triangles(o.core.Tensor(raw.points.astype(np.float32)),
                        o.core.Tensor(raw.triangles.astype(np.uint32)))
    d = scene.compute_distance(o.core.Tensor(r.landmarks.positions.astype(np.float32))).numpy()
    assert np.median(d) < 0.01
