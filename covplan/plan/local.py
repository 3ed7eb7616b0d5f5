"""One agent's own share of Algorithm 2, for a process that runs a single agent
(``covplan agent``): the same state, kernels, exchange rule, partner policies and
certificate as :mod:`covplan.plan.planner`, seen from one agent.

The team is the mission's (agents, then the joiners of its events), each at the pose this
agent last heard; only this agent moves (``advance``), on its own landmarks. Everything is
the planner's code on a planner state (``planner._State``) whose other agents simply hold no
landmarks here (so the compiled integrator leaves them where they were heard) and whose
exchange instants are only this agent's. No transport, file or CLI code.
"""

from __future__ import annotations

import numpy as np

from covplan.errors import InputError
from covplan.io.landmarks import Landmarks
from covplan.mission import Mission
from covplan.plan import _numba, kernels, planner
from covplan.plan.layouts import resolve_agents

NEVER = 2**62  # an exchange instant (step) that never comes: the peers' own, here


class AgentModel:
    """Agent ``name``'s view of the team and its own integration.

    Arrays: ``P``, ``U`` (N, 3) m ENU / unit, the team's poses as heard (this agent's own row
    is its true pose); ``present`` (N,) bool; ``mine`` (K,) int landmark indices it holds.
    Time in integration steps of ``planner.dt`` s.
    """

    def __init__(self, mission: Mission, lm: Landmarks, name: str, seed: int | None = None) -> None:
        if mission.planner.line_of_sight:
            raise InputError(f"{mission.source}: planner.line_of_sight: covplan agent plans "
                             "without line of sight; expected line_of_sight: false")
        seed = mission.planner.seed if seed is None else seed
        mission = resolve_agents(mission, lm, seed)
        planner.validate(mission, lm)
        self.mission = mission
        self.st = st = planner._State(mission, lm, seed)
        if name not in st.names:
            raise InputError(f"{mission.source}: agent '{name}' is not in the mission (agents and "
                             f"events' joins: {', '.join(st.names)})")
        self.names: list[str] = list(st.names)
        self.me = st.names.index(name)
        self.joiner = self.me >= len(mission.agents)
        planner._initial_assignment(st, mission.planner.initial_assignment)
        #: (M,) the mission's deterministic initial assignment (index into names)
        self.initial_owner = st.owner.copy()
        pl = mission.planner
        self.ex = pl.exchange
        self.dt = pl.dt
        self.min_iv = max(1, int(round(self.ex.min_interval / self.dt)))
        self.max_iv = max(self.min_iv, int(round(self.ex.max_interval / self.dt)))
        self.has_bounds = pl.bounds is not None
        self.lo = np.array(pl.bounds.min if pl.bounds else (0.0, 0.0, 0.0), dtype=np.float64)
        self.hi = np.array(pl.bounds.max if pl.bounds else (0.0, 0.0, 0.0), dtype=np.float64)
        n = len(st.names)
        self.last_ex = np.full(n, NEVER, dtype=np.int64)
        self.last_ex[self.me] = 0
        self.step = 0
        self._rec = (np.zeros(1, dtype=np.int64), np.zeros((1, n, 3)), np.zeros((1, n, 3)),
                     np.zeros((1, n)))
        self.mine = np.zeros(0, dtype=np.int64)
        self.set_mine(np.flatnonzero(self.initial_owner == self.me) if not self.joiner
                      else np.zeros(0, dtype=np.int64))
        self.set_present(np.arange(n) < len(mission.agents))
        _numba.set_num_threads(1)  # one agent per process: the processes share the cores

    # -- the team as heard
    @property
    def P(self) -> np.ndarray:
        return self.st.P

    @property
    def U(self) -> np.ndarray:
        return self.st.U

    @property
    def present(self) -> np.ndarray:
        return self.st.present

    def set_pose(self, k: int, p: np.ndarray, u: np.ndarray) -> None:
        """A peer's pose as heard (m ENU, unit direction)."""
        if k != self.me:
            self.st.P[k] = p
            self.st.U[k] = u

    def set_present(self, mask: np.ndarray) -> None:
        """(N,) bool: who is in the team now (this agent always)."""
        mask = np.asarray(mask, dtype=bool).copy()
        mask[self.me] = True
        if not np.array_equal(mask, self.st.present):
            self.st.present[:] = mask
            self.st.speed[self.me] = np.inf
            self.st.quiet[:] = False

    def set_mine(self, idx: np.ndarray) -> None:
        """The landmarks this agent holds now (indices): the integrator's layout is rebuilt
        (the planner's own regroup, every other landmark parked on no-one's block)."""
        idx = np.unique(np.asarray(idx, dtype=np.int64))
        if np.array_equal(idx, self.mine) and hasattr(self.st, "LPs"):
            return
        self.mine = idx
        st = self.st
        st.owner[:] = (self.me + 1) % len(st.names) if len(st.names) > 1 else self.me
        st.owner[idx] = self.me
        st.regroup(np.array([self.me]))
        # only this agent's blocks are integrated: the rest are someone else's, not here
        keep = st.blk_agent == self.me
        st.blk_agent, st.blk_start, st.blk_end = (np.ascontiguousarray(a[keep]) for a in (
            st.blk_agent, st.blk_start, st.blk_end))
        st.count = np.where(np.arange(len(st.names)) == self.me, st.count, 0)
        st.cache_valid[self.me] = False
        st.hold[self.me] = False
        st.quiet[self.me] = False

    # -- the control law
    def advance(self, max_steps: int) -> tuple[int, bool]:
        """Integrate this agent's saturated ascent (the planner's compiled ``advance``) for up
        to max_steps steps; returns (steps done, whether its exchange is due)."""
        st, pl, S = self.st, self.mission.planner, self.st.index
        rs, rP, rU, rc = self._rec
        done, why, _trig, _ = kernels.advance(
            st.P, st.U, st.FP, st.LPs, st.LVs, st.blk_agent, st.blk_start, st.blk_end,
            st.count, st.present, st.rho, st.static, S[0], S[1], S[2], S[3], S[4], S[5],
            pl.max_speed, pl.max_turn_rate, pl.gain_v, pl.gain_w, self.dt, self.lo, self.hi,
            self.has_bounds, st.pmin, st.pmax, self.step, max_steps, self.last_ex, self.min_iv,
            self.max_iv, self.ex.speed_below, st.cache, st.cache_valid, st.speed, st.turn, 0,
            rs, rP, rU, rc, planner.MAX_HALVINGS, st.hold)
        self.step += int(done)
        return int(done), why == kernels.STOP_TRIGGER

    @property
    def t(self) -> float:
        """This agent's own simulated time, s."""
        return self.step * self.dt

    def cov(self) -> float:
        """cov of this agent (its landmarks at its pose, collision part included)."""
        if not len(self.mine):
            return 0.0
        return float(self.vis(self.me, self.mine).sum())

    def speed(self) -> tuple[float, float]:
        """(m/s, rad/s) of this agent's last step."""
        return float(self.st.speed[self.me]), float(self.st.turn[self.me])

    # -- exchanges (Algorithm 1)
    def vis(self, i: int, idx: np.ndarray) -> np.ndarray:
        """vis (Definition 5) of landmarks idx by agent i at its heard pose."""
        return self.st.vis_of(i, np.asarray(idx, dtype=np.int64))

    def partner(self) -> tuple[int | None, bool]:
        """The partner of this agent's exchange now, by the mission's policy (the planner's
        own pick; Assumption 1's bound kept), and whether no partner would take anything."""
        vi = self.vis(self.me, self.mine) if len(self.mine) else np.zeros(0)
        return planner._pick_partner(self.st, self.me, self.ex, self.mine, vi)

    def exchanged(self, j: int, moved: int) -> None:
        """Book an exchange this agent opened with j that moved ``moved`` landmarks."""
        self.st.met[self.me, j] = self.step
        self.st.quiet[self.me, j] = moved == 0
        self.last_ex[self.me] = self.step

    def accept(self, idx: np.ndarray, vi: np.ndarray) -> np.ndarray:
        """As a partner: (K,) bool, the offered landmarks idx (vis vi by their owner) this
        agent sees better by more than the exchange tolerance (the planner's rule)."""
        if not len(idx):
            return np.zeros(0, dtype=bool)
        vj = self.vis(self.me, idx)
        return vj - vi > planner.tolerance(self.ex, vi)

    def claimants(self, idx: np.ndarray) -> np.ndarray:
        """(K,) int: for landmarks idx, the present agent of largest vis at the poses heard
        (the planner's hand-over rule for a leaving agent's landmarks)."""
        if not len(idx):
            return np.zeros(0, dtype=np.int64)
        return self.st.best(np.asarray(idx, dtype=np.int64))[1]

    # -- this agent's part of the certificate (Definition 4)
    def still(self) -> bool:
        pl = self.mission.planner
        v, w = self.speed()
        return v < pl.exchange.speed_below and w < pl.turn_below

    def quiet(self) -> bool:
        """This agent's last exchange with every present peer moved nothing."""
        peers = [j for j in self.st.reachable(self.me, self.ex.range)]
        return all(bool(self.st.quiet[self.me, j]) for j in peers)

    def certificate(self) -> tuple[bool, bool, float]:
        """(stationary, gap within tolerance, max vis gap) of this agent: its gradients within
        planner.grad_tol or held (the planner's probe), and none of its landmarks seen better
        by another present agent beyond the exchange tolerance."""
        if not len(self.mine):
            return True, True, 0.0
        gp, gu, held = planner._agent_certificate(self.st, self.me, self.mine, self.lo, self.hi,
                                                  self.has_bounds)
        stationary = held or max(gp, gu) <= self.mission.planner.grad_tol
        vi = self.vis(self.me, self.mine)
        best, _ = self.st.best(self.mine)
        d = best - vi
        return bool(stationary), bool((d <= planner.tolerance(self.ex, vi)).all()), \
            float(max(0.0, d.max()))


