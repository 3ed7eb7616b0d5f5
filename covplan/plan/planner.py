"""``covplan plan``: the paper's distributed coverage algorithm (Algorithm 2), run offline.

Each agent climbs the saturated gradient of its own cov (eq. 7-8, ascent per MODEL-NOTES),
with step control so that its cov never decreases along its motion; at its own
communication instants it offers its landmarks to one partner (Algorithm 1), and a landmark
moves only on a strict improvement of its visibility. The run stops at a certified Voronoi
tessellation (Definition 4) or at the time limit.

Cameras. Each agent's view direction moves within its camera's pitch limits (a gimbal, or a
fixed camera that only yaws) by the projected ascent of :mod:`covplan.plan.model`; cov_i
stays monotone per agent and condition (2) of the certificate is checked on the projected
gradient (a KKT point of the constrained problem).

Line of sight (``planner.line_of_sight``). Ownership then ranks an agent's claim on landmark
l by the key kappa(i, l) = (s(i, l), vis(i, l)), compared lexicographically, where s = 1 if
l is in sight of p_i (facing it, ray unobstructed by the structure; covplan.io.surface) and
0 if not ("unreachable"), both evaluated at the current poses. The initial assignment and a
leaving agent's hand-over give l to the agent of largest kappa; an exchange moves l from i
to j iff kappa(j, l) > kappa(i, l): j sees l and i does not, or both are in the same sight
class and vis(j, l) > vis(i, l) strictly. What still holds: cov_i never decreases along an
agent's motion (motion does not look at sight); an exchange moves nothing unless the pair
(landmarks in sight of their owner, Cov) rises lexicographically, and a move within a sight
class raises Cov by exactly the difference. What no longer holds: an exchange may lower Cov
(a landmark handed from a blocked owner to a seeing agent with worse vis), and as agents
move a landmark can pass out of its owner's sight, so neither Cov nor the seen count is
monotone over a run and Theorem 1's convergence argument does not apply; the run may end at
the time limit, uncertified. (Seen on u_building with its ground face kept: an agent whose
own gradient carries it a few cm across the sight boundary of landmarks it holds loses them
by sight, moves back out without them, sees them again and wins them back by vis: a cycle
between two agents.)
Condition (1) of the certificate becomes: every landmark is
held by an agent of largest kappa (no landmark blocked for its owner and in sight of
another agent, and the vis gap within the sight class is 0). The plan records how many of
each agent's landmarks are out of its sight at the end.

Numerics in :mod:`covplan.plan.kernels` (compiled) and :mod:`covplan.plan.model` (reference); this
module holds the state machine: exchanges, partner policies, join/leave events, stopping.
No file, CLI or plotting imports.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from covplan.errors import InputError
from covplan.io.landmarks import Landmarks
from covplan.io.surface import Sight, Surface, sight_tolerance, structure_surface
from covplan.mission import Agent, Camera, Event, Exchange, Footprint, Mission, required_separation
from covplan.plan import _numba, kernels
from covplan.plan.budget import recording
from covplan.plan.layouts import resolve_agents
from covplan.plan.model import FootprintParams, clamp_pitch, phi, phi_grad, pitch_limits

Progress = Callable[[float, float, float], None]  # (t, duration, total cov)

MAX_HALVINGS = 6
REC_CAP = 4096
CALL_SECONDS = 0.1  # target wall time of one kernel call: the run can stop between calls
SERIAL_BELOW = 20_000  # landmarks: smaller problems run on one thread (see _Pacer)


@dataclass(frozen=True)
class ExchangeRecord:
    t: float
    initiator: str
    partner: str
    moved: int


@dataclass(frozen=True)
class OwnerChange:
    """A landmark that changed hands at time t (an exchange, or an agent leaving)."""

    t: float
    landmark: int
    before: str
    after: str


@dataclass
class PlanResult:
    """Everything `covplan plan` writes. Positions m ENU; directions unit; t s."""

    names: list[str]
    positions: np.ndarray  # (N, 3) final
    directions: np.ndarray  # (N, 3) final
    present: np.ndarray  # (N,) bool at the end
    owner: np.ndarray  # (M,) agent index per landmark
    covs: np.ndarray  # (N,) final cov_i
    total: float
    converged: bool
    reason: str
    steps: int
    t_end: float
    exchanges: list[ExchangeRecord]
    changes: list[OwnerChange]
    path_t: np.ndarray  # (R,)
    path_P: np.ndarray  # (R, N, 3)
    path_U: np.ndarray  # (R, N, 3)
    path_present: np.ndarray  # (R, N) bool
    cov_t: np.ndarray  # (C,)
    cov_agents: np.ndarray  # (C, N), NaN where absent
    max_vis_gap: float  # max over landmarks of (best vis - owner's vis), units of vis
    gap_within: bool  # every landmark's gap <= its exchange tolerance (condition 1)
    gradients: np.ndarray  # (N, 2): per-landmark |dcov/dp| (projected on bounds), |tangent dcov/du|
    held: np.ndarray  # (N,) bool: no small ascent step raises cov (a kink or box maximum)
    min_separation: float  # m, smallest distance between two present agents along the run
    min_separation_pair: tuple[str, str] | None
    min_separation_t: float
    min_structure_distance: float  # m, smallest agent-landmark distance along the run
    pitch_limits: np.ndarray  # (N, 2) rad, effective camera pitch bounds (-inf/inf: none)
    blocked: np.ndarray | None  # (N,) int: own landmarks out of sight at the end (line of sight)
    sight_violations: int  # landmarks blocked for their owner but in sight of another agent
    params: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)  # wall time: setup, integrate, exchanges, certificate


def footprint_params(fp: Footprint, cam: Camera) -> FootprintParams:
    """The model's footprint of a mission footprint and camera: (15), or with
    ``footprint.model: camera`` the camera footprint of that camera (its field of view,
    distance band ``Camera.band`` and largest incidence: the audit's own numbers)."""
    if fp.model != "camera":
        return FootprintParams(fp.D, fp.alpha, fp.beta, fp.gamma)
    near, far = cam.band(fp.D)
    return FootprintParams(fp.D, fp.alpha, fp.beta, fp.gamma, "camera", near, far, cam.fov_deg,
                           cam.max_incidence_deg, fp.transition_deg, fp.transition_m(),
                           fp.attraction, cam.fov_v_deg)


def agent_footprint(a: Agent) -> FootprintParams:
    """An agent's footprint (its own footprint and camera, merged over the mission's)."""
    return footprint_params(a.footprint, a.camera)


class _Pacer:
    """How the integration is cut into kernel calls, and on how many threads they run.

    - A call lasts about CALL_SECONDS: between calls the planner reports progress (which
      may raise to stop the run, e.g. on Ctrl-C), so a stop waits for at most one call.
    - Problems under SERIAL_BELOW landmarks run on one thread: their steps are a few
      microseconds, and waking a second thread per step costs more than it saves (much
      more when another process holds that thread's core).
    - Larger ones compare, every PROBE_EVERY calls, a call on every thread with one on a
      single thread and keep the faster: on a quiet machine every core works; when another
      process holds a core, the kernel's per-step barrier would wait for the thread on
      that core, and one thread is faster.
    Results do not depend on any of this: the kernels sum in fixed blocks, and a call stops
    only between whole steps.
    """

    PROBE_EVERY = 20

    def __init__(self, landmarks: int) -> None:
        self.most = _numba.max_threads()
        self.serial = landmarks < SERIAL_BELOW or self.most == 1
        self.threads = 1 if self.serial else self.most
        self.sec_per_step = 6e-8 * max(landmarks, 1000)  # first guess: 50 M/s, halvings
        self.calls = 0
        self.rate: dict[int, float] = {}  # threads -> steps/s of the last probe

    def steps(self, left: int) -> int:
        """Steps for the next call, and set its thread count."""
        if not self.serial:
            phase = self.calls % self.PROBE_EVERY
            if phase == 0:
                self.threads = self.most
            elif phase == 1:
                self.threads = 1
            elif phase == 2 and len(self.rate) == 2:
                self.threads = max(self.rate, key=lambda k: (self.rate[k], k))
        _numba.set_num_threads(self.threads)
        return int(max(1, min(left, CALL_SECONDS / self.sec_per_step)))

    def done(self, steps: int, seconds: float) -> None:
        if steps <= 0:
            return
        self.sec_per_step = max(seconds, 1e-7) / steps
        if not self.serial and self.calls % self.PROBE_EVERY in (0, 1):
            self.rate[self.threads] = steps / max(seconds, 1e-9)
        self.calls += 1


class _State:
    """Mutable planner state (arrays shaped for every agent that ever takes part)."""

    def __init__(self, mission: Mission, lm: Landmarks, seed: int,
                 sight: Sight | None = None) -> None:
        kernels.pin_footprints()  # the same numbers compiled or cached (see there)
        joins = [e.join for e in mission.events if e.join is not None]
        self.source = mission.source
        self.specs: list[Agent] = list(mission.agents) + joins  # type: ignore[arg-type]
        n = len(self.specs)
        self.names = [a.name for a in self.specs]
        self.P = np.array([a.position for a in self.specs], dtype=np.float64)
        self.U = np.array([a.direction for a in self.specs], dtype=np.float64)
        self.fps = [agent_footprint(a) for a in self.specs]
        self.FP = np.array([f.as_array() for f in self.fps], dtype=np.float64).reshape(n, -1)
        lims = np.array([pitch_limits(*a.camera.pitch_rad()) for a in self.specs],
                        dtype=np.float64).reshape(n, 2)
        self.pmin = np.ascontiguousarray(lims[:, 0])
        self.pmax = np.ascontiguousarray(lims[:, 1])
        # a start within the mission's pitch tolerance is put exactly on the camera's limits
        for i in range(n):
            self.U[i] = clamp_pitch(self.U[i], self.pmin[i], self.pmax[i])
        self.sight = sight
        self.present = np.zeros(n, dtype=np.bool_)
        self.present[: len(mission.agents)] = True
        self.LP = np.ascontiguousarray(lm.positions)
        self.LV = np.ascontiguousarray(lm.view_directions)
        self.rho = mission.collision.rho
        pts = [mission.obstacles.reshape(-1, 3)]
        if mission.collision.structure:
            pts.append(self.LP)
        self.static = np.ascontiguousarray(np.vstack(pts))
        self.static_tree = cKDTree(self.static) if len(self.static) else None
        self.lp_tree = cKDTree(self.LP)
        self.index = _body_index(self.static, self.rho)
        self.rng = np.random.default_rng(seed)
        self.last_ex = np.zeros(n, dtype=np.int64)
        self.rr_next = np.zeros(n, dtype=np.int64)
        self.met = np.full((n, n), -1, dtype=np.int64)  # step of i's last exchange with j
        self.opened = np.zeros(n, dtype=np.int64)  # exchanges each agent has opened
        self.quiet = np.zeros((n, n), dtype=np.bool_)
        self.cycle: list[set[int]] = [set() for _ in range(n)]  # partners met this cycle
        self.changes: list[OwnerChange] = []
        self.owner = np.zeros(len(lm), dtype=np.int64)
        self.cache = np.zeros((n, kernels.CACHE_COLS))  # advance's: sums, turn memory
        self.cache_valid = np.zeros(n, dtype=np.bool_)
        self.hold = np.zeros(n, dtype=np.bool_)  # last trial failed at every halving (advance)
        self._phi_key = b""
        self._phi = np.zeros(n)
        self.speed = np.full(n, np.inf)
        self.turn = np.full(n, np.inf)
        self.regroup()

    # -- bodies and visibility (reference model, for exchanges and certificates)
    def bodies(self, i: int) -> np.ndarray:
        others = self.P[self.present & (np.arange(len(self.P)) != i)]
        if self.static_tree is None or self.rho <= 0:
            return others
        near = self.static_tree.query_ball_point(self.P[i], self.rho)
        return np.vstack([others, self.static[sorted(near)]]) if near else others

    def vis_of(self, i: int, idx: np.ndarray) -> np.ndarray:
        """vis (Definition 5) of landmarks idx by agent i (compiled; equals model.vis)."""
        f = kernels.footprint_values(self.P[i], self.U[i], self.FP[i], self.LP, self.LV,
                                     np.asarray(idx, dtype=np.int64))
        return f + self.phi_sum(i)

    def phi_sum(self, i: int) -> float:
        """sum over B_i of phi(p_i, b): the collision part of every vis of agent i."""
        return float(self.phi_all()[i]) if self.present[i] else \
            float(phi(self.P[i], self.bodies(i), self.rho).sum())

    def phi_all(self) -> np.ndarray:
        """(N,) phi_sum of every present agent (0 where absent), kept until a pose or the
        team changes (an exchange round asks for it many times at the same poses)."""
        key = self.P.tobytes() + self.present.tobytes()
        if self._phi_key != key:
            self._phi = np.array([float(phi(self.P[i], self.bodies(i), self.rho).sum())
                                  if self.present[i] else 0.0 for i in range(len(self.P))])
            self._phi_key = key
        return self._phi

    def own(self, i: int) -> np.ndarray:
        """Agent i's landmarks (indices, ascending): its slice of the owner-ordered layout,
        or a scan of the owners once an exchange has moved some since the last regroup."""
        if self.stale:
            return np.flatnonzero(self.owner == i)
        return self.order[self.starts[i]:self.starts[i] + self.count[i]].copy()

    def covs_now(self) -> np.ndarray:
        """(N,) cov_i (NaN where absent) from the integrator's cached landmark sums,
        evaluating (and caching) only the agents whose landmark sets changed: what a record
        holds, without a pass over every landmark after each exchange."""
        out = np.full(len(self.P), np.nan)
        phis = self.phi_all()
        for i in np.flatnonzero(self.present):
            c = int(self.count[i])
            if c == 0:
                out[i] = 0.0
                continue
            if not self.cache_valid[i]:
                s = int(self.starts[i])
                f, gp, gu = kernels.agent_sum(self.P[i], self.U[i], self.FP[i],
                                              self.LPs[s:s + c], self.LVs[s:s + c])
                self.cache[i, :7] = [f, *gp, *gu]
                self.cache_valid[i] = True
            out[i] = self.cache[i, 0] + c * phis[i]
        return out

    def sees(self, i: int, idx: np.ndarray | None = None) -> np.ndarray:
        """(K,) bool: landmarks idx (default all) in sight of agent i (all True without
        line of sight)."""
        k = len(self.LP) if idx is None else len(idx)
        if self.sight is None:
            return np.ones(k, dtype=bool)
        return self.sight.in_sight(self.P[i], idx)

    def best(self, idx: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Best claim over present agents and the agent, for landmarks idx (default all):
        the largest vis, or with line of sight the largest kappa = (in sight, vis); returns
        that agent's vis and index."""
        LP = self.LP if idx is None else np.ascontiguousarray(self.LP[idx])
        LV = self.LV if idx is None else np.ascontiguousarray(self.LV[idx])
        if self.sight is None:
            return kernels.best_visibility(self.P, self.U, self.FP, self.phi_all(),
                                           self.present, LP, LV)
        sel = np.arange(len(self.LP)) if idx is None else np.asarray(idx, dtype=np.int64)
        ids = np.flatnonzero(self.present)
        vis = np.stack([self.vis_of(int(i), sel) for i in ids])
        seen = np.stack([self.sees(int(i), sel) for i in ids])
        rank = np.where(seen, vis, -np.inf)  # in sight first, then by vis
        k = np.where(seen.any(axis=0), np.argmax(rank, axis=0), np.argmax(vis, axis=0))
        cols = np.arange(len(sel))
        return vis[k, cols], ids[k].astype(np.int64)

    def covs(self) -> np.ndarray:
        """(N,) cov_i of every agent (NaN where absent), in one pass over the landmarks."""
        own = kernels.owner_visibility(self.P, self.U, self.FP, self.phi_all(), self.owner,
                                       self.LP, self.LV)
        out = np.bincount(self.owner, weights=own, minlength=len(self.P))
        return np.where(self.present, out, np.nan)

    def regroup(self, changed: np.ndarray | None = None) -> None:
        """Lay the landmarks out in owner order, in blocks. ``changed``: the agents whose
        landmark sets changed (default all): only their cached sums are dropped (the
        others' blocks hold the same landmarks in the same order, so the same sums)."""
        n = len(self.P)
        if not hasattr(self, "LPs"):
            self.order = np.empty(len(self.LP), dtype=np.int64)
            self.LPs, self.LVs = np.empty_like(self.LP), np.empty_like(self.LV)
        self.count = kernels.group_by_owner(self.owner, n, self.LP, self.LV, self.order,
                                            self.LPs, self.LVs)
        self.starts = starts = np.concatenate([[0], np.cumsum(self.count)[:-1]])
        nblk = -(-self.count // kernels.BLOCK)  # blocks per agent (ceil)
        self.blk_agent = np.repeat(np.arange(n, dtype=np.int64), nblk)
        first = np.repeat(np.cumsum(nblk) - nblk, nblk)
        k = np.arange(len(self.blk_agent)) - first  # block number within its agent
        self.blk_start = (starts[self.blk_agent] + k * kernels.BLOCK).astype(np.int64)
        self.blk_end = np.minimum(self.blk_start + kernels.BLOCK,
                                  (starts + self.count)[self.blk_agent]).astype(np.int64)
        self.stale = False
        if changed is None:
            self.cache_valid[:] = False
            self.hold[:] = False
            self.cache[:, kernels.TURN_COLS] = 0.0
        else:
            self.cache_valid[changed] = False
            self.hold[changed] = False
            self.cache[changed, kernels.TURN_COLS] = 0.0  # new landmarks: a fresh turn scale

    def reachable(self, i: int, rng_limit: float | None) -> list[int]:
        out = []
        for j in np.flatnonzero(self.present):
            if j == i:
                continue
            if rng_limit is not None and np.linalg.norm(self.P[j] - self.P[i]) > rng_limit:
                continue
            out.append(int(j))
        return out


def _body_index(points: np.ndarray, rho: float):
    """Hash of static bodies on a grid of cell rho: origin, dims, sorted keys, runs, order."""
    if rho <= 0 or len(points) == 0:
        z = np.zeros(0, dtype=np.int64)
        return np.zeros(3), np.ones(3, dtype=np.int64), z, z, z, z
    origin = points.min(axis=0) - rho
    idx = np.floor((points - origin) / rho).astype(np.int64)
    dims = idx.max(axis=0) + 2
    key = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    order = np.argsort(key, kind="stable").astype(np.int64)
    keys, start = np.unique(key[order], return_index=True)
    end = np.concatenate([start[1:], [len(key)]])
    return origin, dims.astype(np.int64), keys.astype(np.int64), start.astype(np.int64), \
        end.astype(np.int64), order


def _initial_assignment(st: _State, how: str) -> None:
    ids = np.flatnonzero(st.present)
    if how == "first":
        st.owner[:] = ids[0]
    elif how == "nearest":
        d = np.stack([np.linalg.norm(st.LP - st.P[i], axis=1) for i in ids])
        st.owner[:] = ids[np.argmin(d, axis=0)]
    else:
        st.owner[:] = st.best()[1]
    st.regroup()


def validate(mission: Mission, lm: Landmarks) -> None:
    """InputError (one line) for a plan that cannot start: no landmarks, or an agent
    starting within rho of an obstacle or the structure."""
    if len(lm) == 0:
        raise InputError("landmarks: the landmark set is empty; nothing to cover")
    rho = mission.collision.rho
    if rho <= 0:
        return
    pts = [mission.obstacles.reshape(-1, 3)]
    if mission.collision.structure:
        pts.append(lm.positions)
    static = np.vstack(pts)
    if len(static) == 0:
        return
    tree = cKDTree(static)
    starts = [(f"agents[{k}]", a) for k, a in enumerate(mission.agents)]
    starts += [(f"events[{k}].join", e.join) for k, e in enumerate(mission.events) if e.join]
    for where, a in starts:
        d, j = tree.query(a.position)
        if d <= rho:
            what = "the structure" if mission.collision.structure and j >= len(mission.obstacles) \
                else "an obstacle"
            raise InputError(f"{mission.source}: {where}.position: agent '{a.name}' starts {d:.3g} m "
                             f"from {what}, inside the collision radius rho={rho:g} m; expected "
                             f"a start farther than rho")


def plan(mission: Mission, landmarks: Landmarks, *, seed: int | None = None,
         duration: float | None = None, record_every: int | None = None,
         progress: Progress | None = None, surface: Surface | None = None,
         owner: np.ndarray | None = None) -> PlanResult:
    """Run Algorithm 2 on ``landmarks`` for ``mission``; see the module docstring. A mission
    whose agents are a layout gets its starts generated from the landmarks (seeded).

    record_every: keep every N-th step in the paths (None: every step, or as few as
    ``recording`` needs to stay within the path budget). progress(t, duration, Cov) is
    called between kernel calls, at most about CALL_SECONDS apart (more during a slow
    certificate); an exception it raises (KeyboardInterrupt on Ctrl-C) stops the run.
    surface: the structure for ``planner.line_of_sight`` (covplan.io.surface); None
    reconstructs one through the landmarks. Unused without line of sight.
    owner: (M,) index into the mission's agents per landmark, the landmark sets to start
    from instead of ``planner.initial_assignment`` (see :func:`continue_plan`).
    """
    mission = resolve_agents(mission, landmarks, seed)
    duration = mission.planner.duration if duration is None else duration
    record_every, _ = recording(mission, duration, record_every)
    pacer = _Pacer(len(landmarks))
    before = _numba.get_num_threads()
    _numba.set_num_threads(pacer.threads)
    try:
        return _plan(mission, landmarks, seed, duration, record_every, progress, pacer,
                     surface, owner)
    finally:
        _numba.set_num_threads(before)


def continue_plan(mission: Mission, landmarks: Landmarks, team: Sequence[Agent],
                  owner: np.ndarray, *, leave: Sequence[str] = (), join: Sequence[Agent] = (),
                  duration: float | None = None, record_every: int | None = None,
                  progress: Progress | None = None, surface: Surface | None = None
                  ) -> PlanResult:
    """Algorithm 2 continued from a running team's state (in-flight reconfiguration).

    team: the members before the change, leavers included, each an Agent at its current
    pose (position (3,) m ENU, unit view direction (3,) ENU) with its footprint and camera.
    owner: (M,) int, index into ``team`` of the member holding each landmark now.
    leave: names of members leaving now; join: Agents joining now at their poses.

    At t = 0 the leavers leave and the joiners join exactly as a mission's events at one
    instant do (the same code: a leaver's landmarks go to the present agents of best claim,
    a joiner starts with none and must be at least max(1 cm, rho) from every member), then
    the team plans on from there to a certified tessellation or ``duration`` (s, default
    planner.duration). The result's times count from the change; its first record is the
    team before the change (``cov_agents[0]``: the leavers' cov included). Deterministic
    for a given input (planner.seed). Raises InputError naming what is inconsistent.
    """
    names = [a.name for a in team]
    src = mission.source
    if len(set(names)) != len(names):
        raise InputError(f"{src}: continue_plan: member names repeat: {', '.join(names)}")
    owner = np.asarray(owner)
    if owner.shape != (len(landmarks),) or not np.issubdtype(owner.dtype, np.integer) or (
            len(owner) and (owner.min() < 0 or owner.max() >= len(team))):
        raise InputError(f"{src}: continue_plan: expected one member index in 0..{len(team) - 1} "
                         f"per landmark ({len(landmarks)}), got shape {owner.shape}")
    for n in leave:
        if n not in names:
            raise InputError(f"{src}: continue_plan: '{n}' leaves but is not a member "
                             f"(members: {', '.join(names)})")
    if len(set(leave)) == len(team) and not join:
        raise InputError(f"{src}: continue_plan: every member leaves; nobody is left to cover")
    for a in join:
        if a.name in names:
            raise InputError(f"{src}: continue_plan: '{a.name}' joins but is already a member")
    events = tuple(Event(0.0, leave=n) for n in dict.fromkeys(leave)) + tuple(
        Event(0.0, join=a) for a in join)
    m = dataclasses.replace(mission, agents=tuple(team), events=events, layout=None)
    return plan(m, landmarks, duration=duration, record_every=record_every, progress=progress,
                surface=surface, owner=owner.astype(np.int64))


def warm_up() -> None:
    """Load every compiled kernel the planner calls (from numba's cache) by planning a tiny
    mission: the first call of a kernel costs a fraction of a second of uninterruptible
    compiler work, which this moves out of the way (the CLI runs it beside its input
    reading, on a thread)."""
    from pathlib import Path

    from covplan.mission import parse_mission

    raw = {"name": "warm-up", "collision": {"rho": 0.5, "structure": True},
           "agents": [{"name": "a", "position": [3.0, 0.0, 0.0], "direction": [-1, 0, 0]},
                      {"name": "b", "position": [-3.0, 0.0, 0.0], "direction": [1, 0, 0]}],
           "planner": {"duration": 0.05, "dt": 0.01,
                       "bounds": {"min": [-9, -9, -9], "max": [9, 9, 9]},
                       "exchange": {"min_interval": 0.01, "max_interval": 0.01}}}
    v = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]])
    plan(parse_mission(raw, Path("warm-up.yaml")), Landmarks(v, v))


