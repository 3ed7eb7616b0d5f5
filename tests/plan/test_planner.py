"""Algorithm 2: convergence, monotone coverage, exchanges, collisions, team changes."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from covplan.errors import InputError
from covplan.io.landmarks import Landmarks
from covplan.mission import parse_mission
from covplan.plan.model import FootprintParams, total_cov, vis
from covplan.plan.planner import _exchange, _State, plan, tolerance


def mission(agents, *, rho=0.0, structure=False, planner=None, events=None, footprint=None):
    raw = {"name": "t", "footprint": footprint or {"D": 2.0, "alpha": 0.515, "beta": 0.485,
                                                   "gamma": 1.0},
           "collision": {"rho": rho, "structure": structure},
           "agents": [{"name": f"a{i}", "position": list(map(float, p)),
                       "direction": list(map(float, d))} for i, (p, d) in enumerate(agents)],
           "planner": planner or {}}
    if events:
        raw["events"] = events
    return parse_mission(raw, Path("/virtual/t.yaml"))


def sphere_landmarks(n, r=1.0, seed=0):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return Landmarks(v * r, v)


def test_single_landmark_single_agent_converges_to_the_optimum():
    n = np.array([0.0, 0.6, 0.8])
    pl = np.array([1.0, -2.0, 0.5])
    lm = Landmarks(pl[None], n[None])
    # alpha - beta = 0.03 makes (15) flat along the normal (curvature 0.12): a larger gain
    # keeps the run short.
    m = mission([((4.0, 1.0, 3.0), (1, 0, 0))],
                planner={"duration": 60, "turn_below": 1e-3, "grad_tol": 1e-4, "gain_v": 10,
                         "gain_w": 10, "exchange": {"speed_below": 1e-3}})
    r = plan(m, lm)
    assert r.converged, r.reason
    np.testing.assert_allclose(r.positions[0], pl + 2.0 * n, atol=2e-3)
    np.testing.assert_allclose(r.directions[0], -n, atol=2e-3)


def _check_tessellation(m, lm, r):
    """Recompute Definition 4 from the final poses with the reference model, condition 1 to
    the exchange tolerance (``min_gain``, 0.01 by default): a landmark moves only when the
    partner sees it better by more than that, so a converged run may leave a non-owner
    seeing a landmark better by up to the tolerance, and the certificate allows exactly that."""
    fps = [FootprintParams(a.footprint.D, a.footprint.alpha, a.footprint.beta, a.footprint.gamma)
           for a in m.agents]
    ids = np.flatnonzero(r.present)
    bodies = [r.positions[[j for j in ids if j != i]] for i in range(len(r.names))]
    V = np.stack([vis(r.positions[i], r.directions[i], fps[i], lm.positions, lm.view_directions,
                      bodies[i], m.collision.rho) for i in ids])
    own = V[np.searchsorted(ids, r.owner), np.arange(len(lm))]
    gap = V.max(axis=0) - own
    assert (gap <= tolerance(m.planner.exchange, own) + 1e-9).all(), \
        "a landmark is better seen by a non-owner by more than the exchange tolerance"
    assert r.gap_within
    np.testing.assert_allclose(r.max_vis_gap, max(0.0, gap.max()), rtol=1e-6, atol=1e-9)
    total, covs = total_cov(r.positions, r.directions, fps, lm.positions, lm.view_directions,
                            r.owner, bodies, m.collision.rho)
    np.testing.assert_allclose(total, r.total, rtol=1e-9)
    still = (r.gradients[ids] <= m.planner.grad_tol).all(axis=1) | r.held[ids]
    assert still.all()


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(2, 4), st.sampled_from(["border", "round-robin",
                                                                       "random", "nearest"]))
# converged with a non-owner seeing a landmark better by 0.0031 (31) and 0.006 (153), both
# within min_gain = 0.01: the smallest such seed, and the one CI found
@example(31, 3, "border")
@example(153, 2, "round-robin")
def test_total_coverage_never_decreases_without_collisions(seed, n_agents, partner):
    rng = np.random.default_rng(seed)
    lm = sphere_landmarks(int(rng.integers(20, 200)), r=float(rng.uniform(0.5, 2)), seed=seed)
    starts = []
    while len(starts) < n_agents:
        p = rng.uniform(-5, 5, size=3)
        if np.linalg.norm(p) > 2.5 and all(np.linalg.norm(p - q) > 0.5 for q, _ in starts):
            starts.append((p, rng.normal(size=3)))
    m = mission(starts, rho=0.0, planner={"duration": 15, "seed": int(seed % 1000),
                                          "exchange": {"partner": partner, "min_interval": 0.5}})
    r = plan(m, lm)
    total = np.nansum(r.cov_agents, axis=1)
    assert (np.diff(total) >= -1e-9 * np.abs(total[:-1])).all()
    # every landmark has exactly one present owner
    assert r.present[r.owner].all() and r.owner.shape == (len(lm),)
    if r.converged:
        _check_tessellation(m, lm, r)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([0.0, 0.01, 0.5, "1%", "10%"]))
def test_an_exchange_never_lowers_cov_and_moves_only_above_the_tolerance(seed, min_gain):
    rng = np.random.default_rng(seed)
    lm = sphere_landmarks(150, seed=seed)
    agents = [(rng.uniform(-4, 4, 3) + [0, 0, 9 * k], rng.normal(size=3)) for k in range(3)]
    m = mission(agents, rho=1.0, planner={"exchange": {"min_gain": min_gain,
                                                       "partner": "round-robin"}})
    st_ = _State(m, lm, 0)
    st_.owner[:] = rng.integers(0, 3, size=len(lm))
    st_.regroup()
    before_owner = st_.owner.copy()
    cov0 = sum(st_.covs()[i] for i in range(3))
    idx = np.flatnonzero(before_owner == 0)
    vi, vj = st_.vis_of(0, idx), st_.vis_of(1, idx)
    st_.rr_next[0] = 0  # next round-robin partner: agent 1
    _exchange(st_, 0, 0, 0.01, m.planner.exchange, [])
    cov1 = sum(st_.covs()[i] for i in range(3))
    moved = idx[st_.owner[idx] == 1]
    assert cov1 >= cov0 - 1e-9 * abs(cov0)
    # relative: a fraction of the owner's |vis|
    tol = float(min_gain[:-1]) / 100 * np.abs(vi) if isinstance(min_gain, str) else \
        np.full(len(vi), min_gain)
    assert set(moved) == set(idx[vj - vi > tol])
    # the gain is exactly the sum of the visibility improvements, each above the tolerance
    gain = (vj - vi)[np.isin(idx, moved)].sum()
    np.testing.assert_allclose(cov1 - cov0, gain, rtol=1e-7, atol=1e-9)
    assert cov1 - cov0 >= tol[np.isin(idx, moved)].sum() - 1e-9 * abs(cov0)


@pytest.mark.parametrize("min_gain", [0.0, 0.05, "2%"])
def test_the_certificate_holds_the_gap_to_the_tolerance(min_gain):
    lm = sphere_landmarks(300, r=1.0, seed=3)
    agents = [((0, 0, 3.5), (0, 0, -1)), ((0, 0, -3.5), (0, 0, 1)), ((3.5, 0, 0), (-1, 0, 0))]
    r = plan(mission(agents, rho=0.5, planner={"duration": 40, "dt": 0.02,
                                               "exchange": {"min_gain": min_gain}}), lm)
    fp = FootprintParams(2.0, 0.515, 0.485, 1.0)
    V = np.array([vis(r.positions[i], r.directions[i], fp, lm.positions, lm.view_directions,
                      np.delete(r.positions, i, axis=0), 0.5) for i in range(3)])
    own, best = V[r.owner, np.arange(len(lm))], V.max(axis=0)
    tol = float(min_gain[:-1]) / 100 * np.abs(own) if isinstance(min_gain, str) else min_gain
    np.testing.assert_allclose(r.max_vis_gap, (best - own).max(), rtol=1e-6, atol=1e-9)
    assert r.gap_within == bool((best - own <= tol + 1e-9).all())
    if r.converged:
        assert r.gap_within
    assert r.converged, r.reason


def _head_on(rho):
    """Two agents that both want the same spot: a landmark patch they are pulled towards."""
    rng = np.random.default_rng(0)
    pts = np.column_stack([np.zeros(40), rng.uniform(-0.05, 0.05, 40), rng.uniform(-0.05, 0.05, 40)])
    lm = Landmarks(pts, np.tile([1.0, 0, 0], (40, 1)))
    m = mission([((2.0, -1.0, 0.0), (-1, 0, 0)), ((2.0, 1.0, 0.0), (-1, 0, 0))], rho=rho,
                planner={"duration": 20, "initial_assignment": "nearest",
                         "exchange": {"min_interval": 100, "max_interval": 100}})
    return m, lm, plan(m, lm)


def test_collision_avoidance_keeps_the_stated_bound():
    _, _, free = _head_on(0.0)
    assert free.min_separation < 0.1  # without the collision term they (nearly) meet
    m, lm, r = _head_on(0.5)
    # Stated bound: an accepted move never lowers the mover's cov, and f <= 0, so after it
    # phi(d) >= cov_k / |L_k| >= c, the lowest per-landmark cov seen: d >= (1/rho^2 - c)^-1/2.
    counts = np.bincount(r.owner, minlength=2)
    c = np.nanmin(r.cov_agents / np.maximum(counts, 1))
    bound = (1 / 0.5**2 - c) ** -0.5
    assert r.min_separation >= bound * (1 - 1e-6)
    assert r.min_separation > 0.3


def test_join_and_leave_keep_every_landmark_owned_by_one_present_agent():
    lm = sphere_landmarks(300, seed=4)
    m = mission([((-4, 0, 0), (1, 0, 0)), ((4, 0, 0), (-1, 0, 0)), ((0, 4, 0), (0, -1, 0))],
                rho=0.5, planner={"duration": 40},
                events=[{"t": 5.0, "leave": "a2"},
                        {"t": 10.0, "join": {"name": "a3", "position": [0, -4, 1],
                                             "direction": [0, 1, 0]}}])
    r = plan(m, lm)
    names = r.names
    assert names == ["a0", "a1", "a2", "a3"]
    assert not r.present[2] and r.present[3]
    assert r.present[r.owner].all()
    assert (r.owner == 3).sum() > 0  # the newcomer gained landmarks through exchanges
    # the records: a2 is absent after t=5, a3 before t=10
    t = r.path_t
    assert not r.path_present[t > 5.0 + 1e-9, 2].any()
    assert not r.path_present[t < 10.0 - 1e-9, 3].any()


def test_bounds_keep_agents_inside():
    lm = sphere_landmarks(200, seed=2)
    m = mission([((-3, 0, 1.5), (1, 0, 0)), ((3, 0, 1.5), (-1, 0, 0))],
                planner={"duration": 20, "bounds": {"min": [-10, -10, 1.0], "max": [10, 10, 2.0]}})
    r = plan(m, lm)
    z = r.path_P[:, :, 2]
    assert z.min() >= 1.0 - 1e-12 and z.max() <= 2.0 + 1e-12


def test_deterministic_for_a_seed():
    lm = sphere_landmarks(200, seed=5)
    m = mission([((-3, 0, 0), (1, 0, 0)), ((3, 0, 0), (-1, 0, 0)), ((0, 3, 0), (0, -1, 0))],
                rho=0.5, planner={"duration": 10, "exchange": {"partner": "random"}})
    a, b = plan(m, lm), plan(m, lm)
    assert np.array_equal(a.path_P, b.path_P) and np.array_equal(a.owner, b.owner)
    c = plan(m, lm, seed=99)
    assert [e.partner for e in c.exchanges] != [e.partner for e in a.exchanges]


def test_range_limits_partners():
    lm = sphere_landmarks(100, seed=6)
    m = mission([((-4, 0, 0), (1, 0, 0)), ((4, 0, 0), (-1, 0, 0))],
                planner={"duration": 5, "exchange": {"range": 1.0}})
    r = plan(m, lm)
    assert r.exchanges == []


def test_start_inside_the_structures_collision_radius_is_rejected():
    lm = sphere_landmarks(2000)
    m = mission([((1.2, 0, 0), (1, 0, 0)), ((5, 0, 0), (1, 0, 0))], rho=0.5, structure=True)
    with pytest.raises(InputError, match=r"agents\[0\].position: agent 'a0' starts .* inside the "
                                         r"collision radius rho=0.5 m"):
        plan(m, lm)
    # the same start is fine when the structure is no body
    plan(mission([((1.2, 0, 0), (1, 0, 0)), ((5, 0, 0), (1, 0, 0))], rho=0.5,
                 planner={"duration": 0.1}), lm)


def test_changes_replay_to_the_initial_assignment():
    lm = sphere_landmarks(300, seed=8)
    m = mission([((-4, 0, 0), (1, 0, 0)), ((4, 0, 0), (-1, 0, 0)), ((0, 4, 0), (0, -1, 0))],
                rho=0.5, planner={"duration": 20},
                events=[{"t": 8.0, "leave": "a2"}])
    r = plan(m, lm)
    assert len(r.changes) == sum(e.moved for e in r.exchanges) + sum(
        1 for c in r.changes if c.before == "a2" and c.t == 8.0)
    owner = r.owner.copy()
    for c in reversed(r.changes):
        assert r.names[owner[c.landmark]] == c.after
        owner[c.landmark] = r.names.index(c.before)
    st_ = _State(m, lm, 0)
    from covplan.plan.planner import _initial_assignment

    _initial_assignment(st_, "best")
    assert np.array_equal(owner, st_.owner)


def test_results_do_not_depend_on_threads_or_call_length(monkeypatch):
    """The pacer picks threads and cuts the run into calls as it measures; the plan must be
    the same bit for bit: one thread, both threads with probing, and calls of one step."""
    import covplan.plan.planner as pl
    from covplan.plan import _numba

    lm = sphere_landmarks(30_000, r=2.0, seed=5)  # above SERIAL_BELOW: the pacer probes
    m = mission([((0, 0, 5), (0, 0, -1)), ((5, 0, 0), (-1, 0, 0)), ((0, -5, 0), (0, 1, 0))],
                rho=0.5, planner={"duration": 3.0, "dt": 0.02,
                                  "exchange": {"min_interval": 0.5, "max_interval": 1.0}})
    runs = []
    for most, seconds in ((1, pl.CALL_SECONDS), (2, pl.CALL_SECONDS), (2, 1e-9)):
        monkeypatch.setattr(_numba, "max_threads", lambda most=most: most)
        monkeypatch.setattr(pl, "CALL_SECONDS", seconds)
        monkeypatch.setattr(pl._Pacer, "PROBE_EVERY", 3)
        runs.append(plan(m, lm))
    for r in runs[1:]:
        assert r.steps == runs[0].steps
        assert np.array_equal(r.positions, runs[0].positions)
        assert np.array_equal(r.directions, runs[0].directions)
        assert np.array_equal(r.owner, runs[0].owner)
        assert np.array_equal(r.path_P, runs[0].path_P)
        assert r.total == runs[0].total


def test_continue_plan_applies_the_leave_and_join_as_events_do_then_converges():
    """The in-flight entry point: from given poses and landmark sets, a leaver's landmarks
    go to the present agent that sees each best, a joiner starts with none, and the team
    climbs to a certified tessellation; the same input gives the same plan."""
    from covplan.plan.planner import continue_plan

    lm = sphere_landmarks(240, r=1.0, seed=5)
    agents = [((0, 0, 3.5), (0, 0, -1)), ((0, 0, -3.5), (0, 0, 1)), ((3.5, 0, 0), (-1, 0, 0))]
    # round-robin, as paper_sim flies: with the border schedule this team converges too,
    # but later (t = 45 s) and to a lower Cov (-1089.9 against -1145.1)
    m = mission(agents, rho=0.5, planner={"duration": 40, "dt": 0.02,
                                          "exchange": {"partner": "round-robin"}})
    rng = np.random.default_rng(0)
    owner = rng.integers(0, 3, size=len(lm))
    join = dataclasses.replace(m.agents[0], name="j", position=(-3.5, 0.0, 0.0),
                               direction=(1.0, 0.0, 0.0))
    r = continue_plan(m, lm, m.agents, owner, leave=["a1"], join=[join])
    assert r.names == ["a0", "a1", "a2", "j"] and list(r.present) == [True, False, True, True]
    assert r.converged, r.reason
    # the hand-over at t = 0: a1's landmarks to the best of a0, a2 (j joins after it)
    fp = FootprintParams(2.0, 0.515, 0.485, 1.0)
    P = np.array([a.position for a in m.agents], dtype=float)
    U = np.array([a.direction for a in m.agents], dtype=float)
    idx = np.flatnonzero(owner == 1)
    V = np.array([vis(P[i], U[i], fp, lm.positions[idx], lm.view_directions[idx],
                      P[[k for k in (0, 2) if k != i]], 0.5) for i in (0, 2)])
    want = np.array([0, 2])[np.argmax(V, axis=0)]
    handed = {c.landmark: c.after for c in r.changes if c.t == 0.0 and c.before == "a1"}
    assert sorted(handed) == list(idx)
    assert [handed[k] for k in idx] == [f"a{w}" for w in want]
    assert r.cov_agents[0, 1] < 0 and np.isnan(r.cov_agents[-1, 1])  # before: a1 counted
    assert (r.owner == 3).any()  # the joiner won landmarks by exchanges
    again = continue_plan(m, lm, m.agents, owner, leave=["a1"], join=[join])
    np.testing.assert_array_equal(again.owner, r.owner)
    np.testing.assert_array_equal(again.positions, r.positions)
    with pytest.raises(InputError, match="every member leaves"):
        continue_plan(m, lm, m.agents, owner, leave=["a0", "a1", "a2"])
    with pytest.raises(InputError, match="one member index"):
        continue_plan(m, lm, m.agents, owner[:-1])


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(2, 5), st.integers(1, 4))
def test_the_border_schedule_meets_every_pair_within_its_bound(seed, n_agents, every):
    """Assumption 1 for partner: border: agent i opens an exchange with each partner j at
    least every round_robin_every x (N - 1) of its exchanges, so within that many
    max_interval seconds, from the start to the end of the run."""
    rng = np.random.default_rng(seed)
    lm = sphere_landmarks(int(rng.integers(40, 160)), r=1.5, seed=seed)
    starts = []
    while len(starts) < n_agents:
        p = rng.uniform(-5, 5, size=3)
        if np.linalg.norm(p) > 3 and all(np.linalg.norm(p - q) > 1 for q, _ in starts):
            starts.append((p, rng.normal(size=3)))
    max_iv = 0.2
    m = mission(starts, rho=0.5, planner={
        "duration": 12, "dt": 0.02,
        "exchange": {"partner": "border", "round_robin_every": every, "min_interval": 0.1,
                     "max_interval": max_iv, "min_gain": 0.0}})
    r = plan(m, lm)
    bound = every * (n_agents - 1) * max_iv + 1e-6
    names = r.names
    for a in names:
        mine = [e for e in r.exchanges if e.initiator == a]
        gaps = np.diff([0.0] + [e.t for e in mine])
        assert (gaps <= max_iv + 1e-6).all()  # an agent opens one at least every max_interval
        for b in names:
            if b == a:
                continue
            t = [0.0] + [e.t for e in mine if e.partner == b] + [r.t_end]
            assert np.diff(t)[:-1].max(initial=0.0) <= bound, (a, b, t)
            if r.t_end - t[-2] > bound:  # not met for longer than the bound before the end
                raise AssertionError((a, b, t[-2], r.t_end))
    assert r.present[r.owner].all()
