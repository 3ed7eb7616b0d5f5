"""The camera footprint: gradients, kernels == reference, upper bound, agreement with the
audit, the optimum in the band, the attraction, and the planner's invariants under it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from covplan.io.landmarks import Landmarks
from covplan.mission import parse_mission
from covplan.plan import kernels
from covplan.plan.model import (
    PI0,
    FootprintParams,
    agent_cov,
    camera_axes,
    camera_factors,
    footprint,
    footprint_grad,
    total_cov,
    vis,
)
from covplan.plan.planner import agent_footprint, plan
from covplan.report.audit import Camera, seen_mask

CAMERAS = [
    FootprintParams(5.0, model="camera", near=2.5, far=7.5),
    FootprintParams(2.0, model="camera", near=0.0, far=4.0, fov_deg=60, max_incidence_deg=70,
                    transition=0.2, transition_deg=2.0, kappa=0.5),
    FootprintParams(3.0, model="camera", near=1.0, far=9.0, fov_deg=120, max_incidence_deg=45,
                    transition=0.4, transition_deg=5.0, kappa=0.05),
    FootprintParams(4.0, model="camera", near=1.5, far=7.0, fov_deg=80, fov_v_deg=50,
                    max_incidence_deg=75, transition=0.3, transition_deg=2.5),  # a rectangle
]
cam_st = st.sampled_from(CAMERAS)


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def scene(rng, m=30, spread=4.0):
    p = rng.normal(size=3) * 3
    u = unit(rng.normal(size=3))
    # landmarks around the view axis at all distances, normals of every kind
    P = p + u * rng.uniform(0, 10, size=(m, 1)) + rng.normal(size=(m, 3)) * spread
    V = unit(rng.normal(size=(m, 3)))
    return p, u, P, V


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), cam_st)
def test_camera_gradients_match_finite_differences(seed, fp):
    rng = np.random.default_rng(seed)
    p, u, P, V = scene(rng)
    f, gp, gu = footprint_grad(p, u, P, V, fp)
    h = 1e-6
    scale = fp.D ** 2
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        np.testing.assert_allclose((footprint(p + e, u, P, V, fp) - footprint(p - e, u, P, V, fp))
                                   / (2 * h), gp[:, k], rtol=1e-4, atol=2e-4 * scale)
        np.testing.assert_allclose((footprint(p, u + e, P, V, fp) - footprint(p, u - e, P, V, fp))
                                   / (2 * h), gu[:, k], rtol=1e-4, atol=2e-4 * scale)
    # upper bounded by A = D^2, reached exactly where every view factor is 1
    F = camera_factors(p, u, P, V, fp)
    assert (f <= scale + 1e-9).all()
    np.testing.assert_allclose(f[F["Pi"] >= 1.0], scale)
    assert (f[F["Pi"] < 1.0] < scale).all()


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([3000, 3 * kernels.PARALLEL_MIN_LANDMARKS]))
def test_camera_kernels_equal_the_reference(seed, m):
    """Mixed teams (paper and camera agents), below and above the threaded size."""
    rng = np.random.default_rng(seed)
    n = 3
    LP = rng.normal(size=(m, 3)) * 4
    LV = unit(rng.normal(size=(m, 3)))
    owner = np.sort(rng.integers(0, n, size=m))
    P = rng.normal(size=(n, 3)) * 4
    U = unit(rng.normal(size=(n, 3)))
    fps = [CAMERAS[seed % 4], FootprintParams(2.5), CAMERAS[(seed + 1) % 4]]
    FP = np.array([f.as_array() for f in fps])
    ba, bs, be = [], [], []
    for i in range(n):
        idx = np.flatnonzero(owner == i)
        for s in range(idx[0], idx[-1] + 1, kernels.BLOCK):
            ba.append(i)
            bs.append(s)
            be.append(min(s + kernels.BLOCK, idx[-1] + 1))
    args = (P, U, FP, LP, LV, np.array(ba), np.array(bs), np.array(be), np.ones(n, bool))
    acc = kernels.reduce_blocks(kernels.eval_blocks(*args), np.array(ba), n)
    for i in range(n):
        sel = owner == i
        val, gp, gu = agent_cov(P[i], U[i], fps[i], LP[sel], LV[sel], np.zeros((0, 3)), 0.0)
        np.testing.assert_allclose(acc[i, 0], val, rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(acc[i, 1:4], gp, rtol=1e-8, atol=1e-7)
        np.testing.assert_allclose(acc[i, 4:7], gu, rtol=1e-8, atol=1e-7)
    phis = rng.uniform(-1, 0, n)
    ref = np.stack([footprint(P[i], U[i], LP, LV, fps[i]) + phis[i] for i in range(n)])
    best, arg = kernels.best_visibility(P, U, FP, phis, np.ones(n, bool), LP, LV)
    np.testing.assert_allclose(best, ref.max(axis=0), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(kernels.owner_visibility(P, U, FP, phis, owner, LP, LV),
                               ref[owner, np.arange(m)], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(kernels.footprint_values(P[0], U[0], FP[0], LP, LV,
                                                        np.arange(m)), ref[0] - phis[0],
                               rtol=1e-10, atol=1e-10)
    val, gp, gu = kernels.agent_sum(P[2], U[2], FP[2], LP, LV)
    f, g1, g2 = footprint_grad(P[2], U[2], LP, LV, fps[2])
    np.testing.assert_allclose([val, *gp, *gu], [f.sum(), *g1.sum(0), *g2.sum(0)], rtol=1e-8,
                               atol=1e-7)


def _audit_camera(fp: FootprintParams) -> Camera:
    return Camera(fp.fov_deg, fp.near, fp.far, fp.max_incidence_deg, fp.fov_v_deg)


def _view_far_out(p, u, P, fp):
    """(M,) bool: a transition or more outside the field of view (cone or rectangle)."""
    los = unit(P - p)
    dl = np.radians(fp.transition_deg)
    if fp.fov_v_deg is None:
        return np.arccos(np.clip(los @ u, -1, 1)) > np.radians(fp.fov_deg) / 2 + dl
    er, eu, _ = camera_axes(u)
    z = los @ u
    out = np.zeros(len(P), dtype=bool)
    for axis, full in ((er, fp.fov_deg), (eu, fp.fov_v_deg)):
        a = np.radians(full) / 2
        out |= z * np.sin(a) - np.abs(los @ axis) * np.cos(a) < -np.sin(dl)
    return out


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**31 - 1), cam_st)
def test_the_audit_and_the_camera_footprint_agree(seed, fp):
    """Seen by the audit (no structure: occlusion is the line-of-sight option's part) =>
    f >= D^2 / 16; not seen and a transition or more outside a limit => f <= 0."""
    rng = np.random.default_rng(seed)
    p, u, P, V = scene(rng, m=200)
    N = -V
    seen, why = seen_mask(p, u, P, N, _audit_camera(fp), None, 0.05)
    f = footprint(p, u, P, V, fp)
    level = PI0 * fp.D ** 2
    assert (f[seen] >= level - 1e-9).all()
    d = np.linalg.norm(P - p, axis=1)
    inc = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", N, unit(p - P)), -1, 1)))
    w, dl = fp.transition, fp.transition_deg
    far_out = _view_far_out(p, u, P, fp) | (d < fp.near - w) | (d > fp.far + w) | \
        (inc > fp.max_incidence_deg + dl)
    assert (f[~seen & far_out] <= 0.0).all()
    # the audit's reasons are the footprint's factors at their own thresholds
    F = camera_factors(p, u, P, V, fp)
    # (a rectangle's view factor is the product of its four edges': a corner is 1/4)
    assert (F["view"][why["in_fov"]] >= (0.25 if fp.fov_v_deg else 0.5) - 1e-9).all()
    assert (F["band"][why["in_range"]] >= 0.5 - 1e-9).all()
    assert (F["incidence"][why["facing"]] >= 0.5 - 1e-9).all()


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.05, 0.8))
def test_a_flat_patch_of_any_spread_is_best_seen_from_inside_the_band(seed, spread):
    """A disc of landmarks (radius up to 0.8 of what fits the view at D) is seen at the upper
    bound D^2 per landmark from D out along its normal, and every pose that reaches the bound
    has all of them inside the band; (15) would stand off farther as the patch spreads."""
    rng = np.random.default_rng(seed)
    fp = CAMERAS[0]
    n = unit(rng.normal(size=3))
    a = unit(np.cross(n, rng.normal(size=3)))
    b = np.cross(n, a)
    fit = fp.D * np.tan(np.radians(fp.fov_deg / 2 - 2 * fp.transition_deg))
    r = spread * fit * np.sqrt(rng.uniform(size=60))
    th = rng.uniform(0, 2 * np.pi, 60)
    c0 = rng.normal(size=3)
    P = c0 + (r * np.cos(th))[:, None] * a + (r * np.sin(th))[:, None] * b
    V = np.tile(-n, (60, 1))
    best, _, _ = agent_cov(c0 + fp.D * n, -n, fp, P, V, np.zeros((0, 3)), 0.0)
    assert abs(best - 60 * fp.D ** 2) < 1e-6
    for _ in range(40):
        p = c0 + n * rng.uniform(0, 12) + rng.normal(size=3) * 2
        u = unit(-n + rng.normal(size=3) * 0.2)
        c, _, _ = agent_cov(p, u, fp, P, V, np.zeros((0, 3)), 0.0)
        assert c <= best + 1e-9
        if c >= best - 1e-9:
            dist = np.linalg.norm(P - p, axis=1)
            assert ((dist >= fp.near) & (dist <= fp.far)).all()


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), cam_st)
def test_an_agent_whose_landmarks_are_all_out_of_view_is_drawn_to_them(seed, fp):
    """Far away, behind, or looking away: the ascent direction raises cov, and moving along
    it brings the agent nearer the landmarks' stand-off points."""
    rng = np.random.default_rng(seed)
    n = unit(rng.normal(size=3))
    c0 = rng.normal(size=3)
    P = c0 + rng.normal(size=(20, 3)) * 0.3
    V = np.tile(-n, (20, 1))
    p = c0 + unit(rng.normal(size=3)) * rng.uniform(3 * fp.far, 6 * fp.far)
    u = unit(rng.normal(size=3))
    assert (camera_factors(p, u, P, V, fp)["Pi"] == 0).all()
    c, gp, gu = agent_cov(p, u, fp, P, V, np.zeros((0, 3)), 0.0)
    assert np.linalg.norm(gp) > 0
    target = c0 + fp.D * n
    step = 0.05 * gp / np.linalg.norm(gp)
    assert np.linalg.norm(p + step - target) < np.linalg.norm(p - target)
    assert agent_cov(p + step, u, fp, P, V, np.zeros((0, 3)), 0.0)[0] > c


def _mission(starts, planner, footprint=None, camera=None, rho=0.0):
    raw = {"name": "t", "footprint": footprint or {"model": "camera", "D": 2.0},
           "collision": {"rho": rho},
           "agents": [{"name": f"a{i}", "position": list(map(float, p)),
                       "direction": list(map(float, d))} for i, (p, d) in enumerate(starts)],
           "planner": planner}
    if camera:
        raw["camera"] = camera
    return parse_mission(raw, Path("/virtual/t.yaml"))


def _sphere(n, r, seed):
    rng = np.random.default_rng(seed)
    v = unit(rng.normal(size=(n, 3)))
    return Landmarks(v * r, v)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(2, 4), st.sampled_from(["border", "round-robin"]))