def _plan(mission: Mission, landmarks: Landmarks, seed: int | None, duration: float,
          record_every: int, progress: Progress | None, pacer: _Pacer,
          surface: Surface | None = None, owner: np.ndarray | None = None) -> PlanResult:
    clock = {"setup": 0.0, "integrate": 0.0, "exchanges": 0.0, "certificate": 0.0}
    t_mark = time.perf_counter()
    validate(mission, landmarks)
    pl = mission.planner
    ex = pl.exchange
    seed = pl.seed if seed is None else seed
    dt = pl.dt
    sight = None
    if pl.line_of_sight:
        surf = surface if surface is not None else structure_surface(None, landmarks)
        sight = Sight(surf, landmarks.positions, landmarks.normals, sight_tolerance(landmarks))
    st = _State(mission, landmarks, seed, sight)
    if owner is None:
        _initial_assignment(st, pl.initial_assignment)
    else:
        st.owner[:] = owner
        st.regroup()
    n = len(st.P)
    n_steps_total = int(round(duration / dt))
    min_iv = max(1, int(round(ex.min_interval / dt)))
    max_iv = max(min_iv, int(round(ex.max_interval / dt)))
    lo = np.array(pl.bounds.min if pl.bounds else (0.0, 0.0, 0.0), dtype=np.float64)
    hi = np.array(pl.bounds.max if pl.bounds else (0.0, 0.0, 0.0), dtype=np.float64)
    has_bounds = pl.bounds is not None
    if has_bounds:
        for i in np.flatnonzero(st.present):
            if not ((st.P[i] >= lo).all() and (st.P[i] <= hi).all()):
                raise InputError(f"{mission.source}: agents[{i}].position: agent '{st.names[i]}' "
                                 f"starts outside planner.bounds")
    events = sorted([(int(round(e.t / dt)), k, e) for k, e in enumerate(mission.events)],
                    key=lambda x: (x[0], x[1]))
    ev_ptr = 0

    rec_step = np.zeros(REC_CAP, dtype=np.int64)
    rec_P = np.zeros((REC_CAP, n, 3))
    rec_U = np.zeros((REC_CAP, n, 3))
    rec_cov = np.zeros((REC_CAP, n))
    # Records are kept in chunks: (t (R,), P (R, N, 3), U (R, N, 3), present (R, N), cov (R, N)).
    chunks: list[tuple[np.ndarray, ...]] = []
    exchanges: list[ExchangeRecord] = []

    def snapshot(step: int) -> None:
        chunks.append((np.array([step * dt]), st.P[None].copy(), st.U[None].copy(),
                       st.present[None].copy(), st.covs_now()[None]))

    step = 0
    snapshot(0)
    clock["setup"] = time.perf_counter() - t_mark
    converged = False
    reason = ""
    S = st.index
    while True:
        next_ev = events[ev_ptr][0] if ev_ptr < len(events) else None
        stop_at = n_steps_total if next_ev is None else min(n_steps_total, next_ev)
        while step < stop_at:
            n_call = pacer.steps(stop_at - step)
            t_mark = time.perf_counter()
            done, why, trig, n_rec = kernels.advance(
                st.P, st.U, st.FP, st.LPs, st.LVs, st.blk_agent, st.blk_start,
                st.blk_end, st.count, st.present, st.rho, st.static, S[0], S[1], S[2], S[3],
                S[4], S[5], pl.max_speed, pl.max_turn_rate, pl.gain_v, pl.gain_w, dt, lo, hi,
                has_bounds, st.pmin, st.pmax, step, n_call, st.last_ex, min_iv, max_iv,
                ex.speed_below, st.cache, st.cache_valid, st.speed, st.turn, record_every, rec_step, rec_P,
                rec_U, rec_cov, MAX_HALVINGS, st.hold)
            pacer.done(done, time.perf_counter() - t_mark)
            clock["integrate"] += time.perf_counter() - t_mark
            t_mark = time.perf_counter()
            if n_rec:
                chunks.append((rec_step[:n_rec] * dt, rec_P[:n_rec].copy(), rec_U[:n_rec].copy(),
                               np.repeat(st.present[None], n_rec, axis=0), rec_cov[:n_rec].copy()))
            step += done
            if progress is not None:
                progress(step * dt, duration, float(np.nansum(chunks[-1][4][-1])))
            if why == kernels.STOP_TRIGGER:
                # Exchanges and certificates evaluate one agent's landmarks at a time (a few
                # ms): on one thread, no launch waits for a core another process holds.
                _numba.set_num_threads(1)
                changed = np.zeros(n, dtype=bool)
                for i in np.flatnonzero(trig):
                    j = _exchange(st, int(i), step, dt, ex, exchanges)
                    if j is not None:
                        changed[[i, j]] = True
                    st.last_ex[i] = step
                moved_any = bool(changed.any())
                if moved_any:
                    st.quiet[:] = False
                    st.regroup(changed)
                if moved_any:  # the state after the move (Cov jumps); bounded by min_gain
                    snapshot(step)
                clock["exchanges"] += time.perf_counter() - t_mark
                if _still(st, pl) and _quiet_round(st, ex.range):
                    t_mark = time.perf_counter()
                    gap, within, grads, held, viol = certificate(st, lo, hi, has_bounds, ex)
                    clock["certificate"] += time.perf_counter() - t_mark
                    if within and viol == 0 and \
                            _stationary(grads, held, pl.grad_tol)[st.present].all():
                        converged = True
                        break
                    st.quiet[:] = False  # a quiet round that is no tessellation: go on
        if converged and ev_ptr < len(events):
            # The team is settled but a team change is scheduled: hold until it.
            converged = False
            step = min(events[ev_ptr][0], n_steps_total)
            snapshot(step)
        if step >= n_steps_total or converged:  # converged here: no team change is left
            break
        if ev_ptr < len(events) and step >= events[ev_ptr][0]:
            while ev_ptr < len(events) and events[ev_ptr][0] <= step:
                _apply_event(st, events[ev_ptr][2], step, dt)
                ev_ptr += 1
            snapshot(step)

    if chunks[-1][0][-1] != step * dt:
        snapshot(step)
    path_t, path_P, path_U, path_pr, cov_agents = (np.concatenate(c) for c in zip(*chunks,
                                                                                  strict=True))
    sep, sep_pair, sep_t = _min_separation(path_t, path_P, path_pr, st.names)
    struct_d = float(st.lp_tree.query(path_P[path_pr])[0].min())
    t_mark = time.perf_counter()
    if not converged:  # a converged run broke out right after certifying this very state
        gap, within, grads, held, viol = certificate(st, lo, hi, has_bounds, ex)
    covs = st.covs()
    blocked = None
    if st.sight is not None:
        blocked = np.array([int((~st.sees(i, np.flatnonzero(st.owner == i))).sum())
                            if st.present[i] else 0 for i in range(n)], dtype=np.int64)
    clock["certificate"] += time.perf_counter() - t_mark
    if converged:
        reason = (f"Voronoi tessellation at t={step * dt:.2f} s: every agent still and a full "
                  "round of exchanges moved no landmark")
    else:
        worst = int(np.nanargmax(np.where(st.present & ~held, grads.max(axis=1), -1.0)))
        reason = (f"time limit {duration:g} s reached: max vis gap {gap:.3g}"
                  f"{'' if within else ' (over min_gain)'}, largest gradient "
                  f"{grads[worst].max():.3g} ({st.names[worst]})")
        if viol:
            reason += f", {viol} landmarks out of their owner's sight but in another's"
    params = _effective_params(mission, seed, duration)
    return PlanResult(
        names=st.names, positions=st.P.copy(), directions=st.U.copy(), present=st.present.copy(),
        owner=st.owner.copy(), covs=covs, total=float(np.nansum(covs)), converged=converged,
        reason=reason, steps=step, t_end=step * dt, exchanges=exchanges, changes=st.changes,
        path_t=path_t, path_P=path_P, path_U=path_U, path_present=path_pr, cov_t=path_t,
        cov_agents=cov_agents, max_vis_gap=gap, gap_within=within, gradients=grads, held=held,
        min_separation=sep, min_separation_pair=sep_pair, min_separation_t=sep_t,
        min_structure_distance=struct_d, pitch_limits=np.column_stack([st.pmin, st.pmax]),
        blocked=blocked, sight_violations=int(viol), params=params, seconds=clock)


