"""``covplan smooth``: converged plan paths -> flyable references on one mission clock.

Per agent: thin the planner's dense flow into waypoints (keep the start and the final pose
exactly), heading yaw = atan2(u_y, u_x) unwrapped (held while the camera looks straight up
or down), camera pitch = asin(u_z); time-parameterize with TOPPRA (speed norm, acceleration
norm and yaw rate bounded, at rest at both ends); sample at ``rate`` Hz.

Then every agent is put on one mission clock (an agent departs at its planner start time,
0 or its join time) and the distance between every pair is checked along it. The separation
required is rho, to within SEPARATION_TOL (1 % of rho: what the planner's soft collision
term holds), also when the plan's own paths come closer. Where independent retiming brings
a pair closer (``sync``): in auto, when the plan itself keeps rho, the agents whose paths
interact are retimed with one common time map (smooth_team), which keeps the plan's own
separations by construction; with never (or a plan that does not keep rho) a departure is
delayed instead, and if no delay up to ``max_delay`` resolves it, the error names the pair
and the time; always retimes the whole team on one map.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import Akima1DInterpolator
from scipy.spatial import cKDTree

from covplan.errors import InputError
from covplan.mission import Smooth
from covplan.mission.smooth import SYNC
from covplan.smooth._toppra import ParameterizationError, parameterize, parameterize_rows

Progress = Callable[[str, float], None]  # (what, fraction done in [0, 1])


# Share of rho by which a separation may fall short of rho and still keep it. The planner's
# collision term (9) is a soft barrier: where an agent's coverage gradient per landmark
# exceeds 2 / rho^3 it accepts steps a little inside rho, and crowded plans hold pairs at rho
# to within a few millimetres (0.4974 m of 0.5 m among 200 agents round the tower; 0.49994 m
# on the 32-agent ring). smooth requires rho (1 - SEPARATION_TOL) and report's safety
# verdict fails under it.
SEPARATION_TOL = 0.01


def required_separation(rho: float, tolerance: float = SEPARATION_TOL) -> float:
    """The least separation, m, that keeps rho (m) to within ``tolerance`` (share of rho)."""
    return max(rho * (1.0 - tolerance), 0.0)


@dataclass(frozen=True)
class SmoothOptions:
    """speed: m/s, bound on the speed norm. accel: m/s^2, bound on the acceleration norm.
    yaw_rate: rad/s. rate: Hz, sampling of the references. thin: m, drop planner samples
    closer than this to the last kept one. thin_angle: rad, but keep one whenever yaw or
    pitch turned this much. corner_passes: smoothing passes that round the planner's sharp
    turns (see round_corners). max_delay: s, the longest departure delay tried to keep the fleet
    apart. delay_step: s, the delay increment. sync: auto | always | never, how the team is
    put on one clock: never retimes each agent on its own (departure delays keep pairs
    apart), always retimes the team with one common time map (see smooth_team), auto retimes
    each agent on its own unless that brings a pair under the required separation and the
    plan itself keeps it. tolerance: share of rho, a separation this much under rho still
    keeps rho (SEPARATION_TOL: the planner's collision term holds pairs at rho only so
    closely)."""

    speed: float = Smooth.speed  # the mission's smooth section holds the defaults
    accel: float = Smooth.accel
    yaw_rate: float = Smooth.yaw_rate
    rate: float = Smooth.rate
    thin: float = 0.03
    thin_angle: float = 0.05
    max_delay: float = 120.0
    delay_step: float = 0.5
    corner_passes: int = 2
    sync: str = "auto"
    tolerance: float = SEPARATION_TOL

    @classmethod
    def from_mission(cls, sm: Smooth, **overrides: object) -> SmoothOptions:
        return cls(**{"speed": sm.speed, "accel": sm.accel, "yaw_rate": sm.yaw_rate,
                      "rate": sm.rate, "sync": sm.sync, **overrides})  # type: ignore[arg-type]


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
    synced: list[str] = field(default_factory=list)  # agents retimed on one time map
    sync_reason: str = ""  # why auto chose sync (the pair independent retiming brought close)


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


SYNC_MODES = SYNC
FACETS = 12  # sides of the polygon inscribed in the acceleration disc of one agent (sync)
SYNC_GRID = 4000  # most gridpoints of the team's TOPPRA problem (plan times), before
REFINE = 3  # rounds of grid refinement where samples exceed a bound
# Caps on s'^2 (plan seconds per mission second, squared) tried in turn: where every agent
# is nearly still the plan may run 100 times faster than the mission clock, not more
X_CAPS = (1e4, 1e3, 1e2)


@dataclass(frozen=True)
class _TeamPath:
    """One agent's planner path as a function of plan time: knots t (K,) s, poses Q (K, 5)
    (x, y, z m, yaw, pitch rad), positions P (K, 3) and the C1 piecewise cubic through them
    (None: never moves). Akima's (modified) interpolant, not a C2 spline: where the
    collision term kicks a pair apart in one step, a C2 spline overshoots by a millimetre
    (closer than the plan had them); makima stays within 0.1 mm of the records' polyline."""

    name: str
    t: np.ndarray
    Q: np.ndarray
    P: np.ndarray
    spline: Akima1DInterpolator | None

    def at(self, s: np.ndarray, sd: np.ndarray, sdd: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, q', q'' (T, 5) in mission time for plan times s (T,) with their first and
        second mission-time derivatives sd, sdd (T,); held at its ends outside its span."""
        inside = (s >= self.t[0]) & (s <= self.t[-1])
        sc = np.clip(s, self.t[0], self.t[-1])
        if self.spline is None:
            return np.repeat(self.Q[:1], len(s), axis=0), np.zeros((len(s), 5)), \
                np.zeros((len(s), 5))
        q = self.spline(sc)
        d1, d2 = self.spline(sc, 1), self.spline(sc, 2)
        qd = d1 * sd[:, None]
        qdd = d2 * (sd**2)[:, None] + d1 * sdd[:, None]
        qd[~inside] = 0.0
        qdd[~inside] = 0.0
        return q, qd, qdd


def _team_paths(todo: list[str], paths: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                opt: SmoothOptions) -> list[_TeamPath]:
    out = []
    for name in todo:
        t, P, U = paths[name]
        last = np.concatenate([np.diff(t) > 0, [True]])  # a repeated record: keep the last
        t, P, U = t[last], P[last], U[last]
        yaw, pitch = yaw_pitch(U)
        Q = np.column_stack([P, yaw, pitch])
        still = len(thin_path(P, yaw, pitch, opt.thin, opt.thin_angle)) < 2
        spline = None if still or len(t) < 2 else Akima1DInterpolator(t, Q, axis=0,
                                                                      method="makima")
        out.append(_TeamPath(name, t, Q, P, spline))
    return out


def _team_problem(team: list[_TeamPath], opt: SmoothOptions, extra: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """TOPPRA's problem for one common time map s(t) (s: plan time): gridpoints (G,), rows
    (G, k, 2) and bounds (G, k) of every moving agent's acceleration polygon, xmax (G,) from
    every agent's speed and yaw rate (0 where an agent joins or leaves: the team is at rest
    then, so that the joiner starts and the leaver ends at rest). ``extra``: plan times
    added to the grid (refinement where samples between gridpoints exceeded a bound)."""
    times = np.unique(np.concatenate([p.t for p in team]))
    t0, t1 = times[0], times[-1]
    events = np.unique([x for p in team if p.spline is not None for x in (p.t[0], p.t[-1])
                        if t0 < x < t1])
    if len(times) > SYNC_GRID:
        times = times[np.unique(np.linspace(0, len(times) - 1, SYNC_GRID).round().astype(int))]
    grid = np.unique(np.concatenate([times, events, extra]))
    # the team rests at each event: a gridpoint on either side of it keeps two rests apart
    k = np.searchsorted(grid, events)
    grid = np.unique(np.concatenate([grid, 0.5 * (grid[k] + grid[np.maximum(k - 1, 0)]),
                                     0.5 * (grid[k] + grid[np.minimum(k + 1, len(grid) - 1)])]))
    moving = [p for p in team if p.spline is not None]
    G = len(grid)
    th = np.arange(FACETS) * (2 * np.pi / FACETS)
    c, sn = np.cos(th), np.sin(th)
    mF = max(len(moving), 1) * FACETS
    right = np.zeros((G, mF, 2))  # rows with q'' just after each gridpoint
    left = np.zeros((G, mF, 2))  # and just before it (the interpolant is C1: q'' jumps)
    xmax = np.full(G, 1e12)
    eps = 1e-9 * max(float(t1 - t0), 1.0)
    for j, p in enumerate(moving):
        act = (grid >= p.t[0]) & (grid <= p.t[-1])
        g = grid[act]
        d1 = p.spline(g, 1)  # type: ignore[misc]
        v = np.linalg.norm(d1[:, :3], axis=1)
        e1 = np.where(v[:, None] > 1e-12, d1[:, :3] / np.maximum(v, 1e-300)[:, None], 0.0)
        for rows, off in ((left, -eps), (right, eps)):
            d2 = p.spline(np.clip(g + off, p.t[0], p.t[-1]), 2)[:, :3]  # type: ignore[misc]
            h = np.einsum("ij,ij->i", d2, e1)
            w = np.linalg.norm(d2 - h[:, None] * e1, axis=1)
            # acceleration = e1 (|q'| u + h x) + e2 (w x): inside the disc of radius accel
            blk = np.empty((len(g), FACETS, 2))
            blk[:, :, 0] = v[:, None] * c[None]
            blk[:, :, 1] = h[:, None] * c[None] + w[:, None] * sn[None]
            rows[act, j * FACETS:(j + 1) * FACETS] = blk
        with np.errstate(divide="ignore", over="ignore"):
            xs = np.minimum(np.where(v > 1e-9, opt.speed**2 / v**2, np.inf),
                            np.where(np.abs(d1[:, 3]) > 1e-9, opt.yaw_rate**2 / d1[:, 3]**2,
                                     np.inf))
        xmax[act] = np.minimum(xmax[act], xs)
    xmax[np.isin(grid, events)] = 0.0
    # TOPPRA's u = s'' holds from gridpoint i to i+1, where x = x_i + 2 (s_i+1 - s_i) u:
    # the segment's rows are those at its start (q'' after it) and, in (u, x_i), those at
    # its end (q'' before it), so that the acceleration is bounded at both ends of each
    # segment (TOPPRA's "interpolation" discretization, built here in two columns).
    rows = np.zeros((G, 2 * mF + 1, 2))
    rows[:, :mF] = right
    ds = np.diff(grid)[:, None]
    rows[:-1, mF:2 * mF, 0] = left[1:, :, 0] + 2 * ds * left[1:, :, 1]
    rows[:-1, mF:2 * mF, 1] = left[1:, :, 1]
    rows[-1, mF:2 * mF] = left[-1]
    bound = np.full(rows.shape[:2], opt.accel * np.cos(np.pi / FACETS))
    # speed and yaw rate at each segment's middle too, x there = x_i + (s_i+1 - s_i) u: a
    # heading that swings half a turn between two records (a view through the vertical)
    # peaks between the gridpoints
    mids = 0.5 * (grid[:-1] + grid[1:])
    xmid = np.full(G - 1, X_CAPS[0])
    for p in moving:
        act = (mids >= p.t[0]) & (mids <= p.t[-1])
        d1 = p.spline(mids[act], 1)  # type: ignore[misc]
        v2, w2 = np.sum(d1[:, :3] ** 2, axis=1), d1[:, 3] ** 2
        with np.errstate(divide="ignore", over="ignore"):
            xs = np.minimum(np.where(v2 > 1e-18, opt.speed**2 / v2, np.inf),
                            np.where(w2 > 1e-18, opt.yaw_rate**2 / w2, np.inf))
        xmid[act] = np.minimum(xmid[act], xs)
    rows[:-1, -1, 0], rows[:-1, -1, 1] = ds[:, 0], 1.0
    bound[:-1, -1] = xmid
    bound[-1, -1] = 1.0  # (no segment after the last gridpoint: 0 <= 1)
    return grid, rows, bound, xmax


def _time_map(grid: np.ndarray, sd: np.ndarray) -> Callable[[np.ndarray],
                                                            tuple[np.ndarray, ...]]:
    """s(t), s'(t), s''(t) (plan time and its derivatives at mission times t (T,)) and the
    mission time of each gridpoint, from the path velocities sd (G,) at the gridpoints
    (s'' constant between gridpoints)."""
    ds = np.diff(grid)
    x = sd**2
    u = (x[1:] - x[:-1]) / (2 * ds)
    dt = 2 * ds / np.maximum(sd[:-1] + sd[1:], 1e-300)
    tg = np.concatenate([[0.0], np.cumsum(dt)])

    def at(t: np.ndarray) -> tuple[np.ndarray, ...]:
        k = np.clip(np.searchsorted(tg, t, side="right") - 1, 0, len(grid) - 2)
        tau = np.clip(t - tg[k], 0.0, dt[k])
        s = grid[k] + sd[k] * tau + 0.5 * u[k] * tau**2
        sdot = sd[k] + u[k] * tau
        sdd = u[k].copy()
        end = t >= tg[-1]
        s[end], sdot[end], sdd[end] = grid[-1], 0.0, 0.0
        return np.minimum(s, grid[-1]), np.maximum(sdot, 0.0), sdd, tg

    return at


def smooth_team(todo: list[str], paths: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                opt: SmoothOptions) -> list[AgentTrajectory]:
    """Retime the whole team with one common monotone time map (``smooth.sync``).

    Every agent follows its planner path as a function of plan time, a C1 piecewise cubic
    through its records (exact at each); one TOPPRA problem finds the fastest plan time s(t) of the
    mission clock, from rest to rest, under every moving agent's speed, acceleration and
    yaw-rate bounds (the slowest agent sets the pace wherever it moves). At every mission
    instant every agent is where the plan had it at the one plan time s(t), so every
    distance between agents is one the plan had (to the spline's interpolation between
    records). The team comes to rest where an agent joins or leaves. Between TOPPRA's
    gridpoints the samples may exceed a bound by a hair: the map is then slowed uniformly by
    the worst ratio until every bound holds (as for one agent)."""
    team = _team_paths(todo, paths, opt)
    extra = np.zeros(0)
    for _ in range(REFINE + 1):
        grid, rows, bound, xmax = _team_problem(team, opt, extra)
        sd = None
        for cap in X_CAPS:  # TOPPRA's 2-D programs lose their footing on huge s'^2 bounds
            try:
                sd = parameterize_rows(grid, rows, bound, np.minimum(xmax, cap))
                break
            except ParameterizationError:
                continue
        if sd is None:
            raise InputError(f"smooth.sync: TOPPRA found no common time map for the team of "
                             f"{len(team)} agents under speed {opt.speed:g} m/s, accel "
                             f"{opt.accel:g} m/s^2, yaw rate {opt.yaw_rate:g} rad/s")
        smap = _time_map(grid, sd)
        tg = smap(np.zeros(1))[3]
        # where a sample between gridpoints exceeds a bound by over 2 %, the segments round
        # it get their midpoints as gridpoints, and TOPPRA runs again (a finer grid there,
        # not a slower team)
        tc = np.arange(int(np.ceil(tg[-1] * opt.rate - 1e-9)) + 1) / opt.rate
        s, sdot, sdd, _ = smap(tc)
        over = np.zeros(len(tc), dtype=bool)
        for p in team:
            _, qd, qdd = p.at(s, sdot, sdd)
            over |= ((np.linalg.norm(qd[:, :3], axis=1) > 1.02 * opt.speed)
                     | (np.abs(qd[:, 3]) > 1.02 * opt.yaw_rate)
                     | (np.linalg.norm(qdd[:, :3], axis=1) > 1.02 * opt.accel))
        if not over.any():
            break
        k = np.clip(np.searchsorted(grid, s[over], side="right") - 1, 0, len(grid) - 2)
        k = np.unique(np.concatenate([k - 1, k, k + 1]).clip(0, len(grid) - 2))
        extra = np.concatenate([extra, 0.5 * (grid[k] + grid[k + 1])])
    ratio = 1.0
    for _ in range(8):
        n = int(np.ceil(tg[-1] * ratio * opt.rate - 1e-9)) + 1
        tc = np.arange(n) / opt.rate
        s, sdot, sdd, _ = smap(tc / ratio)
        sdot, sdd = sdot / ratio, sdd / ratio**2
        sampled = [p.at(s, sdot, sdd) for p in team]
        worst = max((_worst_ratio(qd, qdd, opt) for _, qd, qdd in sampled), default=0.0)
        if worst <= 1.0:
            break
        ratio *= worst * (1 + 1e-6)
    out = []
    for p, (q, qd, qdd) in zip(team, sampled, strict=True):
        if p.spline is None:
            z3 = np.zeros((1, 3))
            out.append(AgentTrajectory(p.name, float(p.t[0]), 0.0, 0.0, 0.0, 1, np.zeros(1),
                                       p.Q[:1, :3].copy(), z3, z3.copy(), p.Q[:1, 3].copy(),
                                       np.zeros(1), p.Q[:1, 4].copy(), 0.0, True))
            continue
        # its span on the mission clock: from its first record's instant to its last's
        k0 = int(np.floor(np.interp(p.t[0], grid, tg) * ratio * opt.rate + 1e-9))
        k1 = min(int(np.ceil(np.interp(p.t[-1], grid, tg) * ratio * opt.rate - 1e-9)), n - 1)
        sl = slice(k0, k1 + 1)
        pos, vel, acc = q[sl, :3].copy(), qd[sl, :3].copy(), qdd[sl, :3].copy()
        yaw, yr, pitch = q[sl, 3].copy(), qd[sl, 3].copy(), q[sl, 4].copy()
        pos[0], vel[0], yaw[0], yr[0], pitch[0] = p.Q[0, :3], 0.0, p.Q[0, 3], 0.0, p.Q[0, 4]
        pos[-1], vel[-1], acc[-1] = p.Q[-1, :3], 0.0, 0.0
        yaw[-1], yr[-1], pitch[-1] = p.Q[-1, 3], 0.0, p.Q[-1, 4]
        ts = np.arange(k1 - k0 + 1) / opt.rate
        length = float(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1)))
        out.append(AgentTrajectory(p.name, k0 / opt.rate, 0.0, float(ts[-1]), length, len(p.t),
                                   ts, pos, vel, acc, yaw, yr, pitch, _deviation(pos, p.P),
                                   False))
    return out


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


def plan_min_pair(names: list[str], paths: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                  leavers: set[str]) -> tuple[float, tuple[str, str] | None, float]:
    """The plan's own closest approach of two agents: (distance m, pair, t s) over every
    record time of the plan (to 0.1 ms), each agent at its latest record then (from its
    first record on; a leaver until its last), so that an agent resting at its last pose
    counts there; one k-d tree per record time, O(T N log N)."""
    have = [n for n in names if n in paths]
    if len(have) < 2:
        return np.inf, None, float("nan")
    keys = {n: np.round(paths[n][0] * 1e4).astype(np.int64) for n in have}
    times = np.unique(np.concatenate(list(keys.values())))
    pos = np.full((len(times), len(have), 3), np.nan)
    for k, n in enumerate(have):
        kk = keys[n]
        on = times >= kk[0]
        if n in leavers:
            on &= times <= kk[-1]
        j = np.searchsorted(kk, times[on], side="right") - 1
        pos[on, k] = paths[n][1][j]
    best: tuple[float, tuple[str, str] | None, float] = (np.inf, None, float("nan"))
    for r in range(len(times)):
        ids = np.flatnonzero(~np.isnan(pos[r, :, 0]))
        if len(ids) < 2:
            continue
        d, j = cKDTree(pos[r, ids]).query(pos[r, ids], k=2)
        q = int(np.argmin(d[:, 1]))
        if d[q, 1] < best[0]:
            a, b = sorted((int(ids[q]), int(ids[j[q, 1]])))
            best = (float(d[q, 1]), (have[a], have[b]), float(times[r]) / 1e4)
    return best


def smooth(names: list[str], paths: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
           leavers: set[str], rho: float, plan_min_separation: float,
           opt: SmoothOptions, progress: Progress | None = None) -> SmoothResult:
    """Smooth every agent's path and keep the fleet apart on one clock (see module doc).

    names: agents in plan order; paths: planner flow per agent (t, P, U); leavers: agents
    that leave mid-mission (in the air only until their trajectory ends); a joining agent
    (path starting after 0) is in the air from its departure. progress(text, fraction) is
    called per agent and along the separation checks.

    The required separation is rho (1 - ``opt.tolerance``). The plan keeps rho when its own
    closest approach is at least that. With ``opt.sync`` never (and in auto where the plan
    does not keep rho), each agent is retimed on its own; the separation check takes one k-d
    tree per sample of the common clock; a conflict is resolved by a departure delay
    searched on that pair alone, then only the delayed agent's pairs are checked again; one
    last full check gives the closest pair. With always, or in auto where independent
    retiming brings a pair under the required separation and the plan keeps rho, the team
    is retimed with one common time map (smooth_team), which keeps the plan's separations.
    """
    if opt.sync not in SYNC_MODES:
        raise InputError(f"smooth.sync: expected one of {', '.join(SYNC_MODES)}, got "
                         f"{opt.sync!r}")
    t0 = time.perf_counter()
    todo = [n for n in names if n in paths]
    required = required_separation(rho, opt.tolerance)
    keeps = plan_min_separation >= required
    notes: list[str] = []
    if not keeps:  # (the pair is looked up only then: it costs N^2 paths)
        d_plan, pair_plan, t_plan = plan_closest_pair(names, paths, leavers)
        d, (a, b), when = (d_plan, pair_plan, t_plan) if d_plan <= plan_min_separation else \
            (plan_min_separation, ("", ""), float("nan"))
        who = f" ({a}-{b} at t={when:.2f} s)" if a else ""
        notes.append(f"the plan itself brings agents {d:.3f} m apart{who}, under rho={rho:g} m: "
                     "the smoothed fleet is still held to rho")

    def team(members: list[str], share: float) -> list[AgentTrajectory]:
        if progress:
            progress(f"TOPPRA for {len(members)} agents on one time map", share)
        return smooth_team(members, paths, opt)

    synced: list[str] = []
    if opt.sync == "always":
        agents, synced = team(todo, 0.0), list(todo)
    else:
        agents = []
        for k, name in enumerate(todo):
            if progress:
                progress(f"TOPPRA for {name} ({k + 1}/{len(todo)})", 0.7 * k / max(len(todo), 1))
            t, P, U = paths[name]
            agents.append(smooth_agent(name, t, P, U, opt))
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
    why = ""
    if close and opt.sync == "auto" and keeps and len(agents) > 1:
        # plan.yaml's figure, checked on the paths themselves (a plan folder may lack it)
        own = plan_min_pair(names, paths, leavers)
        keeps = own[0] >= required
        if not keeps and own[1]:
            notes.append(f"the plan itself brings agents {own[0]:.3f} m apart ({own[1][0]}-"
                         f"{own[1][1]} at t={own[2]:.2f} s), under rho={rho:g} m: the smoothed "
                         "fleet is still held to rho")
    if close and opt.sync == "auto" and keeps and len(agents) > 1:
        # Where independent retiming brings agents together, they (and then every agent
        # that the retimed group comes too close to) share one time map: within the group
        # the plan's separations hold by construction; the rest keep their own timing.
        why = (f"retimed on its own, each agent's path brings {pair[0]} and {pair[1]} {d:.3f} m "
               f"apart at t={when:.2f} s, under {required:.4g} m; the plan keeps rho, so the "
               "agents whose paths interact are retimed with one common time map")
        group: set[int] = set()
        while close:
            new = {k for ab in close for k in ab} - group
            if not new:
                break  # a pair within the group: reported below
            group |= new
            synced = [anames[k] for k in sorted(group)]
            retimed = dict(zip(synced, team(synced, 0.85), strict=True))
            agents = [retimed.get(a.name, a) for a in agents]
            d, pair, when, idx, close = check(0.1, 0.9)
    if synced:
        if close:
            own = "" if keeps else " (the plan itself brings agents that close)"
            raise InputError(f"agents '{pair[0]}' and '{pair[1]}' come {d:.3f} m apart at "
                             f"t={when:.2f} s on the mission clock with smooth.sync, under "
                             f"{rho:g} m (rho, to {opt.tolerance:.0%}: {required:.4g} m){own}")
        return SmoothResult(agents, opt.rate, rho, required, d, pair, when, notes,
                            time.perf_counter() - t0, synced, why)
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
            hint = "" if opt.sync != "never" or not keeps else \
                " (smooth.sync: auto or always retimes the team on one time map)"
            raise InputError(f"agents '{anames[a]}' and '{anames[b]}' come {d_ab:.3f} m apart "
                             f"at t={t_ab:.2f} s on the mission clock, under {rho:g} m (rho, to "
                             f"{opt.tolerance:.0%}: {required:.4g} m), and no departure delay "
                             f"up to {opt.max_delay:g} s keeps them apart{hint}")
        notes.append(f"delayed {agents[best[0]].name} by {best[1]:g} s: {anames[a]} and "
                     f"{anames[b]} came {d_ab:.3f} m apart at t={t_ab:.2f} s")
        close |= _against_all(agents, best[0], opt.rate, leavers, required)
    if resolved:
        d, pair, when, idx, _ = check(0.15, 0.85)
    return SmoothResult(agents, opt.rate, rho, required, d, pair, when, notes,
                        time.perf_counter() - t0, synced, why)