def test_coverage_never_decreases_under_the_camera_footprint(seed, n_agents, partner):
    rng = np.random.default_rng(seed)
    lm = _sphere(int(rng.integers(20, 150)), float(rng.uniform(0.5, 2)), seed)
    starts = []
    while len(starts) < n_agents:
        p = rng.uniform(-6, 6, size=3)
        if np.linalg.norm(p) > 2.5 and all(np.linalg.norm(p - q) > 0.5 for q, _ in starts):
            starts.append((p, rng.normal(size=3)))
    m = _mission(starts, {"duration": 15, "seed": int(seed % 1000),
                          "exchange": {"partner": partner, "min_interval": 0.5}})
    r = plan(m, lm)
    total = np.nansum(r.cov_agents, axis=1)
    assert (np.diff(total) >= -1e-9 * np.abs(total[:-1]) - 1e-9).all()
    assert r.present[r.owner].all()
    if r.converged:
        fps = [agent_footprint(a) for a in m.agents]
        ids = np.flatnonzero(r.present)
        bodies = [r.positions[[j for j in ids if j != i]] for i in range(len(r.names))]
        Vs = np.stack([vis(r.positions[i], r.directions[i], fps[i], lm.positions,
                           lm.view_directions, bodies[i], 0.0) for i in ids])
        own = Vs[np.searchsorted(ids, r.owner), np.arange(len(lm))]
        assert (Vs.max(axis=0) - own <= 0.01 + 1e-9).all()  # min_gain
        total_ref, _ = total_cov(r.positions, r.directions, fps, lm.positions,
                                 lm.view_directions, r.owner, bodies, 0.0)
        np.testing.assert_allclose(total_ref, r.total, rtol=1e-9)