def _min_separation(t: np.ndarray, P: np.ndarray, present: np.ndarray, names: list[str]
                    ) -> tuple[float, tuple[str, str] | None, float]:
    """Smallest distance between two present agents over the records, the pair and time."""
    n = P.shape[1]
    best, pair, when = np.inf, None, 0.0
    for a in range(n):
        for b in range(a + 1, n):
            both = present[:, a] & present[:, b]
            if not both.any():
                continue
            d = np.linalg.norm(P[both, a] - P[both, b], axis=1)
            k = int(np.argmin(d))
            if d[k] < best:
                best, pair, when = float(d[k]), (names[a], names[b]), float(t[both][k])
    return best, pair, when


def _stationary(grads: np.ndarray, held: np.ndarray, tol: float) -> np.ndarray:
    """(N,) bool: at a local maximum by gradient (smooth) or by the probe test (kink)."""
    return (grads <= tol).all(axis=1) | held


def _still(st: _State, pl) -> bool:  # type: ignore[no-untyped-def]
    ids = st.present
    return bool((st.speed[ids] < pl.exchange.speed_below).all()
                and (st.turn[ids] < pl.turn_below).all())


def _quiet_round(st: _State, rng_limit: float | None) -> bool:
    for i in np.flatnonzero(st.present):
        for j in st.reachable(int(i), rng_limit):
            if not st.quiet[i, j]:
                return False
    return True


