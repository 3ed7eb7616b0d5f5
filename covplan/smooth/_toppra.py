"""The one place covplan imports toppra: time-optimal parameterization of a geometric path.

The path is q(s) = (x, y, z, yaw, pitch) through waypoints with chord-length knots. TOPPRA
(Pham & Pham, 2018) finds the fastest s(t) under:

- the speed NORM, |p'(s)| s' <= v: a first-order constraint on x = s'^2,
  x <= v^2 / |p'(s)|^2 (a per-axis box would let a diagonal reach v sqrt(3));
- the yaw rate, |yaw'(s)| s' <= w, likewise on x;
- the acceleration norm, p'(s) s'' + p''(s) s'^2 in a polyhedron inscribed in the ball of
  radius a (so |acceleration| <= a at the gridpoints).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import toppra
import toppra.algorithm as algo
import toppra.constraint as constraint

from covplan.errors import CovplanError

toppra.setup_logging("ERROR")


class ParameterizationError(CovplanError):
    """TOPPRA found no feasible parameterization (it returned None)."""


def _polyhedron(n_dirs: int = 26) -> tuple[np.ndarray, float]:
    """Facet normals (k, 3) of a polyhedron around the unit ball, and the factor c such that
    {a : n.a <= c} lies inside the unit ball."""
    dirs = []
    for x in (-1, 0, 1):
        for y in (-1, 0, 1):
            for z in (-1, 0, 1):
                if (x, y, z) != (0, 0, 0):
                    dirs.append((x, y, z))
    normals = np.array(dirs, dtype=float)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    # worst case: the polyhedron {n.a <= 1} reaches out to 1/c_min; sample the sphere finely
    rng = np.random.default_rng(0)
    probe = rng.normal(size=(200_000, 3))
    probe /= np.linalg.norm(probe, axis=1, keepdims=True)
    c = float((probe @ normals.T).max(axis=1).min())  # min over directions of best alignment
    return normals, c


_NORMALS, _INSCRIBE = _polyhedron()


class SpeedYawConstraint(constraint.LinearConstraint):
    """x = s'^2 <= min(v^2 / |p'(s)|^2, w^2 / |yaw'(s)|^2) at every gridpoint."""

    def __init__(self, speed: float, yaw_rate: float) -> None:
        super().__init__()
        self.speed = speed
        self.yaw_rate = yaw_rate
        self.dof = 5

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):  # type: ignore[no-untyped-def]
        qs = path(gridpoints, 1)
        dp2 = np.sum(qs[:, :3] ** 2, axis=1)
        dy2 = qs[:, 3] ** 2
        with np.errstate(divide="ignore"):
            x = np.minimum(np.where(dp2 > 1e-18, self.speed**2 / dp2, np.inf),
                           np.where(dy2 > 1e-18, self.yaw_rate**2 / dy2, np.inf))
        x = np.minimum(x, 1e12)
        xbound = np.column_stack([np.zeros(len(gridpoints)), x])
        return None, None, None, None, None, None, xbound


class AccelNormConstraint(constraint.LinearConstraint):
    """p'(s) u + p''(s) x = acceleration, inside an inscribed polyhedron of radius a."""

    def __init__(self, accel: float) -> None:
        super().__init__()
        self.accel = accel
        self.dof = 5
        self.identical = True

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):  # type: ignore[no-untyped-def]
        a = path(gridpoints, 1)[:, :3]
        b = path(gridpoints, 2)[:, :3]
        c = np.zeros_like(a)
        F = _NORMALS
        g = np.full(len(_NORMALS), self.accel * _INSCRIBE)
        return a, b, c, F, g, None, None


@dataclass(frozen=True)
class Parameterized:
    """A time-parameterized path: ``sample(t)`` gives q (T, 5), q' (T, 5), q'' (T, 5)."""

    duration: float
    traj: object

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.clip(t, 0.0, self.duration)
        return self.traj(t), self.traj(t, 1), self.traj(t, 2)  # type: ignore[operator]