def test_a_camera_team_converges_certified_with_a_gimbal_and_sees_its_landmarks():
    """Two agents with a gimbal (pitch [-90, 30]) and collisions round a sphere: the plan is
    certified and every landmark its owner holds with the full view factor is seen by the
    audit."""
    lm = _sphere(200, 1.0, 5)
    starts = [((0.0, 0.0, 6.0), (0, 0, -1)), ((0.0, 0.0, -6.0), (1, 0, 0))]
    m = _mission(starts, {"duration": 120, "dt": 0.02, "max_speed": 1.0,
                          "exchange": {"min_interval": 0.5}},
                 camera={"pitch": [-90, 30]}, rho=0.5)
    r = plan(m, lm)
    assert r.converged, r.reason
    pitch = np.degrees(np.arcsin(r.directions[:, 2]))
    assert (pitch <= 30 + 1e-6).all()
    fps = [agent_footprint(a) for a in m.agents]
    for i in range(2):
        sel = r.owner == i
        F = camera_factors(r.positions[i], r.directions[i], lm.positions[sel],
                           lm.view_directions[sel], fps[i])
        seen, _ = seen_mask(r.positions[i], r.directions[i], lm.positions[sel],
                            lm.normals[sel], _audit_camera(fps[i]), None, 0.05)
        assert seen[F["Pi"] >= 1.0].all()
        assert seen.mean() > 0.3


