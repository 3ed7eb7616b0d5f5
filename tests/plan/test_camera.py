"""Cameras with pitch limits: the projected ascent, kernel == reference, and planning within it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from covplan.errors import InputError
from covplan.io.landmarks import Landmarks
from covplan.mission import parse_mission
from covplan.plan import kernels
from covplan.plan.model import clamp_pitch, pitch_limits, project_direction
from covplan.plan.planner import plan


def unit(v):
    return v / np.linalg.norm(v)


def pitch_of(U):
    return np.degrees(np.arcsin(np.clip(U[..., 2], -1, 1)))


limits_st = st.tuples(st.floats(-90, 90), st.floats(-90, 90)).map(sorted)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**31 - 1), limits_st, st.booleans())
def test_kernel_projection_and_clamp_equal_the_reference(seed, lim, on_bound):
    rng = np.random.default_rng(seed)
    lo, hi = pitch_limits(*np.radians(lim))
    u = unit(rng.normal(size=3))
    if on_bound and np.isfinite(lo):  # put u exactly on a bound, where projection acts
        u = clamp_pitch(np.array([u[0], u[1], -1.0]), lo, hi)
    g = rng.normal(size=3)
    ref = project_direction(u, g - (g @ u) * u, lo, hi)
    np.testing.assert_allclose(kernels.tangent_gradient(u, g, lo, hi), ref, atol=1e-12)
    # an ascent direction: never against the tangent gradient, and tangent
    assert ref @ g >= -1e-12 and abs(ref @ u) < 1e-9
    w = unit(rng.normal(size=3))
    c = w.copy()
    kernels.clamp_pitch(c, lo, hi)
    np.testing.assert_allclose(c, clamp_pitch(w, lo, hi), atol=1e-12)
    th = np.arcsin(np.clip(c[2], -1, 1))
    assert lo - 1e-12 <= th <= hi + 1e-12 and abs(np.linalg.norm(c) - 1) < 1e-12
    # the heading is kept
    if np.hypot(w[0], w[1]) > 1e-6 and np.hypot(c[0], c[1]) > 1e-6:
        assert abs(np.arctan2(c[1], c[0]) - np.arctan2(w[1], w[0])) < 1e-9


def test_fixed_camera_moves_only_in_yaw_and_bound_drops_the_outward_part():
    u = unit(np.array([1.0, 0.0, 0.0]))
    g = np.array([0.3, 0.5, -2.0])  # wants to look down and turn left
    G = project_direction(u, g - (g @ u) * u, 0.0, 0.0)
    np.testing.assert_allclose(G, [0.0, 0.5, 0.0], atol=1e-15)
    # a gimbal [-90, 30] at its upper bound: an upward pull is dropped, a downward kept
    u = np.array([np.cos(np.radians(30)), 0.0, np.sin(np.radians(30))])
    lo, hi = pitch_limits(*np.radians([-90, 30]))
    up = project_direction(u, np.array([-0.5, 0.0, np.sqrt(3) / 2]), lo, hi)
    np.testing.assert_allclose(up, 0.0, atol=1e-12)
    down = np.array([0.5, 0.0, -np.sqrt(3) / 2])
    np.testing.assert_allclose(project_direction(u, down, lo, hi), down)
    assert lo == -np.inf  # a bound at the pole constrains nothing


def ring_mission(camera, agents_cam=None, duration=12.0, starts=None, rho=0.0):
    starts = starts or [((3.0, 0.0, 1.5), (-1.0, 0.0, 0.0)), ((-3.0, 0.5, 0.5), (1.0, 0.0, 0.0)),
                        ((0.0, 3.0, 2.5), (0.0, -np.cos(np.radians(20)), -np.sin(np.radians(20))))]
    agents = []
    for i, (p, d) in enumerate(starts):
        a = {"name": f"a{i}", "position": list(map(float, p)), "direction": list(map(float, d))}
        if agents_cam and i in agents_cam:
            a["camera"] = agents_cam[i]
        agents.append(a)
    raw = {"name": "t", "footprint": {"D": 2.0}, "collision": {"rho": rho},
           "camera": camera, "agents": agents,
           "planner": {"duration": duration, "dt": 0.02, "exchange": {"min_interval": 0.5}}}
    return parse_mission(raw, Path("/virtual/t.yaml"))


def tower(n=240, seed=0):
    """Landmarks on a cylinder with a roof: the roof pulls cameras to look down."""
    rng = np.random.default_rng(seed)
    k = n * 2 // 3
    th = rng.uniform(0, 2 * np.pi, k)
    side = np.column_stack([np.cos(th), np.sin(th), rng.uniform(0, 2, k)])
    ns = np.column_stack([np.cos(th), np.sin(th), np.zeros(k)])
    r = np.sqrt(rng.uniform(0, 1, n - k))
    ph = rng.uniform(0, 2 * np.pi, n - k)
    roof = np.column_stack([r * np.cos(ph), r * np.sin(ph), np.full(n - k, 2.0)])
    nr = np.tile([0.0, 0.0, 1.0], (n - k, 1))
    return Landmarks(np.vstack([side, roof]), np.vstack([ns, nr]))


def per_agent_monotone(r):
    """cov_i never decreases along the motion (rows at one instant are an exchange)."""
    dt = np.diff(r.cov_t)
    d = np.diff(r.cov_agents, axis=0)[dt > 0]
    ref = np.abs(r.cov_agents[:-1][dt > 0]) + 1.0
    ok = np.isnan(d) | (d >= -1e-9 * ref)
    assert ok.all(), f"cov_i decreased by {np.nanmin(d):.3g}"


def test_fixed_pitch_plan_never_changes_pitch_and_gimbal_stays_in_limits():
    lm = tower()
    m = ring_mission({"pitch": [-60, 10]}, agents_cam={1: {"pitch": 0}, 2: {"pitch": -20}})
    r = plan(m, lm)
    p = pitch_of(r.path_U)
    np.testing.assert_allclose(p[:, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(p[:, 2], -20.0, atol=1e-9)
    assert (p[:, 0] >= -60 - 1e-9).all() and (p[:, 0] <= 10 + 1e-9).all()
    assert np.ptp(np.arctan2(r.path_U[:, 1, 1], r.path_U[:, 1, 0])) > 1e-3  # it yaws
    per_agent_monotone(r)
    np.testing.assert_allclose(r.pitch_limits[1], np.radians([0, 0]))


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**31 - 1), st.lists(limits_st, min_size=3, max_size=3))
def test_random_limits_and_starts_keep_limits_and_monotone_cov(seed, lims):
    rng = np.random.default_rng(seed)
    starts = []
    cams = {}
    for i, (lo, hi) in enumerate(lims):
        ang = rng.uniform(0, 2 * np.pi)
        pitch = np.radians(rng.uniform(lo, hi))
        yaw = rng.uniform(-np.pi, np.pi)
        d = (np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch))
        starts.append(((3.5 * np.cos(ang) + 0.1 * i, 3.5 * np.sin(ang), rng.uniform(0, 3)), d))
        cams[i] = {"pitch": [float(lo), float(hi)]}
    m = ring_mission({}, agents_cam=cams, duration=3.0, starts=starts)
    r = plan(m, tower(90, seed=seed % 7))
    p = pitch_of(r.path_U)
    for i, (lo, hi) in enumerate(lims):
        assert (p[:, i] >= lo - 1e-6).all() and (p[:, i] <= hi + 1e-6).all()
    per_agent_monotone(r)


def test_start_outside_the_limits_names_the_agent():
    with pytest.raises(InputError, match=r"agents\[1\]\.direction: agent 'a1' starts looking "
                                         r"at pitch -90 deg, outside .* \[-30, 30\]"):
        ring_mission({"pitch": [-30, 30]}, starts=[((3, 0, 1), (-1, 0, 0)),
                                                   ((-3, 0, 1), (0, 0, -1))])
    with pytest.raises(InputError, match=r"fixed camera at pitch 0 deg .* expected a direction "
                                         r"at pitch 0 deg, e.g. \[-1.0, 0.0, 0.0\]"):
        ring_mission({"pitch": 0}, starts=[((3, 0, 1), (-1, 0, -0.5))])


@pytest.mark.parametrize("pitch, message", [
    ([30, -30], "expected -90 <= min <= max <= 90 degrees, got \\[30, -30\\]"),
    ([-100, 0], "expected -90 <= min <= max <= 90"),
    (95, "camera.pitch: expected a number <= 90"),
    ("down", "expected a pitch in degrees or \\[min, max\\] degrees"),
])
def test_bad_camera_pitch(pitch, message):
    with pytest.raises(InputError, match=message):
        ring_mission({"pitch": pitch})


def test_agent_camera_merges_over_the_mission_camera():
    m = ring_mission({"fov_deg": 60, "pitch": [-90, 30]}, agents_cam={2: {"pitch": 0}},
                     starts=[((3, 0, 1), (-1, 0, 0)), ((-3, 0, 1), (1, 0, 0)),
                             ((0, 3, 1), (0, -1, 0))])
    assert m.agents[0].camera.pitch == (-90.0, 30.0) and m.agents[0].camera.fov_deg == 60
    assert m.agents[2].camera.pitch == (0.0, 0.0) and m.agents[2].camera.fov_deg == 60
    with pytest.raises(InputError, match="did you mean 'pitch'"):
        ring_mission({"pich": 0})


def test_converged_constrained_plan_is_a_kkt_point_and_says_which_bound_it_rests_on():
    """Recompute condition (2) with the reference model at the final poses: the projected
    u-gradient vanishes, though the free tangent gradient of the agent on its bound does not."""
    from covplan.plan.folder import pitch_bound
    from covplan.plan.model import FootprintParams, agent_cov

    lm = tower()
    starts = [((3.0, 0.0, 1.5), (-np.cos(np.radians(45)), 0.0, -np.sin(np.radians(45)))),
              ((-3.0, 0.5, 0.5), (1.0, 0.0, 0.0)),
              ((0.0, 3.0, 2.5), (0.0, -np.cos(np.radians(20)), -np.sin(np.radians(20))))]
    m = ring_mission({}, agents_cam={0: {"pitch": [-90, -40]}, 1: {"pitch": 0},
                                     2: {"pitch": -20}}, duration=40, starts=starts)
    r = plan(m, lm)
    assert r.converged, r.reason
    fp = FootprintParams(2.0, 0.515, 0.485, 1.0)
    free = []
    for i in range(3):
        sel = r.owner == i
        _, _, gu = agent_cov(r.positions[i], r.directions[i], fp, lm.positions[sel],
                             lm.view_directions[sel], np.zeros((0, 3)), 0.0)
        tang = gu - (gu @ r.directions[i]) * r.directions[i]
        G = project_direction(r.directions[i], tang, *r.pitch_limits[i])
        assert np.linalg.norm(G) / sel.sum() <= m.planner.grad_tol or r.held[i]
        free.append(np.linalg.norm(tang) / sel.sum())
    assert pitch_bound(r.directions[0], *r.pitch_limits[0]) == "max"
    assert free[0] > 10 * m.planner.grad_tol  # the bound holds it: not a free stationary point
    assert pitch_bound(r.directions[1], *r.pitch_limits[1]) == "fixed"
