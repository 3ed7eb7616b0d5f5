"""Starts for a fleet of any size, and seeded perturbations of given starts.

A mission may give ``agents: {count, layout, standoff, altitude, names}`` instead of a list
(:class:`covplan.mission.AgentLayout`); the positions depend on the structure, so they are
made here, from the landmarks, when a plan starts:

- ``ring``: the agents on stacked horizontal rings round the structure. Each agent marches
  in from far outside along its azimuth, at its ring's altitude, and stops where the
  landmarks come within ``standoff`` (so the ring follows the structure's outline, a U's
  courtyard included when its open side faces the ray). One ring at mid-altitude first; more
  rings, spread over the altitude range, while the agents would be closer than rho.
- ``shell``: the agents spread over the offset surface (every landmark moved ``standoff``
  along its outward normal, where that point is still ``standoff`` from the whole structure)
  by farthest-point sampling from a seeded first point.

Every start looks at its nearest landmark, lies inside ``planner.bounds`` and the altitude
range, at least rho from every other start and farther than rho from the structure and the
obstacles; a fleet that does not fit is an InputError naming the key to change. Both are
seeded: the ring's phases and the shell's first point come from ``seed``.

Numpy in, numpy out; no file or CLI imports.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from covplan.errors import InputError
from covplan.io.landmarks import Landmarks
from covplan.mission import Agent, AgentLayout, Mission

MARCH_STEPS = 40  # samples per stand-off along a ring agent's ray: positions within 2.5%
SHELL_MARGIN = 0.95  # an offset point must stay this share of the stand-off from every landmark
SHELL_CANDIDATES = 20000  # the offset surface is thinned to this many points (seeded)
PERTURB_RADIUS = 0.5  # share of an agent's D: how far a perturbed start may move
PERTURB_TURN = 0.5  # rad: about how far a perturbed view direction may turn
PERTURB_TRIES = 200


def altitude_range(mission: Mission, layout: AgentLayout, landmarks: Landmarks) -> tuple[float, float]:
    """(min, max) m: the layout's altitude, else the structure's z range; within the bounds."""
    z = landmarks.positions[:, 2]
    lo, hi = layout.altitude if layout.altitude is not None else (float(z.min()), float(z.max()))
    b = mission.planner.bounds
    if b is not None:
        lo, hi = min(max(lo, b.min[2]), b.max[2]), max(min(hi, b.max[2]), b.min[2])
    return lo, hi


def generate_agents(mission: Mission, layout: AgentLayout, landmarks: Landmarks, seed: int
                    ) -> tuple[Agent, ...]:
    """The starts of ``layout`` for ``mission`` round ``landmarks`` (see the module docstring)."""
    LP = landmarks.positions
    rho = mission.collision.rho
    standoff = mission.footprint.D if layout.standoff is None else layout.standoff
    if standoff <= rho:
        raise InputError(f"{mission.source}: agents.standoff: expected a stand-off above "
                         f"collision.rho ({rho:g} m), got {standoff:g}")
    tree = cKDTree(LP)
    zr = altitude_range(mission, layout, landmarks)
    rng = np.random.default_rng(seed)
    if layout.layout == "ring":
        P = _ring(mission, layout.count, LP, tree, standoff, zr, rng)
    else:
        P = _shell(mission, layout.count, landmarks, tree, standoff, zr, rng)
    _, near = tree.query(P)
    U = LP[near] - P
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    return tuple(Agent(name, tuple(float(x) for x in p), tuple(float(x) for x in u),  # type: ignore[arg-type]
                       mission.footprint, mission.camera)
                 for name, p, u in zip(layout.agent_names(), P, U, strict=True))


def resolve_agents(mission: Mission, landmarks: Landmarks, seed: int | None = None) -> Mission:
    """``mission`` with its layout's starts generated (seed: default planner.seed); a mission
    that lists its agents is returned as it is."""
    if mission.layout is None:
        return mission
    s = mission.planner.seed if seed is None else seed
    return dataclasses.replace(mission, agents=generate_agents(mission, mission.layout, landmarks, s))


def _problem(mission: Mission, P: np.ndarray, zr: tuple[float, float]) -> str | None:
    """Why the starts P (N, 3) are not valid, or None."""
    rho = mission.collision.rho
    b = mission.planner.bounds
    if b is not None and not _inside(P, b.min, b.max, 1e-9).all():
        return "planner.bounds: a start falls outside the keep-in box"
    if len(P) > 1:
        d, _ = cKDTree(P).query(P, k=2)
        if d[:, 1].min() < rho:
            return (f"agents.count: {len(P)} starts come {d[:, 1].min():.3g} m apart, closer than "
                    f"collision.rho ({rho:g} m)")
    if len(mission.obstacles) and rho > 0:
        d, _ = cKDTree(mission.obstacles).query(P)
        if d.min() <= rho:
            return f"obstacles: a start comes {d.min():.3g} m from an obstacle, within rho"
    return None


def _inside(P: np.ndarray, lo: tuple[float, ...], hi: tuple[float, ...], tol: float) -> np.ndarray:
    """(N,) bool: the rows of P (N, 3) inside the box [lo - tol, hi + tol]."""
    low, high = np.asarray(lo) - tol, np.asarray(hi) + tol
    return (low <= P).all(axis=1) & (high >= P).all(axis=1)


def _ring(mission: Mission, n: int, LP: np.ndarray, tree: cKDTree, standoff: float,
          zr: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    rho = mission.collision.rho
    c = LP[:, :2].mean(axis=0)
    far = float(np.linalg.norm(LP[:, :2] - c, axis=1).max()) + standoff + max(rho, 1e-3)
    step = standoff / MARCH_STEPS
    radii = np.arange(far, -step / 2, -step)  # from outside inwards
    levels_max = 1 if zr[1] - zr[0] < max(rho, 1e-9) else int((zr[1] - zr[0]) // max(rho, 1e-9)) + 1
    why = None
    for levels in range(1, min(levels_max, n) + 1):
        zs = [0.5 * (zr[0] + zr[1])] if levels == 1 else list(np.linspace(zr[0], zr[1], levels))
        theta, z = [], []
        for lvl, size in enumerate(len(a) for a in np.array_split(np.arange(n), levels)):
            phase = rng.uniform(0.0, 2 * np.pi / size)
            theta += list(phase + 2 * np.pi * np.arange(size) / size)
            z += [zs[lvl]] * size
        th, zz = np.array(theta), np.array(z)
        dirs = np.column_stack([np.cos(th), np.sin(th)])
        pts = np.empty((n, len(radii), 3))
        pts[..., :2] = c + radii[None, :, None] * dirs[:, None, :]
        pts[..., 2] = zz[:, None]
        d = tree.query(pts.reshape(-1, 3))[0].reshape(n, len(radii))
        inside = d < standoff
        first = np.where(inside.any(axis=1), inside.argmax(axis=1), len(radii))
        P = pts[np.arange(n), np.maximum(first - 1, 0)]
        why = _problem(mission, P, zr)
        if why is None:
            return P
    raise InputError(f"{mission.source}: {n} agents do not fit a ring layout at stand-off "
                     f"{standoff:g} m in altitude [{zr[0]:g}, {zr[1]:g}] m ({why}); expected fewer "
                     "agents, a wider agents.altitude, a larger agents.standoff or layout: shell")


def _shell(mission: Mission, n: int, lm: Landmarks, tree: cKDTree, standoff: float,
           zr: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    rho = mission.collision.rho
    C = lm.positions + standoff * lm.normals
    keep = tree.query(C)[0] >= max(SHELL_MARGIN * standoff, rho * (1 + 1e-9) + 1e-9)
    keep &= (C[:, 2] >= zr[0] - 1e-9) & (C[:, 2] <= zr[1] + 1e-9)
    b = mission.planner.bounds
    if b is not None:
        keep &= _inside(C, b.min, b.max, 0.0)
    C = C[keep]
    if len(C) == 0:
        raise InputError(f"{mission.source}: agents: no point of the shell at stand-off "
                         f"{standoff:g} m lies in altitude [{zr[0]:g}, {zr[1]:g}] m inside the "
                         "bounds; expected a wider agents.altitude or another agents.standoff")
    if len(C) > SHELL_CANDIDATES:
        C = C[np.sort(rng.choice(len(C), SHELL_CANDIDATES, replace=False))]
    pick = [int(rng.integers(len(C)))]
    mind = np.linalg.norm(C - C[pick[0]], axis=1)
    for _ in range(n - 1):
        k = int(np.argmax(mind))
        pick.append(k)
        mind = np.minimum(mind, np.linalg.norm(C - C[k], axis=1))
    P = C[pick]
    why = _problem(mission, P, zr)
    if why is not None:
        raise InputError(f"{mission.source}: {n} agents do not fit a shell layout at stand-off "
                         f"{standoff:g} m ({why}); expected fewer agents or a larger "
                         "agents.standoff")
    return P


def perturb_agents(mission: Mission, landmarks: Landmarks, seed: int, run: int) -> Mission:
    """The mission with seeded perturbations of its starts for run ``run`` (0: as given).

    Each start moves up to PERTURB_RADIUS x its D and its view turns by about PERTURB_TURN
    rad; a draw is kept only inside the bounds, farther than rho from the landmarks and the
    obstacles and at least rho (1 cm at rho = 0) from the starts placed before it, else the
    start stays where it was."""
    mission = resolve_agents(mission, landmarks, seed)
    if run == 0:
        return mission
    rng = np.random.default_rng([seed, run])
    rho = mission.collision.rho
    static = [landmarks.positions, mission.obstacles.reshape(-1, 3)]
    tree = cKDTree(np.vstack(static))
    b = mission.planner.bounds
    placed: list[np.ndarray] = []
    out = []
    for k, a in enumerate(mission.agents):
        p0, u0 = np.array(a.position), np.array(a.direction)
        p, u = p0, u0
        others = [np.array(o.position) for o in mission.agents[k + 1:]]
        for _ in range(PERTURB_TRIES):
            v = rng.normal(size=3)
            q = p0 + PERTURB_RADIUS * a.footprint.D * rng.uniform() ** (1 / 3) * v / np.linalg.norm(v)
            if b is not None:
                q = np.clip(q, b.min, b.max)
            sep = max(rho, 0.01)
            if tree.query(q)[0] <= rho or any(np.linalg.norm(q - o) < sep for o in placed + others):
                continue
            w = u0 + PERTURB_TURN * rng.normal(size=3)
            if np.linalg.norm(w) < 1e-6:
                continue
            p, u = q, w / np.linalg.norm(w)
            break
        placed.append(p)
        out.append(dataclasses.replace(a, position=tuple(float(x) for x in p),
                                       direction=tuple(float(x) for x in u)))
    return dataclasses.replace(mission, agents=tuple(out))
