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


def _dihedral(angle_deg: float, rot: np.ndarray, spacing: float = 0.1) -> tuple[np.ndarray, ...]:
    """Grid points on two half-planes meeting at an edge (the x axis) at ``angle_deg``
    (interior angle), rotated by ``rot``; returns points and each point's face normal."""
    s = np.arange(-1.0, 1.0 + 1e-9, spacing)
    t = np.arange(spacing / 2, 1.0, spacing)  # staggered off the edge itself
    X, T = np.meshgrid(s, t)
    a = np.radians(angle_deg)
    face_a = np.column_stack([X.ravel(), T.ravel(), np.zeros(X.size)])  # the y >= 0 half of z=0
    d = np.array([0.0, np.cos(a), np.sin(a)])  # the other face's in-plane direction
    face_b = np.column_stack([X.ravel(), T.ravel() * d[1], T.ravel() * d[2]])
    n_a = np.array([0.0, 0.0, 1.0])
    n_b = np.cross(d, [1.0, 0.0, 0.0])
    pts = np.vstack([face_a, face_b]) @ rot.T
    nrm = np.vstack([np.tile(n_a, (len(face_a), 1)), np.tile(n_b, (len(face_b), 1))]) @ rot.T
    return pts, nrm


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([60.0, 90.0, 120.0]))
def test_edge_aware_normals_take_their_own_face_at_an_edge(seed, angle):
    """Next to an edge PCA blends the faces; the refit gives each point its face's normal
    (any orientation of the edge, any dihedral angle a building has)."""
    pts, truth = _dihedral(angle, _rotation(seed))
    pca, _ = g.pca_normals(pts, 10)
    edge, refit = g.edge_aware_normals(pts, 10)
    cos_pca = np.abs(np.einsum("ij,ij->i", pca, truth))
    cos_edge = np.abs(np.einsum("ij,ij->i", edge, truth))
    assert (cos_pca < np.cos(np.radians(10))).sum() > 20  # PCA does blend here
    assert (cos_edge > np.cos(np.radians(5))).mean() >= 0.99
    assert refit.any()
    np.testing.assert_allclose(np.linalg.norm(edge, axis=1), 1.0, atol=1e-9)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_edge_aware_normals_leave_a_noisy_plane_to_pca(seed):
    """On one plane (with survey-grade noise) nothing straddles an edge: the refit leaves
    PCA's normals as they are."""
    rng = np.random.default_rng(seed)
    rot = _rotation(seed)
    pts = np.column_stack([rng.uniform(-2, 2, 2000), rng.uniform(-2, 2, 2000),
                           rng.normal(0, 0.002, 2000)]) @ rot.T
    pca, _ = g.pca_normals(pts, 10)
    edge, refit = g.edge_aware_normals(pts, 10)
    assert not refit.any()
    assert np.array_equal(edge, pca)


def test_edge_aware_normals_leave_noise_dominated_clouds_to_pca():
    """Noise comparable to the spacing: every neighbourhood looks rough and none is an edge;
    the threshold follows the cloud's median roughness, so only its tail is refit (the cost
    stays that of PCA: the 1M-point bench cloud is such a cloud)."""
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-1, 1, 5000), rng.uniform(-1, 1, 5000),
                           rng.normal(0, 0.01, 5000)])
    _, refit = g.edge_aware_normals(pts, 10)
    assert refit.mean() < 0.05