def _pick_partner(st: _State, i: int, ex: Exchange, idx: np.ndarray, vi: np.ndarray
                  ) -> tuple[int | None, bool]:
    """The next partner of agent i, and whether i knows that no reachable partner would take
    any of its landmarks idx (vis vi) now (only ``border`` looks: then it is as if i had
    talked to all of them without a move).

    Every policy contacts each reachable partner within a bounded number of i's exchanges
    (Assumption 1): round-robin goes by index; random (seeded shuffle) and nearest
    (nearest first) cycle through all before repeating one; border takes the partner that
    goes round-robin among the partners that would take some of i's landmarks now (its
    neighbours across a Voronoi border), and every ``round_robin_every``-th exchange, or
    when nobody would take anything, to the reachable partner i has not contacted for the
    longest time (``_stalest``): each such pick contacts a partner not met since any given
    instant while j is not, so j comes within (partners) picks; i contacts each reachable
    partner at least once every round_robin_every x (partners) of its exchanges, so within
    round_robin_every x (partners) x max_interval seconds."""
    cands = st.reachable(i, ex.range)
    if not cands:
        return None, False
    policy = ex.partner
    if policy == "border":
        k = int(st.opened[i])
        st.opened[i] += 1
        if (k + 1) % ex.round_robin_every != 0 and len(idx):
            mask = np.zeros(len(st.P), dtype=np.bool_)
            mask[cands] = True
            need = vi + tolerance(ex, vi)
            gains = kernels.partner_gains(st.P, st.U, st.FP, st.phi_all(), mask, st.LP, st.LV,
                                          idx, need)
            if gains.max() > 0.0:
                return _round_robin(st.rr_next, i, [int(j) for j in np.flatnonzero(gains > 0)],
                                    len(st.P)), False
            return _stalest(st, i, cands), True
        return _stalest(st, i, cands), False
    if policy == "round-robin":
        return _round_robin(st.rr_next, i, cands, len(st.P)), False
    left = [j for j in cands if j not in st.cycle[i]]
    if not left:
        st.cycle[i] = set()
        left = cands
    if policy == "random":
        j = int(left[int(st.rng.integers(len(left)))])
    else:
        d = [float(np.linalg.norm(st.P[k] - st.P[i])) for k in left]
        j = int(left[int(np.argmin(d))])
    st.cycle[i].add(j)
    return j, False


