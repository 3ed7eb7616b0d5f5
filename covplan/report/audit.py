"""The coverage audit: numbers a person can check before flight (numpy; rays via open3d).

- visibility: a landmark is *seen* from a pose if it lies within the camera's field of view
  (angle between the view direction and the line of sight <= fov/2), within the distance
  band [min, max], its surface faces the camera at an incidence (angle between the line of
  sight back to the camera and the outward normal) of at most max_incidence_deg (90: facing
  it is enough), and the line of sight is free of the structure (first hit of the ray no
  nearer than the landmark, less a tolerance). The camera footprint
  (covplan.plan.model, ``footprint.model: camera``) is built on these very thresholds;
- why not: each unseen landmark's first failing test, in the order out of view, too near,
  too far, facing away (or at too steep an incidence), occluded (``unseen_reasons``);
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
from covplan.mission import Camera as MissionCamera
from covplan.plan.model import camera_axes


@dataclass(frozen=True)
class Camera:
    """fov_deg: full field of view, degrees (the width of a rectangular one). range_min,
    range_max: m. max_incidence_deg: the largest incidence angle, degrees (90: the surface
    only has to face the camera). fov_v_deg: None (a cone) or the height of a rectangular
    field of view, degrees, on the axes of covplan.plan.model.camera_axes."""

    fov_deg: float
    range_min: float
    range_max: float
    max_incidence_deg: float = 90.0
    fov_v_deg: float | None = None  # a rectangle fov_deg wide and this high (a level camera)


def audit_camera(cam: MissionCamera | None, D: float) -> Camera:
    """The audit's camera of a mission camera (None: the defaults) for footprint D: its
    field of view, its band (``Camera.band``: range or [0.5 D, 1.5 D], the far end lowered
    by a required ground sampling distance) and its largest incidence."""
    mc = cam if cam is not None else MissionCamera()
    return Camera(mc.fov_deg, *mc.band(D), mc.max_incidence_deg, mc.fov_v_deg)


REASONS = ("out_of_view", "too_near", "too_far", "facing_away", "occluded")


def unseen_reasons(seen: np.ndarray, why: dict[str, np.ndarray],
                   among: np.ndarray | None = None) -> dict[str, int]:
    """How many landmarks (of ``among``, default all; (M,) bool) are unseen and why: each
    counted once, under its first failing test in the order of REASONS."""
    sel = np.ones(len(seen), dtype=bool) if among is None else among
    left = sel & ~seen
    out = {}
    for key, ok in (("out_of_view", why["in_fov"]), ("too_near", ~why["too_near"]),
                    ("too_far", ~why["too_far"]), ("facing_away", why["facing"]),
                    ("occluded", why["unoccluded"])):
        hit = left & ~ok
        out[key] = int(hit.sum())
        left &= ok
    return out


def seen_mask(p: np.ndarray, u: np.ndarray, LP: np.ndarray, LN: np.ndarray, cam: Camera,
              surface: Surface | None, tol: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(M,) bool: landmarks (LP, outward normals LN) seen from pose (p, u), and the reasons
    (in_fov, in_range, too_near, too_far, facing (within the largest incidence),
    unoccluded) as (M,) bool arrays."""
    d = LP - p
    dist = np.linalg.norm(d, axis=1)
    safe = np.maximum(dist, 1e-12)
    los = d / safe[:, None]
    if cam.fov_v_deg is None:
        in_fov = los @ u >= np.cos(np.radians(cam.fov_deg) / 2)
    else:  # |x| <= z tan(h/2) and |y| <= z tan(v/2) in the camera's axes
        er, eu, _ = camera_axes(u)
        z = los @ u
        ah, av = np.radians(cam.fov_deg) / 2, np.radians(cam.fov_v_deg) / 2
        in_fov = ((z * np.sin(ah) - np.abs(los @ er) * np.cos(ah) >= 0)
                  & (z * np.sin(av) - np.abs(los @ eu) * np.cos(av) >= 0))
    too_near = dist < cam.range_min
    too_far = dist > cam.range_max
    in_range = ~too_near & ~too_far
    cos_inc = np.einsum("ij,ij->i", LN, -los)
    if cam.max_incidence_deg >= 90.0:
        facing = cos_inc > 0
    else:
        facing = cos_inc >= np.cos(np.radians(cam.max_incidence_deg))
    unocc = np.ones(len(LP), dtype=bool)
    cand = in_fov & in_range & facing
    if surface is not None and cand.any() and len(surface.triangles):
        idx = np.flatnonzero(cand)
        hit = _o3d.first_hits(surface.vertices, surface.triangles,
                              np.repeat(p[None], len(idx), axis=0), los[idx])
        unocc[idx] = hit >= dist[idx] - tol
    seen = cand & unocc
    return seen, {"in_fov": in_fov, "in_range": in_range, "too_near": too_near,
                  "too_far": too_far, "facing": facing, "unoccluded": unocc}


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
