"""``covplan smooth``: converged plan paths -> flyable references on one mission clock.

Per agent: thin the planner's dense flow into waypoints (keep the start and the final pose
exactly), heading yaw = atan2(u_y, u_x) unwrapped (held while the camera looks straight up
or down), camera pitch = asin(u_z); time-parameterize with TOPPRA (speed norm, acceleration
norm and yaw rate bounded, at rest at both ends); sample at ``rate`` Hz.

Then every agent is put on one mission clock (an agent departs at its planner start time,
0 or its join time), the distance between every pair is checked along it, and a pair that
comes closer than rho is resolved by delaying a departure; if no delay up to
``max_delay`` resolves it, the error names the pair and the time. The separation required is
rho and never less, also when the plan's own paths come closer.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from covplan.errors import InputError
from covplan.mission import Smooth
from covplan.smooth._toppra import ParameterizationError, parameterize

Progress = Callable[[str, float], None]  # (what, fraction done in [0, 1])


@dataclass(frozen=True)
class SmoothOptions:
    """speed: m/s, bound on the speed norm. accel: m/s^2, bound on the acceleration norm.
    yaw_rate: rad/s. rate: Hz, sampling of the references. thin: m, drop planner samples
    closer than this to the last kept one. thin_angle: rad, but keep one whenever yaw or
    pitch turned this much. corner_passes: smoothing passes that round the planner's sharp
    turns (see round_corners). max_delay: s, the longest departure delay tried to keep the fleet
    apart. delay_step: s, the delay increment."""

    speed: float = Smooth.speed  # the mission's smooth section holds the defaults
    accel: float = Smooth.accel
    yaw_rate: float = Smooth.yaw_rate
    rate: float = Smooth.rate
    thin: float = 0.03
    thin_angle: float = 0.05
    max_delay: float = 120.0
    delay_step: float = 0.5
    corner_passes: int = 2

    @classmethod
    def from_mission(cls, sm: Smooth, **overrides: object) -> SmoothOptions:
        return cls(**{"speed": sm.speed, "accel": sm.accel, "yaw_rate": sm.yaw_rate,
                      "rate": sm.rate, **overrides})  # type: ignore[arg-type]


@dataclass
class AgentTrajectory:
    """One agent's references, sampled on its own clock from 0 to ``duration`` (s).

    t (T,), position (T, 3) m ENU, velocity (T, 3) m/s, acceleration (T, 3) m/s^2,
    yaw (T,) rad (ENU, from +x towards +y, unwrapped), yaw_rate (T,) rad/s, pitch (T,) rad.
    """

    name: str
    start: float  # s, departure on the mission clock (planner start + delay)
    delay: float  # s, added to resolve a conflict
    duration: float
    length: float  # m, path length of the references
    waypoints: int
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    pitch: np.ndarray
    max_deviation: float = 0.0
    hold: bool = False  # never moves: a hold, no TOPPRA call


@dataclass
class SmoothResult:
    agents: list[AgentTrajectory]
    rate: float
    rho: float
    required_separation: float
    min_separation: float
    min_pair: tuple[str, str] | None
    min_t: float
    resolutions: list[str] = field(default_factory=list)
    seconds: float = 0.0


YAW_HOLD = float(np.sin(np.radians(10.0)))  # |u_xy| under which the heading is held


def yaw_pitch(U: np.ndarray, hold_below: float = YAW_HOLD) -> tuple[np.ndarray, np.ndarray]:
    """Heading yaw (unwrapped) and pitch of unit view directions U (R, 3).

    Where the camera looks within 10 degrees of straight up or down (|u_xy| < hold_below)
    the heading is ill-defined: the planner's direction precesses round the vertical and its
    atan2 swings through whole turns (58 rad of yaw for the roof drone of u_building). The
    last well-defined heading is held instead (the first one before it; 0 if none); the
    look direction is then off by at most those 10 degrees."""
    horiz = np.hypot(U[:, 0], U[:, 1])
    yaw = np.arctan2(U[:, 1], U[:, 0])
    ok = horiz >= hold_below
    if not ok.any():
        yaw = np.zeros(len(U))
    else:
        idx = np.where(ok, np.arange(len(U)), -1)
        idx = np.maximum.accumulate(idx)
        first = int(np.argmax(ok))
        idx[idx < 0] = first
        yaw = yaw[idx]
    return np.unwrap(yaw), np.arcsin(np.clip(U[:, 2], -1.0, 1.0))


def thin_path(P: np.ndarray, yaw: np.ndarray, pitch: np.ndarray, thin: float,
              thin_angle: float) -> np.ndarray:
    """Indices of kept samples: the first, every sample at least ``thin`` from the last
    kept one (or turned by ``thin_angle``), and the last (replacing a too-close neighbour)."""
    keep = [0]
    for k in range(1, len(P)):
        j = keep[-1]
        if (np.linalg.norm(P[k] - P[j]) >= thin or abs(yaw[k] - yaw[j]) >= thin_angle
                or abs(pitch[k] - pitch[j]) >= thin_angle):
            keep.append(k)
    last = len(P) - 1
    if len(keep) == 1 and (np.linalg.norm(P[last] - P[0]) <= 1e-3 and abs(yaw[last] - yaw[0])
                           <= 1e-3 and abs(pitch[last] - pitch[0]) <= 1e-3):
        return np.array([0], dtype=np.int64)  # never moved (within 1 mm, 1 mrad): a hold
    if keep[-1] != last:
        j = keep[-1]
        if (len(keep) > 1 and np.linalg.norm(P[last] - P[j]) < 0.5 * thin
                and abs(yaw[last] - yaw[j]) < 0.5 * thin_angle):
            keep[-1] = last
        else:
            keep.append(last)
    return np.array(keep, dtype=np.int64)


def round_corners(W: np.ndarray, passes: int) -> np.ndarray:
    """Binomial [1, 2, 1]/4 smoothing of the interior waypoints (ends kept exactly).

    The planner's flow turns sharply where an exchange changes an agent's goal or where it
    meets the keep-in box; a spline through such a corner has a radius of millimetres, and
    the vehicle would have to stop there. Each pass moves a corner by about a quarter of the
    waypoint spacing (under 1 cm at the default 3 cm thinning)."""
    W = W.copy()
    for _ in range(passes):
        if len(W) < 3:
            break
        W[1:-1] = 0.25 * W[:-2] + 0.5 * W[1:-1] + 0.25 * W[2:]
    return W


def _deviation(ref: np.ndarray, planned: np.ndarray) -> float:
    """Largest distance from a reference sample to the planned polyline."""
    from scipy.spatial import cKDTree

    if len(planned) == 1:
        return float(np.linalg.norm(ref - planned[0], axis=1).max())
    tree = cKDTree(planned)
    _, k = tree.query(ref)
    best = np.full(len(ref), np.inf)
    for lo in (k - 1, k):
        a = planned[np.clip(lo, 0, len(planned) - 2)]
        b = planned[np.clip(lo, 0, len(planned) - 2) + 1]
        ab = b - a
        w = np.clip(np.einsum("ij,ij->i", ref - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab),
                                                                     1e-300), 0, 1)
        d = np.linalg.norm(a + w[:, None] * ab - ref, axis=1)
        best = np.minimum(best, d)
    return float(best.max())


GRID_STEPS = (0.01, 0.002)  # path-parameter spacing of TOPPRA's grid, first try and refinement


def _worst_ratio(qd: np.ndarray, qdd: np.ndarray, opt: SmoothOptions) -> float:
    """The time-scale that would bring every sample within its bounds (<= 1: all hold)."""
    return max(float(np.linalg.norm(qd[:, :3], axis=1).max() / opt.speed),
               float(np.abs(qd[:, 3]).max() / opt.yaw_rate),
               float(np.sqrt(np.linalg.norm(qdd[:, :3], axis=1).max() / opt.accel)))


def _knots(W: np.ndarray) -> np.ndarray:
    """Chord-length knots (K,) over position, with turns counted at 0.1 m/rad so that a turn
    on the spot still advances the path parameter (and duplicate knots cannot occur)."""
    seg = np.sqrt(np.sum(np.diff(W[:, :3], axis=0) ** 2, axis=1)
                  + (0.1 * np.diff(W[:, 3])) ** 2 + (0.1 * np.diff(W[:, 4])) ** 2)
    seg = np.maximum(seg, 1e-6)
    return np.concatenate([[0.0], np.cumsum(seg)])


def _ratios(qd: np.ndarray, qdd: np.ndarray, opt: SmoothOptions) -> tuple[float, float, float]:
    """How far the samples exceed the speed, yaw-rate and acceleration bounds (<= 1: hold)."""
    return (float(np.linalg.norm(qd[:, :3], axis=1).max() / opt.speed),
            float(np.abs(qd[:, 3]).max() / opt.yaw_rate),
            float(np.linalg.norm(qdd[:, :3], axis=1).max() / opt.accel))


def _sampled(name: str, W: np.ndarray, opt: SmoothOptions
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """TOPPRA along the waypoints W (K, 5) from rest to rest, sampled every 1/rate s:
    ts (T,), q, q', q'' (T, 5), with the bounds of ``opt`` holding at every sample and the
    ends exact."""
    knots = _knots(W)
    dt = 1.0 / opt.rate
    for grid_step in GRID_STEPS:
        # TOPPRA enforces the bounds at its gridpoints; where the samples between them still
        # overshoot by more than 2 %, a finer grid (not a slower agent) is the first remedy.
        par = parameterize(knots, W, opt.speed, opt.accel, opt.yaw_rate, grid_step)
        n = int(np.ceil(par.duration * opt.rate - 1e-9)) + 1
        ts = np.arange(n) * dt
        q, qd, qdd = par.sample(ts)
        if _worst_ratio(qd, qdd, opt) <= 1.02:
            break
    q[-1], qd[-1], qdd[-1] = W[-1], 0.0, 0.0  # the final pose, exactly, at rest
    q[0], qd[0] = W[0], 0.0
    # Safety net: between TOPPRA's gridpoints the references may exceed a bound by a hair;
    # a uniform time-scale by the worst ratio, repeated until it holds, makes every bound
    # hold at every sample (slowing down by the same factor on the whole path).
    ratio = 1.0
    for _ in range(8):
        worst = _worst_ratio(qd, qdd, opt)
        if worst <= 1.0:
            break
        ratio *= worst * (1 + 1e-6)
        n = int(np.ceil(par.duration * ratio * opt.rate - 1e-9)) + 1
        ts = np.arange(n) * dt
        q, qd, qdd = par.sample(ts / ratio)
        qd, qdd = qd / ratio, qdd / ratio**2
        q[-1], qd[-1], qdd[-1] = W[-1], 0.0, 0.0
        q[0], qd[0] = W[0], 0.0
    return ts, q, qd, qdd


MOVING_MARGIN = 0.97  # the acceleration bound a moving start's first TOPPRA run aims at


def _sampled_moving(W: np.ndarray, opt: SmoothOptions, tangent: np.ndarray, sd_start: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """TOPPRA along W (K, 5) from the path velocity ``sd_start`` along ``tangent`` (see
    parameterize) to rest, sampled every 1/rate s, the bounds of ``opt`` holding at every
    sample. A moving start cannot be slowed by a uniform time-scale (its first velocity is
    given), so TOPPRA aims 3 % under the acceleration bound and, where the samples between
    its gridpoints still overshoot, runs again under bounds tightened by the overshoot
    (twice on its 1 cm grid, then on the 2 mm one); the start's own speed is always kept
    feasible. Its yaw rate too, unless the yaw-rate bound must be tightened below it (a
    start turning at the bound, a yaw overshoot elsewhere on the path): the start's yaw
    slope tangent[3] is then lowered to fit under the tightened bound, and the references'
    first yaw rate is that lowered one (the yaw itself stays continuous; a yaw rate over
    the bound cannot be continued anyway). Returns ts (T,), q, q', q'' (T, 5) with
    q'(0) = tangent * sd_start (yaw part as lowered). Raises ParameterizationError."""
    knots = _knots(W)
    tangent = np.array(tangent, dtype=np.float64)
    v0 = float(np.linalg.norm(tangent[:3])) * sd_start
    tight = dataclasses.replace(opt, accel=opt.accel * MOVING_MARGIN)
    for attempt in range(6):
        grid = GRID_STEPS[0] if attempt < 2 else GRID_STEPS[-1]
        par = parameterize(knots, W, tight.speed, tight.accel, tight.yaw_rate, grid, tangent,
                           sd_start)
        n = int(np.ceil(par.duration * opt.rate - 1e-9)) + 1
        ts = np.arange(n) / opt.rate
        q, qd, qdd = par.sample(ts)
        q[-1], qd[-1], qdd[-1] = W[-1], 0.0, 0.0
        q[0], qd[0, 3] = W[0], tangent[3] * sd_start
        if _worst_ratio(qd, qdd, opt) <= 1.0:
            return ts, q, qd, qdd
        rs, ry, ra = (max(r, 1.0) * (1 + 1e-3) for r in _ratios(qd, qdd, opt))
        yaw_rate = tight.yaw_rate / ry
        w0 = abs(float(tangent[3])) * sd_start
        if w0 * (1 + 1e-9) > yaw_rate:  # the start's yaw rate no longer fits: lower it
            tangent[3] *= yaw_rate * (1 - 1e-6) / w0
        tight = dataclasses.replace(tight, speed=max(tight.speed / rs, v0 * (1 + 1e-9)),
                                    yaw_rate=yaw_rate, accel=tight.accel / ra)
    raise ParameterizationError("the samples between TOPPRA's gridpoints exceed a bound")