def _stalest(st: _State, i: int, cands: list[int]) -> int:
    """The reachable partner i has not contacted for the longest time (lowest index first
    on ties): each contact sends the partner to the back, so a partner waits behind at
    most the others, and is contacted within (partners) such picks."""
    c = np.asarray(cands)
    j = int(c[np.argmin(st.met[i, c])])
    st.rr_next[i] = j
    return j


def _round_robin(last: np.ndarray, i: int, cands: list[int], n: int) -> int:
    """The first of cands after last[i] in cyclic index order (and it becomes last[i])."""
    for off in range(1, n + 1):
        j = (int(last[i]) + off) % n
        if j in cands:
            last[i] = j
            return j
    raise AssertionError("a reachable partner exists")  # cands is not empty


def tolerance(ex: Exchange, own: np.ndarray) -> np.ndarray:
    """The gain a landmark needs to move (and the gap condition 1 allows): min_gain +
    min_gain_rel * |owner's vis|, per landmark."""
    return ex.min_gain + ex.min_gain_rel * np.abs(own)


def _exchange(st: _State, i: int, step: int, dt: float, ex: Exchange,
              log: list[ExchangeRecord]) -> int | None:
    """Algorithm 1: agent i passes to its partner every landmark the partner sees better by
    more than the exchange tolerance (min_gain). Returns the partner if any landmark moved."""
    idx = st.own(i)
    vi = st.vis_of(i, idx) if len(idx) else np.zeros(0)
    j, nobody = _pick_partner(st, i, ex, idx, vi)
    if j is None:
        return None
    st.met[i, j] = step
    moved = 0
    if len(idx):
        vj = st.vis_of(j, idx)
        better = vj - vi > tolerance(ex, vi)
        if st.sight is not None:  # kappa = (in sight, vis), lexicographic
            si, sj = st.sees(i, idx), st.sees(j, idx)
            better = (sj & ~si) | ((sj == si) & better)
        moved = int(better.sum())
        if moved:
            st.owner[idx[better]] = j
            st.stale = True
            st.changes += [OwnerChange(step * dt, int(k), st.names[i], st.names[j])
                           for k in idx[better]]
    st.quiet[i, j] = moved == 0
    if nobody and not moved:  # i looked at every reachable partner: none takes a landmark
        st.quiet[i, st.reachable(i, ex.range)] = True
    log.append(ExchangeRecord(step * dt, st.names[i], st.names[j], moved))
    return j if moved else None