def test_fixed_camera_and_gimbal_limits_hold_under_the_camera_footprint():
    """A fixed level camera only yaws and a gimbal stays in its limits; each agent's cov never
    decreases along its motion."""
    lm = _sphere(150, 1.0, 2)
    starts = [((4.0, 0.0, 0.5), (-1, 0, 0)), ((-4.0, 0.0, 3.0), (0.9, 0.1, -0.4))]
    raw = {"name": "t", "footprint": {"model": "camera", "D": 2.0}, "collision": {"rho": 0.5},
           "camera": {"pitch": [-60, 10]},
           "agents": [{"name": "fixed", "position": list(starts[0][0]),
                       "direction": list(starts[0][1]), "camera": {"pitch": 0}},
                      {"name": "gimbal", "position": list(starts[1][0]),
                       "direction": list(starts[1][1])}],
           "planner": {"duration": 20, "dt": 0.02}}
    r = plan(parse_mission(raw, Path("/virtual/t.yaml")), lm)
    pitch = np.degrees(np.arcsin(np.clip(r.path_U[:, :, 2], -1, 1)))
    np.testing.assert_allclose(pitch[:, 0], 0.0, atol=1e-9)
    assert (pitch[:, 1] >= -60 - 1e-6).all() and (pitch[:, 1] <= 10 + 1e-6).all()
    moving = np.diff(r.cov_t) > 0
    d = np.diff(r.cov_agents, axis=0)[moving]
    assert (np.isnan(d) | (d >= -1e-9 * (np.abs(r.cov_agents[:-1][moving]) + 1))).all()