def _waypoints(P: np.ndarray, U: np.ndarray, opt: SmoothOptions
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Thinned waypoints (K, 5) = x, y, z, yaw, pitch of a planner path (P (R, 3), U (R, 3)),
    corners rounded; with the kept indices and the full yaw and pitch (R,)."""
    yaw, pitch = yaw_pitch(U)
    keep = thin_path(P, yaw, pitch, opt.thin, opt.thin_angle)
    W = np.column_stack([P[keep], yaw[keep], pitch[keep]])
    W[:, :3] = round_corners(W[:, :3], opt.corner_passes)
    return W, keep, yaw, pitch


def smooth_agent(name: str, t: np.ndarray, P: np.ndarray, U: np.ndarray,
                 opt: SmoothOptions) -> AgentTrajectory:
    """Time-parameterize one agent's planner path (t (R,), P (R, 3), U (R, 3))."""
    W, keep, yaw, pitch = _waypoints(P, U, opt)
    if len(keep) < 2:
        # never moved (nor turned): a hold at the start pose, no TOPPRA call
        z3 = np.zeros((1, 3))
        return AgentTrajectory(name, float(t[0]), 0.0, 0.0, 0.0, 1, np.zeros(1), P[:1].copy(), z3,
                               z3.copy(), yaw[:1].copy(), np.zeros(1), pitch[:1].copy(), 0.0, True)
    try:
        ts, q, qd, qdd = _sampled(name, W, opt)
    except ParameterizationError:
        raise InputError(f"agent '{name}': TOPPRA found no time-parameterization of its path "
                         f"({len(keep)} waypoints) under speed {opt.speed:g} m/s, accel "
                         f"{opt.accel:g} m/s^2, yaw rate {opt.yaw_rate:g} rad/s") from None
    length = float(np.sum(np.linalg.norm(np.diff(q[:, :3], axis=0), axis=1)))
    return AgentTrajectory(
        name, float(t[0]), 0.0, float(ts[-1]), length, len(keep), ts, q[:, :3].copy(),
        qd[:, :3].copy(), qdd[:, :3].copy(), q[:, 3].copy(), qd[:, 3].copy(), q[:, 4].copy(),
        _deviation(q[:, :3], P), False)


@dataclass(frozen=True)
class MovingStart:
    """Where and how a vehicle's new references must begin (re-planning in flight).

    position: (3,) m, ENU; velocity: (3,) m/s, ENU; yaw: rad, ENU from +x towards +y, on the
    current references' unwrapped branch; yaw_rate: rad/s; pitch: rad (camera, up positive).
    """

    position: np.ndarray
    velocity: np.ndarray
    yaw: float
    yaw_rate: float = 0.0
    pitch: float = 0.0


AT_REST = 1e-3  # m/s: a start slower than this starts from rest (its velocity is dropped)
MAX_YAW_SLOPE = 10.0  # rad/m: a start yaw rate over this times its speed is not continued
BLENDS = 4  # attempts: straight leads of 1.25, 2.5, 5, 10 stopping distances
# A start at the speed bound (a vehicle cruising on TOPPRA's own references) leaves TOPPRA no
# room under the bound for the samples between its gridpoints; its path speed starts this
# fraction under the bound (the first step's velocity change grows by at most that).
SPEED_ROOM = 1e-3


def _blend(w0: np.ndarray, direction: np.ndarray, slope: float, W: np.ndarray, lead: float,
           reach: float, spacing: float) -> np.ndarray:
    """Waypoints (K, 5) from the start w0 (5,), leaving along the unit ``direction``, into
    the path W (K0, 5): a straight lead of ``lead`` m along ``direction`` (room to slow
    down on before a turn; may be 0), then a cubic Bezier curve, tangent to ``direction``
    where it leaves the lead and to the path where it joins, to the first waypoint of W at
    least ``reach`` m along it (its last one if none); all sampled about every ``spacing`` m;
    then the rest of W. yaw leaves with ``slope`` rad/m and arrives at the joining
    waypoint's (a cubic Hermite over the distance travelled); pitch goes linearly there."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(W[:, :3], axis=0), axis=1))])
    far = np.flatnonzero(arc >= reach)
    j = int(far[0]) if len(far) else len(W) - 1
    p0 = w0[:3]
    pl, pe = p0 + lead * direction, W[j, :3]
    te = np.zeros(3)
    if j + 1 < len(W):
        d = W[j + 1, :3] - W[j - 1 if j > 0 else j, :3]
        te = d / max(float(np.linalg.norm(d)), 1e-12)
    chord = float(np.linalg.norm(pe - pl))
    c = max(chord / 3.0, spacing)
    ctrl = np.array([pl, pl + c * direction, pe - c * te, pe])
    n = max(3, int(np.ceil(2.0 * (2 * c + chord) / spacing)) + 1)
    u = np.linspace(0.0, 1.0, n)[:, None]
    B = ((1 - u) ** 3 * ctrl[0] + 3 * (1 - u) ** 2 * u * ctrl[1] + 3 * (1 - u) * u ** 2 * ctrl[2]
         + u ** 3 * ctrl[3])
    if lead > 0:
        m = max(2, int(np.ceil(lead / spacing)) + 1)
        B = np.vstack([p0 + np.linspace(0.0, lead, m)[:-1, None] * direction, B])
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(B, axis=0), axis=1))])
    f = along / max(along[-1], 1e-12)
    h00, h10, h01 = 2 * f**3 - 3 * f**2 + 1, f**3 - 2 * f**2 + f, -2 * f**3 + 3 * f**2
    yaw = h00 * w0[3] + h10 * slope * along[-1] + h01 * W[j, 3]
    pitch = (1 - f) * w0[4] + f * W[j, 4]
    out = np.column_stack([B, yaw, pitch])
    out[-1] = W[j]
    return np.vstack([out, W[j + 1:]])


def smooth_from(name: str, t: np.ndarray, P: np.ndarray, U: np.ndarray, start: MovingStart,
                opt: SmoothOptions) -> AgentTrajectory:
    """Time-parameterize a planner path (t (R,), P (R, 3), U (R, 3)) for a vehicle that is
    already flying: the references start exactly at ``start`` (position, velocity, yaw,
    pitch) and end at the path's final pose at rest, with the bounds of ``opt`` at every
    sample.

    The planner path is thinned as by :func:`smooth_agent` (its yaw moved by whole turns onto
    the start's branch). From rest (|v| < 1 mm/s) the start pose replaces its first waypoint
    (or comes before it, when farther than ``thin``). A moving start leaves along v: the
    spline is clamped to the tangent (v/|v|, yaw_rate/|v|, 0) at s = 0 and TOPPRA starts
    from the path velocity sd_start = |v|, so position and velocity are continuous at the
    start; the yaw rate too where |yaw_rate|/|v| <= 10 rad/m (else the yaw starts turning
    from 0 rad/s) and TOPPRA can keep the yaw-rate bound on the rest of the path from it
    (else it starts lower, see _sampled_moving). The path from the start (see _blend) goes
    straight along v for 1.25 stopping distances (v^2 / 2a, at least 3 ``thin``: room to
    slow down on before a turn; in theory always enough, it can stop on it), then on a
    Bezier curve tangent to v into the planner path two stopping distances further along
    it; where TOPPRA still finds that infeasible, leads of 2.5, 5 and 10 stopping distances
    are tried (the lead is where the old references were heading anyway, so it costs little
    when the new path goes on ahead and is needed when it turns away or back).
    The acceleration may jump at the start (within the bound: from the old
    references' to TOPPRA's). The result's start is t[0].
    Raises ParameterizationError (a CovplanError) when no attempt is feasible.
    """
    W, keep, _, _ = _waypoints(P, U, opt)
    w0 = np.array([*np.asarray(start.position, dtype=np.float64), start.yaw, start.pitch])
    # A start away from the path's first waypoint (a vehicle that went on along its old
    # references after the path was planned) joins the path at its nearest waypoint among
    # the first ones (within twice that distance along the path), not back at its start.
    gap = float(np.linalg.norm(W[0, :3] - w0[:3]))
    if gap > opt.thin and len(W) > 1:
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(W[:, :3], axis=0),
                                                               axis=1))])
        near = np.flatnonzero(arc <= 2 * gap + opt.thin)
        W = W[int(near[np.argmin(np.linalg.norm(W[near, :3] - w0[:3], axis=1))]):]
    W[:, 3] += np.round((start.yaw - W[0, 3]) / (2 * np.pi)) * 2 * np.pi
    v = np.asarray(start.velocity, dtype=np.float64)
    speed = float(np.linalg.norm(v))
    result = None
    if speed < AT_REST:
        if (np.linalg.norm(W[0, :3] - w0[:3]) < opt.thin and abs(W[0, 3] - w0[3]) < opt.thin_angle
                and abs(W[0, 4] - w0[4]) < opt.thin_angle):
            W[0] = w0
        else:
            W = np.vstack([w0, W])
        if len(W) < 2:  # never moves: a hold
            z3 = np.zeros((1, 3))
            return AgentTrajectory(name, float(t[0]), 0.0, 0.0, 0.0, 1, np.zeros(1),
                                   W[:1, :3].copy(), z3, z3.copy(), W[:1, 3].copy(), np.zeros(1),
                                   W[:1, 4].copy(), 0.0, True)
        result = _sampled(name, W, opt)
        tangent, sd0 = None, 0.0
    else:
        sd0 = min(speed, opt.speed * (1 - SPEED_ROOM))
        slope = start.yaw_rate / speed
        slope = slope if abs(slope) <= MAX_YAW_SLOPE else 0.0
        lim = opt.yaw_rate * (1 - 1e-6) / sd0
        slope = float(np.clip(slope, -lim, lim))
        tangent = np.array([*(v / speed), slope, 0.0])
        stop = max(3 * opt.thin, speed**2 / (2 * opt.accel))
        for k in range(BLENDS):
            lead = 1.25 * stop * 2**k
            Wk = _blend(w0, v / speed, slope, W, lead, lead + 2 * stop, opt.thin)
            try:
                result = _sampled_moving(Wk, opt, tangent, sd0)
                break
            except ParameterizationError:
                continue
    if result is None:
        raise ParameterizationError(
            f"agent '{name}': TOPPRA found no time-parameterization from its current motion "
            f"({speed:.3g} m/s) along its new path ({len(W)} waypoints) under speed "
            f"{opt.speed:g} m/s, accel {opt.accel:g} m/s^2, yaw rate {opt.yaw_rate:g} rad/s")
    ts, q, qd, qdd = result
    if tangent is None:
        qd[0] = 0.0
    else:
        qd[0, :3], qd[0, 4] = v, 0.0  # qd[0, 3]: the start's yaw rate as continued
    length = float(np.sum(np.linalg.norm(np.diff(q[:, :3], axis=0), axis=1)))
    return AgentTrajectory(
        name, float(t[0]), 0.0, float(ts[-1]), length, len(keep), ts, q[:, :3].copy(),
        qd[:, :3].copy(), qdd[:, :3].copy(), q[:, 3].copy(), qd[:, 3].copy(), q[:, 4].copy(),
        _deviation(q[:, :3], np.vstack([w0[None, :3], P])), False)


def mission_clock(agents: list[AgentTrajectory], rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample times (T,) of the common clock and positions (T, N, 3): each agent holds its
    start pose before departure and its final pose after arrival."""
    end = max(a.start + a.delay + a.duration for a in agents)
    n = int(round(end * rate)) + 1
    tc = np.arange(n) / rate
    pos = np.empty((n, len(agents), 3))
    for i, a in enumerate(agents):
        pos[:, i] = _track(a, tc, rate)
    return tc, pos


def _track(a: AgentTrajectory, tc: np.ndarray, rate: float) -> np.ndarray:
    """Agent a's positions (T, 3) on the clock tc, holding its end poses outside its flight."""
    k = np.round((tc - a.start - a.delay) * rate).astype(np.int64)
    return a.position[np.clip(k, 0, len(a.t) - 1)]


def _in_air(a: AgentTrajectory, tc: np.ndarray, leaver: bool) -> np.ndarray:
    """(T,) bool: when agent a is in the air (a joiner from its departure, a leaver until its
    trajectory ends)."""
    act = np.ones(len(tc), dtype=bool)
    if a.start > 0:
        act &= tc >= a.start + a.delay - 1e-9
    if leaver:
        act &= tc <= a.start + a.delay + a.duration + 1e-9
    return act


def closest_pair(tc: np.ndarray, pos: np.ndarray, names: list[str], active: np.ndarray,
                 below: float = 0.0, progress: Callable[[float], None] | None = None
                 ) -> tuple[float, tuple[str, str] | None, float, tuple[int, int] | None,
                            set[tuple[int, int]]]:
    """The smallest distance between two agents on the common clock: d, names, t, indices;
    and every pair that comes closer than ``below`` at some sample.

    ``active`` (T, N) says when an agent is in the air. One k-d tree per time sample over
    the agents in the air: each sample costs O(N log N), not the N^2 of every pair."""
    best, pair, when, idx = np.inf, None, 0.0, None
    close: set[tuple[int, int]] = set()
    n_t = len(tc)
    for k in range(n_t):
        ids = np.flatnonzero(active[k])
        if len(ids) < 2:
            continue
        pts = pos[k, ids]
        tree = cKDTree(pts)
        d, j = tree.query(pts, k=2)
        q = int(np.argmin(d[:, 1]))
        if d[q, 1] < best:
            a, b = sorted((int(ids[q]), int(ids[j[q, 1]])))
            best, pair, when, idx = float(d[q, 1]), (names[a], names[b]), float(tc[k]), (a, b)
        if below > 0 and d[q, 1] < below:
            for u, v in tree.query_pairs(below):
                close.add((min(int(ids[u]), int(ids[v])), max(int(ids[u]), int(ids[v]))))
        if progress is not None and k % 2000 == 0:
            progress(k / n_t)
    return best, pair, when, idx, close


def _pair_min(agents: list[AgentTrajectory], a: int, b: int, rate: float,
              leavers: set[str]) -> tuple[float, float]:
    """Smallest distance between agents a and b on their own stretch of the common clock,
    and when."""
    A, B = agents[a], agents[b]
    end = max(A.start + A.delay + A.duration, B.start + B.delay + B.duration)
    tc = np.arange(int(round(end * rate)) + 1) / rate
    both = _in_air(A, tc, A.name in leavers) & _in_air(B, tc, B.name in leavers)
    if not both.any():
        return np.inf, 0.0
    d = np.linalg.norm(_track(A, tc[both], rate) - _track(B, tc[both], rate), axis=1)
    k = int(np.argmin(d))
    return float(d[k]), float(tc[both][k])


def _against_all(agents: list[AgentTrajectory], w: int, rate: float, leavers: set[str],
                 below: float) -> set[tuple[int, int]]:
    """The pairs of agent w with any other that come closer than ``below``: O(N T)."""
    tc, pos = mission_clock(agents, rate)
    act = np.column_stack([_in_air(a, tc, a.name in leavers) for a in agents])
    d = np.linalg.norm(pos - pos[:, w:w + 1], axis=2)  # (T, N)
    d[:, w] = np.inf
    d[~(act & act[:, w:w + 1])] = np.inf
    hit = np.flatnonzero(d.min(axis=0) < below)
    return {(min(w, int(o)), max(w, int(o))) for o in hit}


def plan_closest_pair(names: list[str],
                      paths: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                      leavers: set[str]) -> tuple[float, tuple[str, str], float]:
    """The plan's own closest approach of two agents at the instants both have a pose:
    (distance m, pair, t s); (inf, ("", ""), nan) with fewer than two agents. Times match
    to 0.1 ms (paths.csv rounds t to 0.1 ms)."""
    best: tuple[float, tuple[str, str], float] = (np.inf, ("", ""), float("nan"))
    have = [n for n in names if n in paths]
    keys = {n: np.round(paths[n][0] * 1e4).astype(np.int64) for n in have}
    for a_i, a in enumerate(have):
        for b in have[a_i + 1:]:
            common, ia, ib = np.intersect1d(keys[a], keys[b], return_indices=True)
            if not len(common):
                continue
            d = np.linalg.norm(paths[a][1][ia] - paths[b][1][ib], axis=1)
            k = int(np.argmin(d))
            if d[k] < best[0]:
                best = (float(d[k]), (a, b), float(common[k]) / 1e4)
    return best


def smooth(names: list[str], paths: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
           leavers: set[str], rho: float, plan_min_separation: float,
           opt: SmoothOptions, progress: Progress | None = None) -> SmoothResult:
    """Smooth every agent's path and keep the fleet apart on one clock (see module doc).

    names: agents in plan order; paths: planner flow per agent (t, P, U); leavers: agents
    that leave mid-mission (in the air only until their trajectory ends); a joining agent
    (path starting after 0) is in the air from its departure. progress(text, fraction) is
    called per agent and along the separation checks.

    The separation check takes one k-d tree per sample of the common clock; a conflict is
    resolved by a departure delay searched on that pair alone, then only the delayed
    agent's pairs are checked again; one last full check gives the closest pair.
    """
    t0 = time.perf_counter()
    agents = []
    todo = [n for n in names if n in paths]
    for k, name in enumerate(todo):
        if progress:
            progress(f"TOPPRA for {name} ({k + 1}/{len(todo)})", 0.7 * k / max(len(todo), 1))
        t, P, U = paths[name]
        agents.append(smooth_agent(name, t, P, U, opt))
    # The fleet is held to rho, never less (a plan whose own paths come closer is retimed by
    # the departure delays below where that helps, and fails naming the pair and the time
    # where it does not, e.g. two agents starting at one point).
    required = rho
    notes: list[str] = []
    if plan_min_separation < rho:  # (the pair is looked up only then: it costs N^2 paths)
        d_plan, pair_plan, t_plan = plan_closest_pair(names, paths, leavers)
        d, (a, b), when = (d_plan, pair_plan, t_plan) if d_plan <= plan_min_separation else \
            (plan_min_separation, ("", ""), float("nan"))
        who = f" ({a}-{b} at t={when:.2f} s)" if a else ""
        notes.append(f"the plan itself brings agents {d:.3f} m apart{who}, under rho={rho:g} m: "
                     "the smoothed fleet is still held to rho")
    anames = [a.name for a in agents]

    def active_mask(tc: np.ndarray) -> np.ndarray:
        return np.column_stack([_in_air(a, tc, a.name in leavers) for a in agents])

    def check(share: float, base: float) -> tuple:
        tc, pos = mission_clock(agents, opt.rate)
        tick = None
        if progress:
            def tick(f: float) -> None:
                progress("separation on the mission clock", base + share * f)
        return closest_pair(tc, pos, anames, active_mask(tc), required, tick)

    d, pair, when, idx, close = check(0.15, 0.7)
    resolved = 0
    while close and required > 0:
        a, b = min(close)
        close.discard((a, b))
        d_ab, t_ab = _pair_min(agents, a, b, opt.rate, leavers)
        if d_ab >= required:
            continue
        if progress:
            progress(f"resolving {anames[a]}-{anames[b]} ({d_ab:.2f} m at t={t_ab:.1f} s)", 0.85)
        best = None
        for who in (b, a):  # delay the later-listed agent first, then the other
            base = agents[who].delay
            for k in range(1, int(opt.max_delay / opt.delay_step) + 1):
                agents[who].delay = base + k * opt.delay_step
                if _pair_min(agents, a, b, opt.rate, leavers)[0] >= required:
                    best = (who, agents[who].delay)
                    break
            if best is not None:
                break
            agents[who].delay = base
        resolved += 1
        if best is None or resolved > 4 * len(agents):
            raise InputError(f"agents '{anames[a]}' and '{anames[b]}' come {d_ab:.3f} m apart "
                             f"at t={t_ab:.2f} s on the mission clock, under {required:.3g} m, "
                             f"and no departure delay up to {opt.max_delay:g} s keeps them apart")
        notes.append(f"delayed {agents[best[0]].name} by {best[1]:g} s: {anames[a]} and "
                     f"{anames[b]} came {d_ab:.3f} m apart at t={t_ab:.2f} s")
        close |= _against_all(agents, best[0], opt.rate, leavers, required)
    if resolved:
        d, pair, when, idx, _ = check(0.15, 0.85)
    return SmoothResult(agents, opt.rate, rho, required, d, pair, when, notes,
                        time.perf_counter() - t0)