def _check_join(st: _State, i: int, t: float) -> None:
    """A joining agent must appear at least max(1 cm, rho) from every agent present then."""
    others = np.flatnonzero(st.present)
    if not len(others):
        return
    d = np.linalg.norm(st.P[others] - st.P[i], axis=1)
    k = int(np.argmin(d))
    need = required_separation(float(st.rho))
    if d[k] < need:
        raise InputError(f"{st.source}: events: agent '{st.names[i]}' would join at t={t:g} s "
                         f"{d[k]:.3g} m from '{st.names[others[k]]}', which is there then; "
                         f"expected at least {need:g} m (max(1 cm, rho)): move the join")


def _apply_event(st: _State, e, step: int, dt: float) -> None:  # type: ignore[no-untyped-def]
    if e.leave is not None:
        i = st.names.index(e.leave)
        st.present[i] = False
        idx = np.flatnonzero(st.owner == i)
        if len(idx):
            st.owner[idx] = st.best(idx)[1]
            st.changes += [OwnerChange(step * dt, int(k), e.leave, st.names[int(st.owner[k])])
                           for k in idx]
    else:
        i = st.names.index(e.join.name)
        _check_join(st, i, step * dt)
        st.present[i] = True
        st.last_ex[i] = step
    st.quiet[:] = False
    st.speed[st.present] = np.inf
    st.regroup()


