"""The structure as a triangle surface, and lines of sight against it (rays via open3d).

Shared by the planner's visibility-aware ownership (``planner.line_of_sight``) and the
report's audit: both ask whether a landmark can be seen from a camera position.

A landmark (p_l, n_l) is *in sight* of a camera at p when its surface faces the camera
(n_l . (p - p_l) > 0) and the segment from p to p_l is free of the structure: the first
triangle the ray from p towards p_l hits is no nearer than |p_l - p| - tol (landmarks are
voxel centroids a little off the surface, hence the tolerance ``tol``, m).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from covplan.io import _o3d
from covplan.io.landmarks import Landmarks
from covplan.io.survey import auto_offset


@dataclass(frozen=True)
class Surface:
    """The structure as triangles for ray casting: vertices (V, 3) m ENU, triangles (F, 3)."""

    vertices: np.ndarray
    triangles: np.ndarray
    source: str  # "mesh" or "reconstructed" (and from how many landmarks)
    spacing: float = 0.0  # m, landmark spacing of a reconstructed surface (0: a mesh)


def landmark_spacing(lm: Landmarks) -> float:
    """Median distance from a landmark to its nearest neighbour, m."""
    if len(lm) < 2:
        return 0.0
    d, _ = cKDTree(lm.positions).query(lm.positions, k=2)
    return float(np.median(d[:, 1]))


def sight_tolerance(lm: Landmarks) -> float:
    """m: how far short of a landmark a ray may hit the surface and still count as free."""
    return max(0.05, 2.0 * landmark_spacing(lm))


def structure_surface(structure: Path | None, lm: Landmarks,
                      offset: tuple[float, float, float] | None = None,
                      scale: float = 1.0) -> Surface:
    """The structure's own triangles if ``structure`` is a mesh file, else a surface
    reconstructed through the landmarks (ball pivoting at multiples of their spacing).

    A mesh is put in the landmarks' local frame as extract does: its coordinates times
    ``scale`` (m per unit: ``structure.units``), less ``offset`` (m), or the automatic offset
    of its vertices when None (covplan.io.survey.auto_offset)."""
    if structure is not None and Path(structure).exists():
        from covplan.io.files import LIMITS, check_input_file

        check_input_file(Path(structure), "structure file", LIMITS.structure)
        v, f = _o3d.read_mesh(str(structure))
        v = v * scale if scale != 1.0 else v
        if len(v) and len(f):
            off = np.asarray(offset, dtype=np.float64) if offset is not None else auto_offset(v)
            return Surface(v - off, f, "mesh")
    spacing = landmark_spacing(lm)
    v, f = _o3d.reconstruct_surface(lm.positions, lm.normals, spacing)
    return Surface(v, f, "reconstructed", spacing)


class Sight:
    """Lines of sight to a fixed landmark set against one surface (the ray scene is built
    once). LP (M, 3) m, LN (M, 3) outward unit normals, tol m."""

    def __init__(self, surface: Surface, LP: np.ndarray, LN: np.ndarray, tol: float) -> None:
        self.surface = surface
        self.LP = np.asarray(LP, dtype=np.float64)
        self.LN = np.asarray(LN, dtype=np.float64)
        self.tol = float(tol)
        self._scene: Any = (_o3d.ray_scene(surface.vertices, surface.triangles)
                            if len(surface.triangles) else None)

    def in_sight(self, p: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """(K,) bool: landmarks idx (default all) in sight of a camera at p (3,)."""
        LP = self.LP if idx is None else self.LP[idx]
        LN = self.LN if idx is None else self.LN[idx]
        d = LP - p
        dist = np.linalg.norm(d, axis=1)
        facing = np.einsum("ij,ij->i", LN, -d) > 0
        free = np.ones(len(LP), dtype=bool)
        cand = np.flatnonzero(facing & (dist > 0))
        if self._scene is not None and len(cand):
            dirs = d[cand] / dist[cand, None]
            hit = _o3d.cast(self._scene, np.repeat(p[None], len(cand), axis=0), dirs)
            free[cand] = hit >= dist[cand] - self.tol
        return facing & free
