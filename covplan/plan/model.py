"""The coverage model of the paper (eq. 9-12, 15) with the conventions of MODEL-NOTES.md.

Pure numpy, arrays in and out. These are the reference definitions: the planner's compiled
kernels (:mod:`covplan.plan.kernels`) are tested against them, and an outside checker that
recomputes Cov from the final poses and assignment with these functions gets the plan's
number.

Notation (per agent): p (3,) m and u (3,) unit view direction, ENU. Landmarks: positions
P (M, 3) m and view directions V = -normals (M, 3). Footprint parameters D (m), alpha, beta,
gamma.

    z = p + D u - p_l,   w = p + D v_l - p_l   (v_l = -n_l)
    f = -[a|z|^2 + b|z|(u.z)] - g[a|w|^2 + b|w|(v_l.w)]            (15), f <= 0

Collision (9): phi(p, b) = 1/rho^2 - 1/|p-b|^2 inside rho, else 0.
vis(i, l) = f_i(l) + sum_{b in B_i} phi(p_i, b)      (Definition 5)
cov_i = sum_{l in L_i} vis(i, l);  Cov = sum_i cov_i   (11), (12)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FootprintParams:
    """Footprint (15): D m (> 0), alpha > beta >= 0, gamma >= 0."""

    D: float
    alpha: float
    beta: float
    gamma: float

    def as_array(self) -> np.ndarray:
        return np.array([self.D, self.alpha, self.beta, self.gamma], dtype=np.float64)


def _bracket(z: np.ndarray, u: np.ndarray, a: float, b: float) -> tuple[np.ndarray, np.ndarray,
                                                                         np.ndarray]:
    """a|z|^2 + b|z|(u.z), its gradient in z at fixed u, and |z| (M,)."""
    nz = np.linalg.norm(z, axis=-1)
    uz = np.einsum("...i,...i->...", np.broadcast_to(u, z.shape), z)
    val = a * nz**2 + b * nz * uz
    safe = np.where(nz > 0, nz, 1.0)
    grad = 2 * a * z + b * ((uz / safe)[..., None] * z + nz[..., None] * u)
    grad = np.where((nz > 0)[..., None], grad, 0.0)
    return val, grad, nz


def footprint(p: np.ndarray, u: np.ndarray, P: np.ndarray, V: np.ndarray,
              fp: FootprintParams) -> np.ndarray:
    """f of eq. (15) for one sensor (p, u) and landmarks (P, V): (M,), <= 0."""
    return footprint_grad(p, u, P, V, fp)[0]


def footprint_grad(p: np.ndarray, u: np.ndarray, P: np.ndarray, V: np.ndarray,
                   fp: FootprintParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """f (M,), df/dp (M, 3) and df/du (M, 3) (the ambient gradient in u)."""
    D, a, b, g = fp.D, fp.alpha, fp.beta, fp.gamma
    z = p + D * u - P
    w = p + D * V - P
    v1, g1, nz = _bracket(z, u, a, b)
    v2, g2, _ = _bracket(w, V, a, b)
    f = -v1 - g * v2
    dfdp = -g1 - g * g2
    dfdu = -D * g1 - b * nz[:, None] * z
    return f, dfdp, dfdu


def phi(p: np.ndarray, bodies: np.ndarray, rho: float) -> np.ndarray:
    """Collision term (9) of a point p against bodies (K, 3): (K,), <= 0, -inf at contact."""
    if rho <= 0 or len(bodies) == 0:
        return np.zeros(len(bodies))
    d2 = np.sum((p - bodies) ** 2, axis=1)
    with np.errstate(divide="ignore"):
        return np.where(d2 <= rho * rho, 1.0 / rho**2 - 1.0 / d2, 0.0)


def phi_grad(p: np.ndarray, bodies: np.ndarray, rho: float) -> np.ndarray:
    """d phi / dp summed over bodies: (3,)."""
    if rho <= 0 or len(bodies) == 0:
        return np.zeros(3)
    r = p - bodies
    d2 = np.sum(r * r, axis=1)
    inside = d2 <= rho * rho
    return (2 * r[inside] / (d2[inside] ** 2)[:, None]).sum(axis=0)


def vis(p: np.ndarray, u: np.ndarray, fp: FootprintParams, P: np.ndarray, V: np.ndarray,
        bodies: np.ndarray, rho: float) -> np.ndarray:
    """vis(sigma, l, B) of Definition 5 for every landmark: (M,)."""
    return footprint(p, u, P, V, fp) + phi(p, bodies, rho).sum()


def agent_cov(p: np.ndarray, u: np.ndarray, fp: FootprintParams, P: np.ndarray, V: np.ndarray,
              bodies: np.ndarray, rho: float) -> tuple[float, np.ndarray, np.ndarray]:
    """cov_i (11) over landmarks (P, V) and its gradients in p and u (ambient)."""
    f, gp, gu = footprint_grad(p, u, P, V, fp)
    m = len(P)
    ph = phi(p, bodies, rho).sum()
    return (float(f.sum() + m * ph), gp.sum(axis=0) + m * phi_grad(p, bodies, rho),
            gu.sum(axis=0))


def total_cov(positions: np.ndarray, directions: np.ndarray, fps: list[FootprintParams],
              P: np.ndarray, V: np.ndarray, owner: np.ndarray, bodies: list[np.ndarray],
              rho: float) -> tuple[float, np.ndarray]:
    """Cov (12) and the per-agent cov_i. ``bodies[i]`` is B_i (K_i, 3); owner (M,) int."""
    covs = np.zeros(len(positions))
    for i in range(len(positions)):
        sel = owner == i
        if sel.any():
            covs[i] = agent_cov(positions[i], directions[i], fps[i], P[sel], V[sel], bodies[i],
                                rho)[0]
    return float(covs.sum()), covs