PROBES = (1e-2, 1e-3, 1e-4)  # m (and rad): probe steps of the local-maximum test


def certificate(st: _State, lo: np.ndarray, hi: np.ndarray, has_bounds: bool, ex: Exchange
                ) -> tuple[float, bool, np.ndarray, np.ndarray, int]:
    """Definition 4 (Section V with collisions) checked on the current state, condition 1
    to the exchange tolerance.

    Returns:
    - the max over landmarks of (best vis by any present agent - owner's vis): 0 at an
      exact tessellation (with line of sight: best within the owner's sight class);
    - whether every landmark's gap is within its tolerance (``tolerance``): condition 1;
    - per agent the per-landmark gradient norms (N, 2): the position gradient projected on
      the keep-in box and the tangent part of the direction gradient projected on the
      camera's pitch limits;
    - per agent (N,) whether it is held at a local maximum: no probe step of PROBES along
      its ascent directions raises its cov. This is how an agent resting on the edge of a
      collision radius (where phi has a kink) or on the keep-in box is certified;
    - with line of sight, the number of landmarks out of their owner's sight but in sight
      of another present agent (0 at a tessellation; always 0 without).
    """
    ids = np.flatnonzero(st.present)
    phis = st.phi_all()
    own = kernels.owner_visibility(st.P, st.U, st.FP, phis, st.owner, st.LP, st.LV)
    viol = 0
    if st.sight is None:
        best, _ = kernels.best_visibility(st.P, st.U, st.FP, phis, st.present, st.LP, st.LV)
        own_v, same = own, np.ones(len(own), dtype=bool)
    else:  # one vis and sight matrix, so that owner and best compare identical numbers
        allm = np.arange(len(st.LP))
        vis = np.stack([st.vis_of(int(i), allm) for i in ids])
        seen = np.stack([st.sees(int(i)) for i in ids])
        row = np.searchsorted(ids, st.owner)
        own_v, own_s = vis[row, allm], seen[row, allm]
        any_s = seen.any(axis=0)
        viol = int((any_s & ~own_s).sum())
        best = np.where(own_s, np.where(seen, vis, -np.inf).max(axis=0), vis.max(axis=0))
        same = own_s | ~any_s
    d = (best - own_v)[same]
    gap = float(max(0.0, d.max())) if same.any() else 0.0
    within = bool((d <= tolerance(ex, own_v[same])).all())
    grads = np.zeros((len(st.P), 2))
    held = np.zeros(len(st.P), dtype=bool)
    for i in ids:
        idx = np.flatnonzero(st.owner == i)
        if not len(idx):
            held[i] = True
            continue
        gp_n, gu_n, held[i] = _agent_certificate(st, int(i), idx, lo, hi, has_bounds)
        grads[i] = [gp_n, gu_n]
    return gap, within, grads, held, viol


