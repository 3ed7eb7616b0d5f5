"""In-flight reconfiguration: a vehicle leaves or joins, the team re-plans and flies on.

The numerical core of issue 16 (no MAVLink here: covplan.fly.reconfigure calls it, in the
worker process of covplan.fly.replan_worker).

- :func:`reconfigure`: from the team's state at the switch time (every member's pose and
  camera direction, its current references, the landmark sets), apply the leave and/or
  join exactly as the planner's events do (:func:`covplan.plan.planner.continue_plan`: a
  leaver's landmarks go to the members that see them best, a joiner starts with none), plan
  on to a new certified tessellation (bounded planner time, deterministic), smooth every
  member's new path from its CURRENT reference position and velocity (TOPPRA from a
  non-zero start velocity, :func:`covplan.smooth.smooth.smooth_from`), put them on the
  mission clock from ``t_switch`` and check the separation between every pair.
- :func:`retime`: the smoothing alone again, from later states, when the first
  ``t_switch`` was missed (the planner result is kept).

"Same state" (the offline equivalent, tests/fly/test_replan.py): a team holding the final
tessellation of ``covplan plan`` (its final poses and assignment.csv), reconfigured with a
leave of X, ends at the Cov of ``covplan plan`` of the same mission with the event
``{t: T, leave: X}`` for any T after the plan converged (the planner holds a converged
team until the event, then hands X's landmarks over from exactly those poses and sets).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from covplan.errors import CovplanError, InputError
from covplan.io.landmarks import Landmarks
from covplan.mission import Agent, Mission
from covplan.plan.folder import voronoi_section
from covplan.plan.planner import PlanResult, continue_plan
from covplan.smooth.smooth import AgentTrajectory, MovingStart, SmoothOptions, smooth_from


class ReplanError(CovplanError):
    """A reconfiguration that cannot be flown: no time-parameterization from a vehicle's
    current motion, or two new references closer than rho. The caller falls back (holds or
    aborts); the message names the vehicle(s) and the time."""


@dataclass(frozen=True)
class MemberState:
    """A vehicle of the team at the switch time (all ENU world, SI units).

    name: the vehicle (agent) name.
    position: (3,) m, where the planner starts the member. Pass the reference position at
        t_switch (deterministic; the "same state" of the offline comparison) or the measured
        one; the new references start at ``ref_position`` either way and join the path.
    velocity: (3,) m/s, measured; recorded only (the references are what stays continuous).
    direction: (3,) unit camera view direction (yaw + gimbal pitch) the planner starts from.
    ref_position: (3,) m, its current reference at t_switch: the new references start here.
    ref_velocity: (3,) m/s, ditto: the new references start with exactly this velocity.
    ref_acceleration: (3,) m/s^2, ignored (the acceleration may jump at the switch, within
        the bound).
    ref_yaw: rad, ENU (from +x towards +y), on the references' unwrapped branch: the new
        yaw starts here and stays on that branch.
    ref_yaw_rate: rad/s, continued where the path allows (see smooth_from).
    ref_pitch: rad, camera pitch reference at t_switch (None: asin(direction z)).
    """

    name: str
    position: np.ndarray
    velocity: np.ndarray
    direction: np.ndarray
    ref_position: np.ndarray
    ref_velocity: np.ndarray
    ref_acceleration: np.ndarray
    ref_yaw: float
    ref_yaw_rate: float = 0.0
    ref_pitch: float | None = None


@dataclass(frozen=True)
class ReplanOptions:
    """Tunables of a reconfiguration.

    duration: s of planner time, the cap on the continued plan (None: planner.duration);
        a team that has not converged by then flies to where it got (``converged`` False).
    speed: m/s, accel: m/s^2, yaw_rate: rad/s: bounds of the new references (None: the
        mission's smooth section). rate: Hz of the references (None: smooth.rate).
    lead: s, the lead time the fly loop gives: t_switch = t (detection) + lead, the new
        references computed meanwhile (recorded; reconfigure takes t_switch as given).
    """

    duration: float | None = None
    speed: float | None = None
    accel: float | None = None
    yaw_rate: float | None = None
    rate: float | None = None
    lead: float = 1.0

    def smoothing(self, mission: Mission, rate: float | None = None) -> SmoothOptions:
        sm = mission.smooth
        return SmoothOptions(
            speed=sm.speed if self.speed is None else self.speed,
            accel=sm.accel if self.accel is None else self.accel,
            yaw_rate=sm.yaw_rate if self.yaw_rate is None else self.yaw_rate,
            rate=rate if rate is not None else (sm.rate if self.rate is None else self.rate))


@dataclass(frozen=True)
class Reconfiguration:
    """One reconfiguration: who left or joined, when, and the team's new references.

    t: s, mission clock: when the loss/join was detected. t_switch: s, mission clock: when
    the new references take over. left, joined: names. reason: why (free text from the fly
    loop). names: the team after the event, in planner order.
    references: per member the columns of smooth.folder.Trajectories.agents: t (T,) s on the
        mission clock from t_switch, every 1/rate s, the same for every member; pos (T, 3) m,
        vel (T, 3) m/s, acc (T, 3) m/s^2, yaw (T,) rad, yaw_rate (T,) rad/s, pitch (T,) rad;
        at t_switch pos == ref_position and vel == ref_velocity; after its own arrival a
        member holds its final pose (vel, acc, yaw_rate 0).
    owners: per member, the landmark indices (sorted) it holds after re-planning.
    certificate: plan.yaml's voronoi section for the new tessellation.
    cov_before: total Cov just before the change (the leavers' landmarks included, at their
        poses in ``states``). cov_after: total Cov at the new tessellation.
    wall_s: s, re-planning wall time (planner + smoothing + separation check; a retime adds
        its own smoothing to it). min_separation: m, over the new references, every pair.
    converged: the continued plan reached a certified tessellation within the duration cap.
    plan: the continued planner result (times from the change); smooth: the bounds used;
    rho: m, the separation required.
    """

    t: float
    t_switch: float
    left: tuple[str, ...]
    joined: tuple[str, ...]
    reason: str
    names: tuple[str, ...]
    references: dict[str, dict[str, np.ndarray]]
    owners: dict[str, np.ndarray]
    certificate: dict
    cov_before: float
    cov_after: float
    wall_s: float
    min_separation: float
    converged: bool
    plan: PlanResult
    smooth: SmoothOptions
    rho: float


def _spec(mission: Mission, name: str) -> Agent:
    """The mission's agent (or event join) of that name, else one with the mission's
    footprint and camera (a spare)."""
    for a in mission.agents:
        if a.name == name:
            return a
    for e in mission.events:
        if e.join is not None and e.join.name == name:
            return e.join
    return Agent(name, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), mission.footprint, mission.camera)


def _agent(mission: Mission, s: MemberState) -> Agent:
    """The member as a planner agent at its pose; a position outside planner.bounds is put
    on the box (its references still start where it is and join the path)."""
    p = np.asarray(s.position, dtype=np.float64).reshape(3)
    u = np.asarray(s.direction, dtype=np.float64).reshape(3)
    if not (np.isfinite(p).all() and np.isfinite(u).all()) or np.linalg.norm(u) < 1e-9:
        raise InputError(f"member '{s.name}': expected a finite position and a non-zero "
                         f"direction, got {p.tolist()} and {u.tolist()}")
    b = mission.planner.bounds
    if b is not None:
        p = np.clip(p, b.min, b.max)
    return dataclasses.replace(_spec(mission, s.name), position=tuple(map(float, p)),
                               direction=tuple(map(float, u / np.linalg.norm(u))))


def _owner_array(owners: dict[str, np.ndarray], names: list[str], m: int) -> np.ndarray:
    owner = np.full(m, -1, dtype=np.int64)
    for name, idx in owners.items():
        if name not in names:
            raise InputError(f"owners: '{name}' holds landmarks but has no state (members: "
                             f"{', '.join(names)})")
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        if len(idx) and (idx.min() < 0 or idx.max() >= m):
            raise InputError(f"owners: '{name}': landmark indices outside 0..{m - 1}")
        if (owner[idx] >= 0).any() or len(np.unique(idx)) != len(idx):
            raise InputError(f"owners: '{name}': a landmark is held twice")
        owner[idx] = names.index(name)
    if (owner < 0).any():
        raise InputError(f"owners: {int((owner < 0).sum())} landmarks are held by nobody; "
                         "expected every landmark held by one member")
    return owner


def reconfigure(mission: Mission, landmarks: Landmarks, owners: dict[str, np.ndarray],
                states: list[MemberState], left: list[str], joined: list[MemberState],
                t: float, t_switch: float, rate: float, options: ReplanOptions,
                reason: str = "") -> Reconfiguration:
    """Re-plan the team for a leave and/or join; see the module docstring.

    owners: per member, the landmark indices it holds now (every landmark exactly once).
    states: every member before the change, leavers included (their last known pose: it
    counts for cov_before only). left: names leaving. joined: vehicles joining (their
    current pose; they start with no landmarks and must be at least max(1 cm, rho) from
    every member). rate: Hz of the new references (the trajectories' rate).
    Raises InputError for inconsistent input, ReplanError when the result cannot be flown.
    """
    t_wall = time.perf_counter()
    names = [s.name for s in states]
    if len(set(names)) != len(names):
        raise InputError(f"states: member names repeat: {', '.join(names)}")
    owner = _owner_array(owners, names, len(landmarks))
    team = [_agent(mission, s) for s in states]
    joins = [_agent(mission, s) for s in joined]
    res = continue_plan(mission, landmarks, team, owner, leave=list(left), join=joins,
                        duration=options.duration)
    by_name = {s.name: s for s in [*states, *joined]}
    after = [n for i, n in enumerate(res.names) if res.present[i]]
    sopt = options.smoothing(mission, rate)
    refs, sep = _references(res, after, by_name, t_switch, sopt, mission.collision.rho)
    owners_after = {n: np.flatnonzero(res.owner == res.names.index(n)) for n in after}
    return Reconfiguration(
        t=float(t), t_switch=float(t_switch), left=tuple(left),
        joined=tuple(s.name for s in joined), reason=reason, names=tuple(after),
        references=refs, owners=owners_after, certificate=voronoi_section(res),
        cov_before=float(np.nansum(res.cov_agents[0])), cov_after=float(res.total),
        wall_s=time.perf_counter() - t_wall, min_separation=sep, converged=bool(res.converged),
        plan=res, smooth=sopt, rho=float(mission.collision.rho))


def retime(r: Reconfiguration, states: list[MemberState], t_switch: float, rate: float
           ) -> Reconfiguration:
    """The same re-planned paths smoothed again from later states (``t_switch`` missed):
    every member of ``r.names`` needs a state; wall_s adds this smoothing's wall time."""
    t_wall = time.perf_counter()
    by_name = {s.name: s for s in states}
    missing = [n for n in r.names if n not in by_name]
    if missing:
        raise InputError(f"retime: no state for member(s) {', '.join(missing)}")
    sopt = dataclasses.replace(r.smooth, rate=rate)
    refs, sep = _references(r.plan, list(r.names), by_name, t_switch, sopt, r.rho)
    return dataclasses.replace(r, t_switch=float(t_switch), references=refs, min_separation=sep,
                               smooth=sopt, wall_s=r.wall_s + time.perf_counter() - t_wall)


def _references(res: PlanResult, members: list[str], states: dict[str, MemberState],
                t_switch: float, opt: SmoothOptions, rho: float
                ) -> tuple[dict[str, dict[str, np.ndarray]], float]:
    """Every member's new references on the mission clock from t_switch, and the smallest
    distance between two of them; ReplanError where one cannot be flown."""
    trajs: list[AgentTrajectory] = []
    for name in members:
        i = res.names.index(name)
        rows = res.path_present[:, i]
        s = states[name]
        pitch = s.ref_pitch
        if pitch is None:
            u = np.asarray(s.direction, dtype=np.float64)
            pitch = float(np.arcsin(np.clip(u[2] / np.linalg.norm(u), -1.0, 1.0)))
        start = MovingStart(np.asarray(s.ref_position, dtype=np.float64),
                            np.asarray(s.ref_velocity, dtype=np.float64), float(s.ref_yaw),
                            float(s.ref_yaw_rate), float(pitch))
        try:
            trajs.append(smooth_from(name, res.path_t[rows], res.path_P[rows, i],
                                     res.path_U[rows, i], start, opt))
        except CovplanError as e:
            raise ReplanError(f"re-planning: {e}") from None
    n = max(len(a.t) for a in trajs)
    tc = t_switch + np.arange(n) / opt.rate
    refs: dict[str, dict[str, np.ndarray]] = {}
    for a in trajs:
        pad = n - len(a.t)
        refs[a.name] = {"t": tc.copy(), "pos": _hold(a.position, pad, False),
                        "vel": _hold(a.velocity, pad, True),
                        "acc": _hold(a.acceleration, pad, True),
                        "yaw": _hold(a.yaw, pad, False), "yaw_rate": _hold(a.yaw_rate, pad, True),
                        "pitch": _hold(a.pitch, pad, False)}
    sep, pair, when = _closest(refs)
    if pair is not None and rho > 0 and sep < rho - 1e-9:
        raise ReplanError(f"re-planning: the new references of '{pair[0]}' and '{pair[1]}' come "
                          f"{sep:.3f} m apart at t={when:.2f} s, under rho={rho:g} m")
    return refs, sep


def _hold(x: np.ndarray, pad: int, zero: bool) -> np.ndarray:
    """x extended by ``pad`` samples: zeros (rates) or its last value (poses)."""
    tail = np.zeros((pad, *x.shape[1:])) if zero else np.repeat(x[-1:], pad, axis=0)
    return np.concatenate([x, tail])


def _closest(refs: dict[str, dict[str, np.ndarray]]) -> tuple[float, tuple[str, str] | None,
                                                              float]:
    """The smallest distance between two members' references (same clock): m, pair, t."""
    names = list(refs)
    if len(names) < 2:
        return float("inf"), None, float("nan")
    P = np.stack([refs[n]["pos"] for n in names], axis=1)  # (T, N, 3)
    best, pair, when = np.inf, None, float("nan")
    for a in range(len(names)):
        d = np.linalg.norm(P[:, a + 1:] - P[:, a:a + 1], axis=2)  # (T, N - a - 1)
        if d.size == 0:
            continue
        k = np.unravel_index(int(np.argmin(d)), d.shape)
        if d[k] < best:
            best = float(d[k])
            pair, when = (names[a], names[a + 1 + int(k[1])]), float(refs[names[a]]["t"][k[0]])
    return best, pair, when
