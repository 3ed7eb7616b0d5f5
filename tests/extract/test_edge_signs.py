"""Normal signs next to edges: the edge-aware refit keeps its refined direction, but its sign
is the one the exterior test gives (issue 26). Ground truth: the example meshes the scans were
sampled from; a landmark points inward when a probe one voxel along +n is inside the solid
and one voxel along -n is not."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cp_helpers import ROOT
from cp_helpers import make_examples as mx

from covplan.extract import geometry as g
from covplan.extract.extract import extract, local_structure
from covplan.io import _o3d
from covplan.mission import ExtractOptions

VOXEL = 0.4


def _inward(verts: np.ndarray, tris: np.ndarray, pos: np.ndarray, nrm: np.ndarray,
            eps: float) -> np.ndarray:
    """(M,) bool: wall and roof landmarks (not undersides) whose normal points into the solid."""
    occ = _o3d.mesh_occupancy(verts, tris, np.concatenate([pos + eps * nrm, pos - eps * nrm]))
    m = len(pos)
    into = (occ[:m] > 0.5) & (occ[m:] < 0.5)
    return into & (nrm[:, 2] > -0.5)


def _noisy_cloud(tmp_path: Path, name: str, noise: float, seed: int) -> Path:
    v, f = mx.SURVEY[name]()
    n = int(round(mx.surface_area(v, f, floor=False) * mx.SURVEY_DENSITY))
    path = tmp_path / f"{name}_noisy.ply"
    mx.write_ply_cloud(path, mx.scan(v, f, n, noise, seed), f"{name}, {noise} m noise")
    return path


# the bundled scans (5 mm noise), and a courtyard with 5 cm of noise (seed 3), where the
# refit's signs went inward on 15 wall landmarks next to the inner roof edge before the fix
CASES = [("l_block", None), ("courtyard", None), ("pier", None), ("turbine", None),
         ("courtyard", 0.05)]


@pytest.mark.parametrize("name,noise", CASES)
def test_no_inward_wall_or_roof_landmark_on_noisy_scans(tmp_path, name, noise):
    src = ROOT / "examples" / f"{name}_scan.laz" if noise is None else \
        _noisy_cloud(tmp_path, name, noise, seed=3)
    res = extract(src, ExtractOptions(voxel=VOXEL, k=12))
    assert res.edge_refits > 0  # the case at issue: refit normals are there
    v, f = mx.SURVEY[name]()
    bad = _inward(v, f, res.landmarks.positions + res.offset, res.landmarks.normals, VOXEL)
    assert not bad.any(), (f"{int(bad.sum())} of {len(bad)} landmarks point inward, e.g. at "
                           f"{(res.landmarks.positions + res.offset)[bad][:3].round(2).tolist()}")


def test_refit_sign_follows_the_exterior_test_not_ray_escape(tmp_path):
    """The noisy courtyard's refit normals oriented without the edge evidence (ray escape
    decides) go inward; with it none does: the test above could fail."""
    src = _noisy_cloud(tmp_path, "courtyard", 0.05, seed=3)
    raw, off, _ = local_structure(src, ExtractOptions(voxel=VOXEL, k=12))
    cen, _ = g.voxel_centroids(raw.points, VOXEL)
    nrm, refit, pca = g.edge_aware_normals_with_pca(cen, 12)
    grid = g.build_grid(raw.points, g.orientation_cell(raw.points, VOXEL))
    v, f = mx.SURVEY["courtyard"]()
    plain, _ = g.orient_outward(cen, nrm.copy(), grid)
    fixed, stats = g.orient_outward(cen, nrm.copy(), grid, edge=refit, hint=pca)
    assert _inward(v, f, cen + off, plain, VOXEL).sum() > 0
    assert _inward(v, f, cen + off, fixed, VOXEL).sum() == 0
    # the direction is the refit's: only signs differ
    assert np.allclose(np.abs(np.einsum("ij,ij->i", fixed, nrm / np.linalg.norm(
        nrm, axis=1, keepdims=True))), 1.0)
    assert stats.by_rays + stats.by_neighbours + stats.undecided == stats.ambiguous
