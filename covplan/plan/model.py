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

The camera footprint (``FootprintParams.model == "camera"``; README, "Model notes"), with
r = p_l - p, d = |r|, c = u.r/d (off-axis cos), e = v_l.r/d (incidence cos), smoothstep ramps
F_c (view cone, or the four edges of a rectangle), F_b (distance band), F_i (incidence),
Pi = F_c F_b F_i, g = (1 - c) + (1 - e) + Huber((d - D)/D), G = (1 - Pi/PI0)_+^2:

    f = D^2 (Pi - kappa G g)   <= D^2, = D^2 exactly where every factor is 1

Collision (9): phi(p, b) = 1/rho^2 - 1/|p-b|^2 inside rho, else 0.
vis(i, l) = f_i(l) + sum_{b in B_i} phi(p_i, b)      (Definition 5)
cov_i = sum_{l in L_i} vis(i, l);  Cov = sum_i cov_i   (11), (12)

The camera a drone has: pitch limits on u (a gimbal, or a fixed camera)
-----------------------------------------------------------------------
Write u by heading psi and pitch theta, u = (cos t cos psi, cos t sin psi, sin t) (t = theta), with the
orthonormal tangent basis (for |theta| < pi/2)

    e_psi   = (-sin psi, cos psi, 0)                   du/dpsi   = cos(theta) e_psi
    e_theta = (-sin t cos psi, -sin t sin psi, cos t)   du/dtheta = e_theta

An agent's camera allows theta in [theta_min, theta_max] (radians, within [-pi/2, pi/2]).
A bound at -pi/2 or +pi/2 constrains nothing (every tangent direction at the pole is
feasible), so it counts as no bound; theta_min = theta_max is a fixed camera (yaw only).