def parameterize(knots: np.ndarray, waypoints: np.ndarray, speed: float, accel: float,
                 yaw_rate: float, grid_step: float = 0.01, start_tangent: np.ndarray | None = None,
                 sd_start: float = 0.0) -> Parameterized:
    """Fastest s(t) along the cubic spline through waypoints (K, 5) at knots (K,), at rest
    at the end. At rest at the start too, unless ``start_tangent`` (5,) is given: the spline
    is then clamped to q'(0) = start_tangent and TOPPRA starts from the path velocity
    s'(0) = ``sd_start`` (its ``sd_start``), so the trajectory starts with velocity
    start_tangent * sd_start (a vehicle already moving). Raises ParameterizationError if
    TOPPRA finds none (e.g. a start too fast to follow the path's first turn)."""
    if start_tangent is None:
        bc: object = "not-a-knot"
        sd_start = 0.0
    else:  # scipy's CubicSpline: (derivative order, value) at the start
        bc = ((1, np.asarray(start_tangent, dtype=np.float64)),
              "not-a-knot" if len(knots) >= 4 else "natural")
    path = toppra.SplineInterpolator(knots, waypoints, bc_type=bc)
    length = float(knots[-1])
    n = int(np.clip(length / grid_step, 100, 20000))
    # The knots are gridpoints too, each knot interval split in eight: p'' of a
    # cubic is linear between knots, so its peaks (the turns) fall on gridpoints, where the
    # constraints are enforced.
    sub = np.linspace(knots[:-1], knots[1:], 8, endpoint=False, axis=1).ravel()
    grid = np.unique(np.concatenate([np.linspace(0.0, length, n + 1), sub, knots]))
    grid = grid[np.concatenate([[True], np.diff(grid) > 1e-9 * max(length, 1.0)])]
    inst = algo.TOPPRA([SpeedYawConstraint(speed, yaw_rate), AccelNormConstraint(accel)], path,
                       gridpoints=grid, solver_wrapper="seidel",
                       parametrizer="ParametrizeConstAccel")
    traj = inst.compute_trajectory(float(sd_start), 0.0)
    if traj is None:
        raise ParameterizationError("TOPPRA found no feasible time-parameterization")
    return Parameterized(float(traj.duration), traj)


class _RowsConstraint(constraint.LinearConstraint):
    """Half-planes rows[g] @ (u, x) <= bound[g] at every gridpoint g (u = s'', x = s'^2):
    the canonical form with a = (1, 0), b = (0, 1), c = 0, so each row is given directly."""

    def __init__(self, rows: np.ndarray, bound: np.ndarray) -> None:
        super().__init__()
        self.rows, self.bound = rows, bound
        self.dof = 1

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):  # type: ignore[no-untyped-def]
        n = len(gridpoints)
        a = np.tile([1.0, 0.0], (n, 1))
        b = np.tile([0.0, 1.0], (n, 1))
        return a, b, np.zeros((n, 2)), self.rows, self.bound, None, None


class _XConstraint(constraint.LinearConstraint):
    """x = s'^2 <= xmax[g] at every gridpoint g."""

    def __init__(self, xmax: np.ndarray) -> None:
        super().__init__()
        self.xmax = xmax
        self.dof = 1

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):  # type: ignore[no-untyped-def]
        xbound = np.column_stack([np.zeros(len(gridpoints)), self.xmax])
        return None, None, None, None, None, None, xbound


def parameterize_rows(grid: np.ndarray, rows: np.ndarray, bound: np.ndarray,
                      xmax: np.ndarray) -> np.ndarray:
    """Fastest s(t) over the gridpoints ``grid`` (G,) of a path parameter, from rest to rest,
    under the half-planes rows (G, k, 2) @ (s'', s'^2) <= bound (G, k) and s'^2 <= xmax (G,)
    at each gridpoint: the path velocities s' (G,) at the gridpoints (s'' is constant
    between them: TOPPRA's own ParametrizeConstAccel). Raises ParameterizationError."""
    path = toppra.SplineInterpolator(grid, np.zeros((len(grid), 1)))
    inst = algo.TOPPRA([_XConstraint(xmax), _RowsConstraint(rows, bound)], path,
                       gridpoints=grid, solver_wrapper="seidel")
    _, sd, _ = inst.compute_parameterization(0.0, 0.0)[:3]
    if sd is None or not np.isfinite(sd).all():
        raise ParameterizationError("TOPPRA found no feasible time-parameterization")
    return np.maximum(np.asarray(sd, dtype=np.float64), 0.0)
