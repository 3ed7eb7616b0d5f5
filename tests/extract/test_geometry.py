"""Unit tests of the pure geometry: voxel centroids, PCA normals, outward orientation."""

from __future__ import annotations

import numpy as np
from cp_helpers import make_examples as mx
from hypothesis import given, settings
from hypothesis import strategies as st

from covplan.extract import geometry as g


def test_voxel_centroid_is_mean_of_points_in_voxel():
    pts = np.array([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [1.5, 0.2, 0.2], [1.7, 0.4, 0.2]])
    cen, _ = g.voxel_centroids(pts, 1.0)
    np.testing.assert_allclose(cen, [[0.2, 0.2, 0.2], [1.6, 0.3, 0.2]])


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.05, 2.0))
def test_voxel_centroids_partition_points(seed, voxel):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-3, 3, size=(500, 3))
    cen, vals = g.voxel_centroids(pts, voxel, np.ones((500, 1)))
    keys = g.voxel_keys(pts, voxel)
    assert len(cen) == len(np.unique(keys))
    np.testing.assert_allclose(vals, 1.0)
    # the weighted mean of centroids is the mean of all points
    counts = np.unique(keys, return_counts=True)[1]
    np.testing.assert_allclose((cen * counts[:, None]).sum(0) / counts.sum(), pts.mean(0))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_pca_normal_of_a_plane(seed):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    a = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    uv = rng.uniform(-1, 1, size=(400, 2))
    pts = uv[:, :1] * a + uv[:, 1:] * b + rng.normal(size=3)
    normals, variation = g.pca_normals(pts, 10)
    np.testing.assert_allclose(np.abs(normals @ n), 1.0, atol=1e-6)
    assert variation.max() < 1e-9


def _cylinder_cloud(seed=0, caps=True):
    v, f = mx.prism(mx.circle(1.0), 0.0, 2.0, levels=4)
    if not caps:
        keep = np.abs(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2]) < 1e-9
        f = f[keep]
    pts = mx.scan(v, f, 60_000, 0.005, seed=seed)
    return pts


def _radial(p):
    r = p.copy()
    r[:, 2] = 0
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def _lateral(p):
    return (p[:, 2] > 0.15) & (p[:, 2] < 1.85)


def test_orientation_of_a_cylinder_seen_from_inside_and_outside():
    pts = _cylinder_cloud()
    cen, _ = g.voxel_centroids(pts, 0.05)
    side = _lateral(cen)
    grid = g.build_grid(pts, g.orientation_cell(pts, 0.05))
    truth = _radial(cen[side])
    for start in (truth, -truth):  # every normal initially inward, then every one outward
        normals = np.zeros_like(cen)
        normals[side] = start
        normals[~side] = [0, 0, 1]
        out, stats = g.orient_outward(cen, normals, grid)
        assert (np.einsum("ij,ij->i", out[side], truth) > 0.99).all()
        assert stats.undecided == 0


def test_orientation_of_an_open_tube_uses_ray_escape():
    """A tube with no caps: the exterior leaks into the tube, rays still tell."""
    pts = _cylinder_cloud(caps=False)
    cen, _ = g.voxel_centroids(pts, 0.05)
    normals, _ = g.pca_normals(cen, 12)
    grid = g.build_grid(pts, g.orientation_cell(pts, 0.05))
    out, stats = g.orient_outward(cen, normals, grid)
    side = _lateral(cen)
    ok = np.einsum("ij,ij->i", out[side], _radial(cen[side])) > 0
    assert ok.mean() > 0.99
    assert stats.ambiguous > 0 and stats.by_rays > 0


def test_propagation_follows_decided_neighbours():
    x = np.linspace(0, 1, 50)
    pts = np.column_stack([x, np.zeros(50), np.zeros(50)])
    normals = np.tile([0.0, 0, 1], (50, 1))
    normals[1::2] *= -1
    decided = np.zeros(50, bool)
    decided[0] = True
    out, dec = g.propagate_signs(pts, normals, decided, k=4)
    assert dec.all()
    assert (out[:, 2] > 0).all()


def test_crop_mask_is_closed_box():
    pts = np.array([[0, 0, 0.5], [0, 0, 1.1], [0, 0, 1.2]])
    m = g.crop_mask(pts, np.array([-np.inf, -np.inf, 0.5]), np.array([np.inf, np.inf, 1.1]))
    assert m.tolist() == [True, True, False]