Free camera (no bounds, the paper's simulation): the ascent (8) as MODEL-NOTES writes it,
    u' = k_w (I - u u^T) g / |L_i|,   g = dcov_i/du (ambient),
    (I - u u^T) g = (g.e_psi) e_psi + (g.e_theta) e_theta.
Constrained camera: a projected ascent on the feasible set Theta = {theta_min <= theta <=
theta_max}. The pitch component of the tangent gradient is dropped where a bound is active
and it points outward:
    G(u) = (g.e_psi) e_psi + c (g.e_theta) e_theta,
    c = 0 if (theta <= theta_min + eps and g.e_theta < 0) or (theta >= theta_max - eps and
            g.e_theta > 0), else 1                      (eps = PITCH_EPS rad)
so a fixed camera (theta_min = theta_max) always has c = 0: only yaw moves, along the
horizontal tangent e_psi = (du/dpsi) / cos theta. The step rotates u along G and then puts
its pitch back into [theta_min, theta_max] keeping the heading (``clamp_pitch``): a
projected-gradient step. For small steps it moves u by s G(u) + O(s^2), so G is an ascent
direction of cov_i on Theta whenever G != 0, and the step control (halve until cov_i does
not decrease, now evaluated at the clamped candidate) keeps cov_i monotone per agent.
G(u) = 0 means g.e_psi = 0 and either g.e_theta = 0 or a bound is active with g.e_theta
pointing out of Theta: the KKT conditions of max cov_i over theta in Theta (multiplier
|g.e_theta| on the active bound). So the Voronoi certificate's condition (2) is checked on
|G| (``project_direction``) instead of |(I - u u^T) g|. The position part is untouched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NFP = 24  # width of a footprint's parameter row (``FootprintParams.as_array``)
PI0 = 1.0 / 16.0  # the camera footprint's view level under which the attraction acts
MODELS = ("paper", "camera")


@dataclass(frozen=True)
class FootprintParams:
    """A sensor's footprint.

    model "paper": (15) with D m (> 0), alpha > beta >= 0, gamma >= 0 (the other fields are
    unused). model "camera": the camera footprint of the module docstring, built from
    D (m, the stand-off the attraction pulls to), the distance band [near, far] m (near 0:
    no near limit; far inf: none), the full field of view fov_deg (a cone), the largest
    incidence angle max_incidence_deg (90: facing only), or a rectangular field of view
    fov_deg wide and fov_v_deg high (a level camera: its horizontal axis u x z; the
    module docstring), the transition half-widths
    transition_deg (deg, of the view and incidence angles) and transition (m, of the band),
    and the attraction weight kappa (dimensionless). Its scale is A = D^2 (m^2, as (15)).
    """

    D: float
    alpha: float = 0.515
    beta: float = 0.485
    gamma: float = 1.0
    model: str = "paper"
    near: float = 0.0
    far: float = float("inf")
    fov_deg: float = 90.0
    max_incidence_deg: float = 90.0
    transition_deg: float = 3.0
    transition: float = 0.5
    kappa: float = 0.1
    fov_v_deg: float | None = None

    def as_array(self) -> np.ndarray:
        """(NFP,) the row the compiled kernels read: D, alpha, beta, gamma, model (0 paper,
        1 camera), A, then the camera's ramps as (offset, inverse width) pairs: near
        (d - lo) * inv, far (hi - d) * inv, view cos, incidence cos, then kappa."""
        out = np.zeros(NFP)
        out[:4] = [self.D, self.alpha, self.beta, self.gamma]
        if self.model == "camera":
            out[4:16] = camera_row(self)
            if self.fov_v_deg is not None:
                out[16:22] = rect_row(self)
        return out

    @staticmethod
    def from_array(row: np.ndarray) -> FootprintParams:
        """The paper footprint of a row (the camera's derived numbers are not inverted)."""
        return FootprintParams(*(float(x) for x in row[:4]))


FAR_NONE = 1e6  # m: the far limit of a camera footprint without one


def camera_row(fp: FootprintParams) -> np.ndarray:
    """(12,) columns 4.. of ``as_array`` for a camera footprint: 1 (the model), A = D^2,
    the band ramp (mid, bhi, binv: t = bhi - |d - mid| binv), 0, the view ramp (coff, cinv:
    t = c cinv + coff), the incidence ramp (ioff, iinv: t = e iinv + ioff), kappa, 0."""
    w = fp.transition
    dl = np.radians(fp.transition_deg)
    th = np.radians(fp.fov_deg) / 2
    inc = np.radians(fp.max_incidence_deg)
    far = fp.far if np.isfinite(fp.far) else FAR_NONE
    mid, half = (fp.near + far) / 2, (far - fp.near) / 2
    clo = np.cos(min(th + dl, np.pi))
    cinv = 1.0 / (np.cos(th - dl) - clo)
    ilo = np.cos(min(inc + dl, np.pi))
    iinv = 1.0 / (np.cos(inc - dl) - ilo)
    return np.array([1.0, fp.D * fp.D, mid, (half + w) / (2 * w), 1.0 / (2 * w), 0.0,
                     -clo * cinv, cinv, -ilo * iinv, iinv, fp.kappa, 0.0])


def rect_row(fp: FootprintParams) -> np.ndarray:
    """(6,) columns 16..21 of ``as_array`` for a rectangular field of view: 1, sin and cos of
    the half-angles (horizontal, vertical), and 1 / (2 sin transition_deg) (each edge's ramp
    is t = m / (2 sin dl) + 1/2 on its margin m)."""
    assert fp.fov_v_deg is not None
    ah, av = np.radians(fp.fov_deg) / 2, np.radians(fp.fov_v_deg) / 2
    return np.array([1.0, np.sin(ah), np.cos(ah), np.sin(av), np.cos(av),
                     1.0 / (2 * np.sin(np.radians(fp.transition_deg)))])


def camera_axes(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """A level camera's horizontal (right) and vertical (up) axes for view u (3,): e_r =
    (u_y, -u_x, 0) / h and e_up = (-u_x u_z / h, -u_y u_z / h, h), h = |(u_x, u_y)| (at least
    1e-9: looking straight up or down the image's orientation is that of the last heading)."""
    h = max(float(np.hypot(u[0], u[1])), 1e-9)
    return (np.array([u[1], -u[0], 0.0]) / h, np.array([-u[0] * u[2] / h, -u[1] * u[2] / h, h]),
            h)


def _rect(u: np.ndarray, rh: np.ndarray, c: np.ndarray, row: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The rectangular view factor F (M,), dF/dc, dF/d(r^) at fixed u (M, 3, through the
    camera axes) and dF/du at fixed r^ (M, 3), for unit rows r^ and c = u . r^."""
    _, sh, ch, sv, cv, rinv = row
    er, eu, h = camera_axes(u)
    x, y = rh @ er, rh @ eu
    F = np.ones(len(rh))
    parts = []
    for mc, mx, my in ((sh, -ch, 0.0), (sh, ch, 0.0), (sv, 0.0, -cv), (sv, 0.0, cv)):
        t = (mc * c + mx * x + my * y) * rinv + 0.5
        f, sp = _ramp(t)
        parts.append((f, sp * rinv, mc, mx, my))
        F = F * f
    dc = np.zeros(len(rh))
    dx = np.zeros(len(rh))
    dy = np.zeros(len(rh))
    for k, (_f, dfk, mc, mx, my) in enumerate(parts):
        others = np.ones(len(rh))
        for j, (fj, *_rest) in enumerate(parts):
            if j != k:
                others = others * fj
        dc += others * dfk * mc
        dx += others * dfk * mx
        dy += others * dfk * my
    # x = r^ . e_r(u), y = r^ . e_up(u): their u-gradients at fixed r^
    ux, uy, uz = u
    q = rh[:, 0] * ux + rh[:, 1] * uy
    dxdu = np.column_stack([-rh[:, 1] / h - x * ux / h**2, rh[:, 0] / h - x * uy / h**2,
                            np.zeros(len(rh))])
    dydu = np.column_stack([-rh[:, 0] * uz / h + q * uz * ux / h**3 + rh[:, 2] * ux / h,
                            -rh[:, 1] * uz / h + q * uz * uy / h**3 + rh[:, 2] * uy / h,
                            -q / h])
    dFdr = dx[:, None] * er + dy[:, None] * eu
    dFdu = dx[:, None] * dxdu + dy[:, None] * dydu
    return F, dc, dFdr, dFdu


def _ramp(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The smoothstep S(t) = 3t^2 - 2t^3 of t clamped to [0, 1], and dS/dt (0 outside)."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t), 6 * t * (1 - t)


def camera_factors(p: np.ndarray, u: np.ndarray, P: np.ndarray, V: np.ndarray,
                   fp: FootprintParams) -> dict[str, np.ndarray]:
    """The camera footprint's view factors (M,) each in [0, 1]: view (the cone), band (the
    distance band), incidence, and their product ``Pi``."""
    return _camera(p, u, P, V, fp)[3]


def _camera(p: np.ndarray, u: np.ndarray, P: np.ndarray, V: np.ndarray, fp: FootprintParams
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """f, df/dp, df/du of the camera footprint (module docstring) and its factors."""
    row = camera_row(fp)
    A, mid, bhi, binv, _, coff, cinv, ioff, iinv, kap = row[1:11]
    D = fp.D
    r = P - p
    d = np.maximum(np.linalg.norm(r, axis=1), 1e-12)
    idist = 1.0 / d
    rh = r * idist[:, None]
    c = rh @ u  # cos of the angle off the optical axis (u free: the ambient gradient)
    e = np.einsum("ij,ij->i", V, rh)  # cos of the incidence angle (V = -n)
    if fp.fov_v_deg is None:
        Fc, Sc = _ramp(c * cinv + coff)
        Sc = Sc * cinv
        dFr = dFu = np.zeros((len(P), 3))
    else:  # the rectangle: F_c (M,) and its derivatives in c, in r^ (the axes) and in u
        Fc, Sc, dFr, dFu = _rect(u, rh, c, rect_row(fp))
    Fb, Sb = _ramp(bhi - np.abs(d - mid) * binv)
    Fi, Si = _ramp(e * iinv + ioff)
    Sb, Si = -Sb * binv * np.sign(d - mid), Si * iinv  # d/dd, d/de
    Pi = Fc * Fb * Fi
    ac, ad, ae = Sc * Fb * Fi, Fc * Sb * Fi, Fc * Fb * Si  # dPi/dc, dPi/dd, dPi/de
    x = (d - D) / D
    am = np.minimum(np.abs(x), 1.0)
    g = 2.0 - c - e + am * (np.abs(x) - 0.5 * am)  # (1 - c) + (1 - e) + Huber((d - D) / D)
    hub = np.clip(x, -1.0, 1.0) / D  # dHuber/dd
    q = np.maximum(0.0, 1.0 - Pi / PI0)
    G = q * q
    s = 1.0 + 2.0 * kap * g * q / PI0  # 1 - kappa g dG/dPi
    f = A * (Pi - kap * G * g)
    bc, bd, be = s * ac + kap * G, s * ad - kap * G * hub, s * ae + kap * G
    dfdp = A * (-(bc * idist)[:, None] * u - (be * idist)[:, None] * V
                + ((bc * c + be * e) * idist - bd)[:, None] * rh)
    dfdu = A * bc[:, None] * rh
    if fp.fov_v_deg is not None:  # the axes' part: dF_c/dr^ at fixed c, through r^(p)
        k = (s * Fb * Fi)[:, None]
        gr = k * dFr  # d f / d r^ / A
        dfdp -= A * (gr - np.einsum("ij,ij->i", gr, rh)[:, None] * rh) * idist[:, None]
        dfdu += A * k * dFu
    return f, dfdp, dfdu, {"view": Fc, "band": Fb, "incidence": Fi, "Pi": Pi}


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
    """f of the sensor's footprint ((15), or the camera's) for one sensor (p, u) and
    landmarks (P, V): (M,); (15) is <= 0, the camera's <= D^2."""
    return footprint_grad(p, u, P, V, fp)[0]


def footprint_grad(p: np.ndarray, u: np.ndarray, P: np.ndarray, V: np.ndarray,
                   fp: FootprintParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """f (M,), df/dp (M, 3) and df/du (M, 3) (the ambient gradient in u)."""
    if fp.model == "camera":
        return _camera(p, u, P, V, fp)[:3]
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


PITCH_EPS = 1e-9  # rad: a pitch this close to a bound counts as on it


def pitch_limits(pmin: float, pmax: float) -> tuple[float, float]:
    """The effective bounds: -inf/+inf where a limit is NaN or at the pole (+-pi/2)."""
    lo = -np.inf if not np.isfinite(pmin) or pmin <= -np.pi / 2 + PITCH_EPS else float(pmin)
    hi = np.inf if not np.isfinite(pmax) or pmax >= np.pi / 2 - PITCH_EPS else float(pmax)
    return lo, hi


def project_direction(u: np.ndarray, du: np.ndarray, pmin: float, pmax: float) -> np.ndarray:
    """G(u) of the module docstring: the tangent direction du (3,) at unit u (3,) with its
    pitch component dropped where a pitch bound (rad) is active and du points outward."""
    lo, hi = pitch_limits(pmin, pmax)
    if lo == -np.inf and hi == np.inf:
        return du.copy()
    h = float(np.hypot(u[0], u[1]))
    if h <= 1e-12:  # at a pole: only reachable through a free side, nothing is active
        return du.copy()
    th = float(np.arctan2(u[2], h))
    e_th = np.array([-u[2] * u[0] / h, -u[2] * u[1] / h, h])
    c = float(du @ e_th)
    if (th <= lo + PITCH_EPS and c < 0) or (th >= hi - PITCH_EPS and c > 0):
        return du - c * e_th
    return du.copy()


def clamp_pitch(u: np.ndarray, pmin: float, pmax: float) -> np.ndarray:
    """The unit direction with u's heading and its pitch clamped to [pmin, pmax] (rad)."""
    lo, hi = pitch_limits(pmin, pmax)
    h = float(np.hypot(u[0], u[1]))
    th = float(np.arctan2(u[2], h))
    if lo <= th <= hi:
        return u / np.linalg.norm(u)
    th = min(max(th, lo), hi)
    cx, cy = (u[0] / h, u[1] / h) if h > 1e-12 else (1.0, 0.0)
    return np.array([np.cos(th) * cx, np.cos(th) * cy, np.sin(th)])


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

