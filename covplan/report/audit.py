"""The coverage audit: numbers a person can check before flight (numpy; rays via open3d).

- visibility: a landmark is *seen* from a pose if it lies within the camera's field of view
  (angle between the view direction and the line of sight <= fov/2), within the distance
  band [min, max], its surface faces the camera (outward normal towards it), and the line of
  sight is free of the structure (first hit of the ray no nearer than the landmark, less a
  tolerance);
- per agent: landmarks held, stand-off distance to them against D, angle between the view
  direction and their inward normals;
- safety: closest approach between agents and to the structure along a set of tracks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from covplan.io import _o3d
from covplan.io.surface import Surface


@dataclass(frozen=True)
class Camera:
    """fov_deg: full field of view, degrees. range_min, range_max: m."""

    fov_deg: float
    range_min: float
    range_max: float


def seen_mask(p: np.ndarray, u: np.ndarray, LP: np.ndarray, LN: np.ndarray, cam: Camera,
              surface: Surface | None, tol: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(M,) bool: landmarks (LP, outward normals LN) seen from pose (p, u), and the reasons
    (in_fov, in_range, facing, unoccluded) as (M,) bool arrays."""
    d = LP - p
    dist = np.linalg.norm(d, axis=1)
    safe = np.maximum(dist, 1e-12)
    los = d / safe[:, None]
    in_fov = los @ u >= np.cos(np.radians(cam.fov_deg) / 2)
    in_range = (dist >= cam.range_min) & (dist <= cam.range_max)
    facing = np.einsum("ij,ij->i", LN, -los) > 0
    unocc = np.ones(len(LP), dtype=bool)
    cand = in_fov & in_range & facing
    if surface is not None and cand.any() and len(surface.triangles):
        idx = np.flatnonzero(cand)
        hit = _o3d.first_hits(surface.vertices, surface.triangles,
                              np.repeat(p[None], len(idx), axis=0), los[idx])
        unocc[idx] = hit >= dist[idx] - tol
    seen = cand & unocc
    return seen, {"in_fov": in_fov, "in_range": in_range, "facing": facing, "unoccluded": unocc}


def angles_to_inward(u: np.ndarray, LN: np.ndarray) -> np.ndarray:
    """Degrees between a view direction u and each landmark's inward normal -n."""
    return np.degrees(np.arccos(np.clip(-(LN @ u), -1.0, 1.0)))


def closest_approach(tracks: dict[str, tuple[np.ndarray, np.ndarray]], LP: np.ndarray
                     ) -> dict:
    """Tracks {agent: (t (T,), positions (T, 3))} sampled on one clock: the closest pair and
    the closest approach to the landmarks (the structure's surface points), which agent and
    when."""
    names = list(tracks)
    best: dict = {"between_agents": None, "pair": None, "t": None}
    dmin = np.inf
    for a in range(len(names)):
        ta, pa = tracks[names[a]]
        for b in range(a + 1, len(names)):
            tb, pb = tracks[names[b]]
            lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
            if hi < lo:
                continue
            # each track may tick on its own clock: compare on a common grid
            step = max(1e-3, min(np.median(np.diff(ta)) if len(ta) > 1 else 1.0,
                                 np.median(np.diff(tb)) if len(tb) > 1 else 1.0))
            grid = np.arange(lo, hi + step / 2, step)
            qa = np.column_stack([np.interp(grid, ta, pa[:, c]) for c in range(3)])
            qb = np.column_stack([np.interp(grid, tb, pb[:, c]) for c in range(3)])
            d = np.linalg.norm(qa - qb, axis=1)
            k = int(np.argmin(d))
            if d[k] < dmin:
                dmin = float(d[k])
                best = {"between_agents": dmin, "pair": [names[a], names[b]],
                        "t": float(grid[k])}
    tree = cKDTree(LP)
    best.update({"to_structure": np.inf, "structure_agent": None, "structure_t": None})
    for name, (t, p) in tracks.items():
        d = tree.query(p)[0]
        k = int(np.argmin(d))
        if d[k] < best["to_structure"]:
            best.update({"to_structure": float(d[k]), "structure_agent": name,
                         "structure_t": float(t[k])})
    return best


def camera_directions(U: np.ndarray, pmin: float, pmax: float) -> np.ndarray:
    """(R, 3) the directions the camera can take: the heading of each U (R, 3) and its pitch
    clamped to [pmin, pmax] rad (a fixed camera: pmin = pmax)."""
    h = np.hypot(U[:, 0], U[:, 1])
    yaw = np.where(h > 1e-12, np.arctan2(U[:, 1], U[:, 0]), 0.0)
    pitch = np.clip(np.arctan2(U[:, 2], h), pmin, pmax)
    out = directions_from_yaw_pitch(yaw, pitch)
    free = (np.arctan2(U[:, 2], h) >= pmin) & (np.arctan2(U[:, 2], h) <= pmax)
    out[free] = U[free] / np.linalg.norm(U[free], axis=1, keepdims=True)
    return out


def directions_from_yaw_pitch(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    cp = np.cos(pitch)
    return np.column_stack([cp * np.cos(yaw), cp * np.sin(yaw), np.sin(pitch)])