def observed_result(mission: Mission, lm: Landmarks, names: list[str], path_t: np.ndarray,
                    path_P: np.ndarray, path_U: np.ndarray, path_present: np.ndarray,
                    cov_agents: np.ndarray, owner: np.ndarray,
                    exchanges: list[planner.ExchangeRecord], changes: list[planner.OwnerChange],
                    reason: str) -> planner.PlanResult:
    """The plan result of a team observed from outside (``covplan watch``): its recorded
    poses path_P, path_U (R, N, 3), presence (R, N), cov (R, N) at times path_t (R,) s and
    the final owners (M,), with the certificate of Definition 4 evaluated by the planner's
    own code on the last poses (``converged`` iff it holds)."""
    seed = mission.planner.seed
    mission = resolve_agents(mission, lm, seed)
    st = planner._State(mission, lm, seed)
    if st.names != names:
        raise InputError(f"{mission.source}: the observed team {names} is not the mission's "
                         f"{st.names}")
    st.P[:] = path_P[-1]
    st.U[:] = path_U[-1]
    st.present[:] = path_present[-1]
    st.owner[:] = owner
    st.regroup()
    pl = mission.planner
    lo = np.array(pl.bounds.min if pl.bounds else (0.0, 0.0, 0.0), dtype=np.float64)
    hi = np.array(pl.bounds.max if pl.bounds else (0.0, 0.0, 0.0), dtype=np.float64)
    gap, within, grads, held, viol = planner.certificate(st, lo, hi, pl.bounds is not None,
                                                         pl.exchange)
    stationary = planner._stationary(grads, held, pl.grad_tol)[st.present].all()
    converged = bool(within and viol == 0 and stationary and st.present[owner].all())
    covs = st.covs()
    sep, pair, sep_t = planner._min_separation(path_t, path_P, path_present, names)
    here = path_P[path_present]
    struct_d = float(st.lp_tree.query(here)[0].min()) if len(here) else float("inf")
    params = planner._effective_params(mission, seed, float(path_t[-1]))
    return planner.PlanResult(
        names=names, positions=st.P.copy(), directions=st.U.copy(), present=st.present.copy(),
        owner=st.owner.copy(), covs=covs, total=float(np.nansum(covs)), converged=converged,
        reason=reason, steps=int(round(float(path_t[-1]) / pl.dt)), t_end=float(path_t[-1]),
        exchanges=exchanges, changes=changes, path_t=path_t, path_P=path_P, path_U=path_U,
        path_present=path_present, cov_t=path_t, cov_agents=cov_agents, max_vis_gap=gap,
        gap_within=within, gradients=grads, held=held, min_separation=sep,
        min_separation_pair=pair, min_separation_t=sep_t, min_structure_distance=struct_d,
        pitch_limits=np.column_stack([st.pmin, st.pmax]), blocked=None, sight_violations=0,
        params=params, seconds={})