def test_line_of_sight_with_the_camera_footprint():
    """The agent behind a wall faces the landmarks' backs: the camera footprint already gives
    them to the agent in front, and with line of sight none is left out of its owner's sight."""
    from covplan.io.surface import Surface

    v = np.array([[x, y, z] for z in (0.0, 2.0) for y in (-2.0, 2.0) for x in (-0.1, 0.1)])
    v = v[[0, 1, 3, 2, 4, 5, 7, 6]]
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                  [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    wall = Surface(v, f, "mesh")
    rng = np.random.default_rng(0)
    P = np.column_stack([np.full(30, 0.1), rng.uniform(-1.5, 1.5, 30), rng.uniform(0.3, 1.7, 30)])
    lm = Landmarks(P, np.tile([1.0, 0.0, 0.0], (30, 1)))
    raw = {"name": "wall", "footprint": {"model": "camera", "D": 2.0}, "collision": {"rho": 0.0},
           "agents": [{"name": "behind", "position": [-3.0, 0.0, 1.0], "direction": [1, 0, 0]},
                      {"name": "front", "position": [5.0, 0.0, 1.0], "direction": [-1, 0, 0]}],
           "planner": {"duration": 30, "initial_assignment": "first", "line_of_sight": True}}
    r = plan(parse_mission(raw, Path("/virtual/wall.yaml")), lm, surface=wall)
    assert (r.owner == 1).all() and r.blocked is not None and r.blocked[1] == 0
    assert r.converged, r.reason
    d = np.linalg.norm(P - r.positions[1], axis=1)
    assert ((d >= 1.0) & (d <= 3.0)).all()  # the band [0.5 D, 1.5 D]


def test_a_camera_agents_turn_memory_does_not_depend_on_call_length(monkeypatch):
    """A camera agent's turn scale (advance's cache columns kernels.TURN_COLS) is kept across
    kernel calls: the plan is the same bit for bit with calls of a single step, the memory is
    used (some agent turns below the full scale), and a paper agent beside it never uses
    it."""
    import covplan.plan.planner as pl

    rng = np.random.default_rng(0)  # a tower (radius 10 m) seen from 6 m out, D = 5 m
    th, z = rng.uniform(0, 2 * np.pi, 4000), rng.uniform(0, 40, 4000)
    n = np.column_stack([np.cos(th), np.sin(th), np.zeros(4000)])
    lm = Landmarks(np.column_stack([10 * n[:, :2], z]), n)
    a = 2 * np.pi * np.arange(4) / 4 + 0.3
    raw = {"name": "t", "footprint": {"model": "camera", "D": 5.0}, "collision": {"rho": 0.5},
           "agents": [{"name": f"a{k}", "position": [16 * np.cos(a[k]), 16 * np.sin(a[k]),
                                                     5 + 10 * k],
                       "direction": [-np.cos(a[k]), -np.sin(a[k]), 0.0]} for k in range(4)],
           "planner": {"duration": 6.0, "dt": 0.02, "max_speed": 2.0,
                       "exchange": {"min_interval": 0.5, "max_interval": 1.0}}}
    raw["agents"][3]["footprint"] = {"model": "paper"}
    m = parse_mission(raw, Path("/virtual/t.yaml"))
    original = kernels.advance
    at = kernels.advance.py_func.__code__.co_varnames.index("cache")
    halvings = []

    def advance(*args):
        out = original(*args)
        halvings.append(args[at][:, 7].copy())
        return out

    monkeypatch.setattr(kernels, "advance", advance)
    runs = []
    for seconds in (pl.CALL_SECONDS, 1e-9):
        monkeypatch.setattr(pl, "CALL_SECONDS", seconds)
        runs.append(plan(m, lm))
    h = np.array(halvings)
    assert h[:, :3].max() > 0 and (h[:, 3] == 0).all()
    a, b = runs
    assert a.steps == b.steps
    assert np.array_equal(a.path_P, b.path_P) and np.array_equal(a.path_U, b.path_U)
    assert np.array_equal(a.owner, b.owner)