def _agent_certificate(st: _State, i: int, idx: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                       has_bounds: bool) -> tuple[float, float, bool]:
    """Per-landmark gradient norms of agent i (position projected on the box, tangent
    direction) and whether no probe step along them raises its cov."""
    P, W = np.ascontiguousarray(st.LP[idx]), np.ascontiguousarray(st.LV[idx])
    b = st.bodies(i)
    fp = st.FP[i]
    m = len(idx)

    def cov_at(p: np.ndarray, u: np.ndarray) -> float:
        return kernels.agent_sum(p, u, fp, P, W)[0] + m * float(phi(p, b, st.rho).sum())

    f0, gp, gu = kernels.agent_sum(st.P[i], st.U[i], fp, P, W)
    c0 = f0 + m * float(phi(st.P[i], b, st.rho).sum())
    g = kernels.projected_gradient(st.P[i], gp + m * phi_grad(st.P[i], b, st.rho), lo, hi,
                                   has_bounds)
    h = kernels.tangent_gradient(st.U[i], gu, st.pmin[i], st.pmax[i])
    ok = True
    for step in PROBES:
        if np.linalg.norm(g) > 0:
            p2 = st.P[i] + step * g / np.linalg.norm(g)
            if has_bounds:
                p2 = np.clip(p2, lo, hi)
            ok &= cov_at(p2, st.U[i]) <= c0
        if np.linalg.norm(h) > 0:
            u2 = np.cos(step) * st.U[i] + np.sin(step) * h / np.linalg.norm(h)
            u2 = clamp_pitch(u2, st.pmin[i], st.pmax[i])
            ok &= cov_at(st.P[i], u2) <= c0
    return float(np.linalg.norm(g) / m), float(np.linalg.norm(h) / m), bool(ok)


def _effective_params(m: Mission, seed: int, duration: float) -> dict:
    pl = m.planner
    fp = {"D": m.footprint.D, "alpha": m.footprint.alpha, "beta": m.footprint.beta,
          "gamma": m.footprint.gamma}
    if m.footprint.model == "camera":  # (a paper plan's parameters stay as they were)
        c = footprint_params(m.footprint, m.camera)
        fp["model"] = "camera"
        fp["camera"] = [c.near, c.far, c.fov_deg, c.max_incidence_deg, c.transition_deg,
                        c.transition, c.kappa]  # FootprintParams' camera fields, in order
        if c.fov_v_deg is not None:
            fp["camera"].append(c.fov_v_deg)
    return {
        "footprint": fp,
        "collision": {"rho": m.collision.rho, "structure": m.collision.structure,
                      "obstacles": int(len(m.obstacles))},
        "planner": {"duration": duration, "dt": pl.dt, "max_speed": pl.max_speed,
                    "max_turn_rate": pl.max_turn_rate, "gain_v": pl.gain_v, "gain_w": pl.gain_w,
                    "turn_below": pl.turn_below, "seed": seed,
                    "initial_assignment": pl.initial_assignment,
                    "line_of_sight": pl.line_of_sight,
                    "grad_tol": pl.grad_tol, "step_halvings": MAX_HALVINGS,
                    "bounds": None if pl.bounds is None else {"min": list(pl.bounds.min),
                                                             "max": list(pl.bounds.max)},
                    "exchange": {"speed_below": pl.exchange.speed_below,
                                 "min_interval": pl.exchange.min_interval,
                                 "max_interval": pl.exchange.max_interval,
                                 "partner": pl.exchange.partner, "range": pl.exchange.range,
                                 "round_robin_every": pl.exchange.round_robin_every,
                                 "min_gain": pl.exchange.min_gain
                                 if pl.exchange.min_gain_rel == 0.0
                                 else f"{pl.exchange.min_gain_rel * 100:g}%"}},
    }

