"""extract on real files: non-convex structures from meshes and raw noisy clouds, formats."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cp_helpers import angles_deg, crease_distance, true_normals
from cp_helpers import make_examples as mx

from covplan.errors import InputError
from covplan.extract.extract import extract, read_structure
from covplan.io import _o3d
from covplan.mission import Crop, ExtractOptions

SHAPES = {"L": lambda: mx.prism(mx.l_shape(), 0, 9), "U": lambda: mx.prism(mx.u_shape(), 0, 10)}


def _check_outward(v, f, lm, voxel, sign_share=0.995, within=0.99):
    tn = true_normals(v, f, lm.positions)
    sign_ok = np.einsum("ij,ij->i", lm.normals, tn) > 0
    off = crease_distance(v, f, lm.positions) > 3 * voxel  # normals at creases are blends
    ang = angles_deg(lm.normals, tn)
    assert sign_ok.mean() >= sign_share, f"only {sign_ok.mean():.4f} outward"
    assert (ang[off] < 30).mean() >= within, f"only {(ang[off] < 30).mean():.4f} within 30 deg"
    np.testing.assert_allclose(np.linalg.norm(lm.normals, axis=1), 1.0, atol=1e-9)


@pytest.mark.parametrize("shape", ["L", "U"])
@pytest.mark.parametrize("variant", ["outward", "inward", "soup"])
def test_mesh_gives_outward_normals(tmp_path, shape, variant):
    v, f = SHAPES[shape]()
    vv, ff = v, f
    if variant == "inward":
        ff = f[:, ::-1]
    elif variant == "soup":  # unshared vertices, as in an STL
        vv, ff = v[f].reshape(-1, 3), np.arange(3 * len(f)).reshape(-1, 3)
    path = tmp_path / "m.ply"
    mx.write_ply_mesh(path, vv, ff)
    r = extract(path, ExtractOptions(voxel=0.4, k=10))
    assert r.kind == "mesh"
    _check_outward(v, f, r.landmarks, 0.4, sign_share=0.999, within=0.999)


@pytest.mark.parametrize("shape", ["L", "U"])
def test_raw_noisy_cloud_gives_outward_normals(tmp_path, shape):
    v, f = SHAPES[shape]()
    path = tmp_path / "scan.ply"
    mx.write_ply_cloud(path, mx.scan(v, f, 100_000, 0.02, seed=3), "test scan")
    r = extract(path, ExtractOptions(voxel=0.3, k=12))
    assert r.kind == "cloud"
    assert r.orientation.ambiguous == r.orientation.by_rays + r.orientation.by_neighbours
    _check_outward(v, f, r.landmarks, 0.3)


def test_stl_obj_and_text_cloud_formats(tmp_path):
    v, f = mx.tower()
    mx.write_stl(tmp_path / "t.stl", v, f)
    mx.write_obj(tmp_path / "t.obj", v, f)
    pts = mx.scan(v, f, 30_000, 0.01, seed=1)
    np.savetxt(tmp_path / "t.xyz", pts, fmt="%.5f")
    o3d = _o3d.o3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    o3d.io.write_point_cloud(str(tmp_path / "t.pcd"), pc)
    for name in ("t.stl", "t.obj"):
        r = extract(tmp_path / name, ExtractOptions(voxel=0.5))
        assert r.kind == "mesh"
        _check_outward(v, f, r.landmarks, 0.5, sign_share=0.999, within=0.999)
    for name in ("t.xyz", "t.pcd"):
        r = extract(tmp_path / name, ExtractOptions(voxel=0.5, k=10))
        assert r.kind == "cloud"
        _check_outward(v, f, r.landmarks, 0.5)


def test_watertightness():
    from covplan.extract.extract import is_watertight

    v, f = mx.tower()
    assert is_watertight(v, f)
    assert is_watertight(v[f].reshape(-1, 3), np.arange(3 * len(f)).reshape(-1, 3))  # a soup
    assert not is_watertight(v, f[1:])


def test_mesh_vs_cloud_told_by_content(tmp_path):
    """A PLY with faces is a mesh; the same vertices without faces are a cloud."""
    v, f = mx.tower()
    mx.write_ply_mesh(tmp_path / "a.ply", v, f)
    mx.write_ply_cloud(tmp_path / "b.ply", mx.scan(v, f, 5000, 0.0, seed=0), "x")
    assert read_structure(tmp_path / "a.ply").kind == "mesh"
    assert read_structure(tmp_path / "b.ply").kind == "cloud"
    mx.write_obj(tmp_path / "c.obj", v, np.zeros((0, 3), dtype=int))
    assert read_structure(tmp_path / "c.obj").kind == "cloud"


def test_crop_and_guard():
    path = Path(mx.HERE) / "cylinder.ply"
    r = extract(path, ExtractOptions(voxel=0.03, crop=Crop(z_min=0.5, z_max=1.1)))
    z = r.landmarks.positions[:, 2]
    assert z.min() >= 0.5 and z.max() <= 1.1
    with pytest.raises(InputError, match="max_landmarks"):
        extract(path, ExtractOptions(voxel=0.03, max_landmarks=10))


def test_extract_is_deterministic():
    path = Path(mx.HERE) / "u_scan.ply"
    a = extract(path, ExtractOptions(voxel=0.5, k=10)).landmarks
    b = extract(path, ExtractOptions(voxel=0.5, k=10)).landmarks
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.normals, b.normals)


def test_millimetre_warning(tmp_path):
    v, f = mx.tower()
    mx.write_ply_mesh(tmp_path / "mm.ply", v * 1000, f)
    r = extract(tmp_path / "mm.ply", ExtractOptions(voxel=500))
    assert any("millimetres" in w for w in r.warnings)


def test_open_mesh_falls_back_to_the_exterior_tests(tmp_path):
    """A U building meshed without its floor and with holes in its walls, as a scan gives
    it: ray parity presumes a closed surface (here it got 94 % of the signs right); the
    cloud path's orientation, closed by the ground, settles every landmark."""
    v, f = mx.prism(mx.u_shape(), 0, 10, levels=4)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    keep = fn[:, 2] > -1e-9  # no floor
    keep[np.flatnonzero(np.abs(fn[:, 2]) < 1e-9)[::3]] = False  # a third of the wall faces
    open_f = f[keep]
    path = tmp_path / "open.ply"
    mx.write_ply_mesh(path, v, open_f)
    r = extract(path, ExtractOptions(voxel=0.4, k=10))
    assert r.orientation.total == len(r.landmarks)  # landmarks oriented, not faces by parity
    tn = true_normals(v, open_f, r.landmarks.positions)
    assert (np.einsum("ij,ij->i", r.landmarks.normals, tn) > 0).mean() >= 0.995
