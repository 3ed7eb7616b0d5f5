"""planner.line_of_sight: ownership by (in sight, vis), against a real open3d ray scene."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from covplan.io.landmarks import Landmarks
from covplan.io.surface import Sight, Surface, sight_tolerance
from covplan.mission import parse_mission
from covplan.plan.planner import _exchange, _initial_assignment, _State, plan


def box(lo, hi) -> Surface:
    """A closed axis-aligned box as 12 triangles, wound outwards."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], float)
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                  [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    return Surface(v, f, "mesh")


WALL = box((-0.1, -2.0, 0.0), (0.1, 2.0, 2.0))


def wall_face(n=30, seed=0) -> Landmarks:
    """Landmarks on the wall's +x face, looking out along +x."""
    rng = np.random.default_rng(seed)
    P = np.column_stack([np.full(n, 0.1), rng.uniform(-1.5, 1.5, n), rng.uniform(0.3, 1.7, n)])
    return Landmarks(P, np.tile([1.0, 0.0, 0.0], (n, 1)))


def wall_mission(los: bool, duration: float = 2.0):
    # gamma = 0: the footprint alone prefers the agent behind the wall (a = 0.515, b = 0.485
    # leave it 1.1 m from its optimum; the one in front is 6 m from its own)
    raw = {"name": "wall", "footprint": {"D": 2.0, "gamma": 0.0}, "collision": {"rho": 0.0},
           "agents": [{"name": "behind", "position": [-3.0, 0.0, 1.0], "direction": [1, 0, 0]},
                      {"name": "front", "position": [8.1, 0.0, 1.0], "direction": [-1, 0, 0]}],
           "planner": {"duration": duration, "initial_assignment": "first",
                       "line_of_sight": los}}
    return parse_mission(raw, Path("/virtual/wall.yaml"))


def state(los: bool):
    lm = wall_face()
    sight = Sight(WALL, lm.positions, lm.normals, sight_tolerance(lm)) if los else None
    m = wall_mission(los)
    st = _State(m, lm, 0, sight)
    st.ex = m.planner.exchange
    return lm, st


def test_sight_is_blocked_behind_the_wall_and_free_in_front():
    lm, st = state(True)
    assert not st.sees(0).any()  # behind: back faces, and the wall in the way
    assert st.sees(1).all()
    # a camera beside the wall, in front of the face's plane, sees past its edge
    s = Sight(WALL, lm.positions, lm.normals, sight_tolerance(lm))
    assert s.in_sight(np.array([1.0, 4.0, 1.0])).any()


def test_exchange_hands_blocked_landmarks_to_the_agent_that_sees_them():
    lm, st = state(True)
    idx = np.arange(len(lm))
    vb, vf = st.vis_of(0, idx), st.vis_of(1, idx)
    assert (vb > vf).all()  # by vis alone the agent behind the wall is better
    st.owner[:] = 0
    st.regroup()
    cov0 = np.nansum(st.covs())
    st.rr_next[0] = 0
    assert _exchange(st, 0, 0, 0.01, st.ex, []) is not None
    assert (st.owner == 1).all()
    # the stated exception: handing over by sight may lower Cov
    assert np.nansum(st.covs()) < cov0
    # and back: the agent behind cannot see them, so nothing returns
    st.regroup()
    st.rr_next[1] = 1
    assert _exchange(st, 1, 0, 0.01, st.ex, []) is None


def test_without_line_of_sight_the_exchange_compares_vis_only():
    lm, st = state(False)
    st.owner[:] = 0
    st.regroup()
    st.rr_next[0] = 0
    assert _exchange(st, 0, 0, 0.01, st.ex, []) is None


def test_initial_assignment_and_final_plan_respect_sight():
    lm, st = state(True)
    _initial_assignment(st, "best")
    assert (st.owner == 1).all()
    r = plan(wall_mission(True, duration=30.0), lm, surface=WALL)
    assert r.blocked is not None and r.blocked[1] == 0 and (r.owner == 1).all()
    if r.converged:
        assert r.sight_violations == 0
    off = plan(wall_mission(False, duration=30.0), lm)
    assert off.blocked is None and (off.owner == 0).sum() > 0  # the footprint alone
