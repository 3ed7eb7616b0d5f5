"""``collision:`` and ``obstacles:``: what agents keep rho away from, and the separation checks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from covplan.io.files import kind_of
from covplan.mission.keys import key
from covplan.mission.validate import _V


class Placed(Protocol):
    """What the separation checks read of an agent (covplan.mission.agents.Agent)."""

    name: str
    position: tuple[float, float, float]


MIN_START_SEPARATION = 0.01  # m: closer starts make the collision term infinite


@dataclass(frozen=True)
class Collision:
    """Collision avoidance of eq. (9): rho, m, radius of influence (0 disables it);
    structure: the landmarks are bodies to avoid too."""

    rho: float = key("m, radius of influence of the collision term (9); 0 disables it", 0.5, ge=0)
    structure: bool = key("the landmarks are bodies to keep rho away from too", False)


def parse_collision(v: _V, raw: Any) -> Collision:
    cd = v.mapping(raw, "collision", ("rho", "structure"))
    return Collision(v.number(cd, "rho", "collision", 0.5, lo=0.0),
                     v.boolean(cd, "structure", "collision", False))


def required_separation(rho: float) -> float:
    """m: how far apart any two poses entering a plan must be: max(1 cm, rho)."""
    return max(MIN_START_SEPARATION, rho)


def _check_separation(v: _V, poses: list[tuple[str, Placed]], rho: float, when: str = "start"
                      ) -> None:
    """Every two of ``poses`` ((mission key, agent)) at least max(1 cm, rho) apart."""
    if len(poses) < 2:
        return
    need = required_separation(rho)
    P = np.array([a.position for _, a in poses])
    dist = np.linalg.norm(P[:, None, :] - P[None, :, :], axis=2)
    np.fill_diagonal(dist, np.inf)
    i, j = np.unravel_index(np.argmin(dist), dist.shape)
    if dist[i, j] < need:
        a, b = sorted((int(i), int(j)))
        why = "the collision term would be infinite" if need == MIN_START_SEPARATION else \
            f"max(1 cm, rho={rho:g} m)"
        raise v.fail(f"{poses[b][0]}.position",
                     f"agents '{poses[a][1].name}' and '{poses[b][1].name}' {when} "
                     f"{dist[i, j]:.3g} m apart; expected at least {need:g} m ({why})")


def _check_obstacles(v: _V, poses: list[tuple[str, Placed]], obstacles: np.ndarray, rho: float
                     ) -> None:
    """Every start and join at least max(1 cm, rho) from every obstacle."""
    if len(obstacles) == 0:
        return
    need = required_separation(rho)
    for where, a in poses:
        d = np.linalg.norm(obstacles - np.array(a.position), axis=1)
        k = int(np.argmin(d))
        if d[k] < need:
            raise v.fail(f"{where}.position", f"agent '{a.name}' starts {d[k]:.3g} m from "
                         f"obstacles[{k}]; expected at least {need:g} m (max(1 cm, rho))")


def _parse_obstacles(v: _V, raw: Any) -> np.ndarray:
    if raw is None:
        return np.zeros((0, 3))
    if isinstance(raw, str):
        p = v.path(raw, "obstacles")
        if not p.exists():
            raise v.fail("obstacles", f"no such point file {p}")
        if p.suffix.lower() == ".ply":
            from covplan.io.ply import read_vertices

            cols, _ = read_vertices(p)
            if not {"x", "y", "z"} <= set(cols):
                raise v.fail("obstacles", f"{p} has no x y z properties")
            pts = np.column_stack([cols["x"], cols["y"], cols["z"]])
        else:
            try:
                pts = np.loadtxt(p, ndmin=2, usecols=(0, 1, 2))
            except ValueError as exc:
                raise v.fail("obstacles", f"cannot read points from {p} ({exc})") from None
        if not np.isfinite(pts).all():
            raise v.fail("obstacles", f"{p} has NaN or infinite coordinates")
        return pts.astype(np.float64)
    if not isinstance(raw, list):
        raise v.fail("obstacles", f"expected a list of [x, y, z] or a point file, got {kind_of(raw)}")
    pts = [v.vector(p, f"obstacles[{i}]") for i, p in enumerate(raw)]
    return np.array(pts, dtype=np.float64).reshape(-1, 3)
