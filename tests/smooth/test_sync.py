"""smooth.sync: plans the planner makes are plans smooth accepts; one common time map keeps the
plan's own separations where retiming each agent on its own would not."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from cp_helpers import ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from covplan.cli import app
from covplan.plan.folder import read_plan
from covplan.smooth.folder import read_trajectories
from covplan.smooth.smooth import (
    SEPARATION_TOL,
    SmoothOptions,
    closest_pair,
    mission_clock,
    plan_min_pair,
    required_separation,
    smooth,
)

runner = CliRunner()
TOL = 1 + 1e-3


def _bounds_hold(agents, opt: SmoothOptions) -> None:
    for a in agents:
        assert (np.linalg.norm(a.velocity, axis=1) <= opt.speed * TOL).all(), a.name
        assert (np.linalg.norm(a.acceleration, axis=1) <= opt.accel * TOL).all(), a.name
        assert (np.abs(a.yaw_rate) <= opt.yaw_rate * TOL).all(), a.name
        if not a.hold:
            assert np.allclose(a.velocity[0], 0) and np.allclose(a.velocity[-1], 0), a.name


def _fleet_min(agents, rate: float) -> float:
    tc, pos = mission_clock(agents, rate)
    return closest_pair(tc, pos, [a.name for a in agents], np.ones(pos.shape[:2], bool))[0]


def _crowded_plan(seed: int, n: int, duration: float):
    """Planner-like paths: n agents cross the middle of a ring, each on its own time law
    (progress (t/T)^p), one layer of altitude each, recorded every 10 ms (about 1 cm of
    motion, as the planner's steps); rho is the plan's own closest approach, so that its
    closest pair is held at exactly rho."""
    rng = np.random.default_rng(seed)
    t = np.round(np.arange(0.0, duration + 1e-9, 0.01), 4)
    paths = {}
    for k in range(n):
        ang = 2 * np.pi * k / n + rng.uniform(-0.2, 0.2)
        start = np.array([0.8 * np.cos(ang), 0.8 * np.sin(ang), 1.0 + 0.35 * k])
        goal = np.array([-start[0], -start[1], start[2]]) + rng.uniform(-0.2, 0.2, 3) * [1, 1, 0]
        w = (t / duration) ** rng.uniform(0.6, 1.8)
        w = 3 * w**2 - 2 * w**3  # at rest at both ends, as the planner's flow settles
        P = start + (goal - start) * w[:, None]
        U = -P / np.linalg.norm(P, axis=1, keepdims=True)
        paths[f"a{k}"] = (t, P, U)
    rho = plan_min_pair(list(paths), paths, set())[0]
    return paths, float(rho)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**31 - 1), st.integers(3, 5), st.floats(3.0, 5.0))
def test_every_plan_that_keeps_rho_smooths_and_keeps_rho(seed, n, duration):
    """Random crowded plans whose closest pair is at exactly rho: smooth (auto) takes every
    one, the bounds hold at every sample, and no pair comes closer than rho (to the
    tolerance) on the mission clock; a common time map for the whole team does too."""
    paths, rho = _crowded_plan(seed, n, duration)
    names = list(paths)
    opt = SmoothOptions(speed=1.0, accel=1.0, yaw_rate=1.0, rate=50)
    need = required_separation(rho)
    for o in (opt, SmoothOptions(speed=1.0, accel=1.0, yaw_rate=1.0, rate=50, sync="always")):
        res = smooth(names, paths, set(), rho, rho, o)
        _bounds_hold(res.agents, o)
        d = _fleet_min(res.agents, o.rate)
        assert d >= need and np.isclose(d, res.min_separation), (d, need)
        for a in res.agents:  # every agent ends where the plan does
            np.testing.assert_allclose(a.position[-1], paths[a.name][1][-1], atol=1e-9)
    # (always: the whole team on one map keeps the plan's closest approach, to 1 mm)
    assert res.synced == names and d >= rho - 1e-3


def test_a_common_time_map_keeps_the_plans_separations_where_independent_retiming_does_not():
    """Two agents whose plan has them cross one point, one after the other (the second
    waits at its start): retimed each on its own they would meet there; sync never delays
    a departure, auto retimes both on one map instead (no delay, the plan's own timing)."""
    t = np.round(np.arange(0.0, 6.0 + 1e-9, 0.02), 4)
    s = np.clip((t - 0.0) / 3.0, 0, 1)
    s = 3 * s**2 - 2 * s**3
    a = np.column_stack([-2 + 4 * s, np.zeros_like(t), np.ones_like(t)])  # crosses first
    r = np.clip((t - 3.0) / 3.0, 0, 1)
    r = 3 * r**2 - 2 * r**3
    b = np.column_stack([np.zeros_like(t), -2 + 4 * r, np.ones_like(t)])  # then crosses
    U = np.tile([1.0, 0, 0], (len(t), 1))
    paths = {"a": (t, a, U), "b": (t, b, U)}
    rho = 0.5
    assert plan_min_pair(["a", "b"], paths, set())[0] >= rho
    never = smooth(["a", "b"], paths, set(), rho, rho,
                   SmoothOptions(speed=1.0, accel=1.0, rate=50, sync="never"))
    assert never.resolutions and not never.synced
    assert any(a.delay > 0 for a in never.agents)
    res = smooth(["a", "b"], paths, set(), rho, rho, SmoothOptions(speed=1.0, accel=1.0,
                                                                   rate=50))
    assert res.synced == ["a", "b"] and "common time map" in res.sync_reason
    assert not res.resolutions and all(a.delay == 0 for a in res.agents)
    assert _fleet_min(res.agents, 50) >= required_separation(rho)
    _bounds_hold(res.agents, SmoothOptions(speed=1.0, accel=1.0, rate=50))


def _mission(tmp_path, agents: str, duration: float, structure: str = "sim_cylinder.ply",
             voxel: float = 0.1, extra: str = "") -> str:
    p = tmp_path / "m.yaml"
    p.write_text(f"""name: crowd
structure: {{path: {ROOT / 'examples' / structure}, voxel: {voxel}, k: 10}}
footprint: {{D: 2.5, alpha: 0.515, beta: 0.485, gamma: 1.0}}
collision: {{rho: 0.5, structure: false}}
camera: {{}}
agents: {agents}
planner:
  duration: {duration}
  dt: {0.01 if duration > 10 else 0.02}
  max_speed: 0.5
  max_turn_rate: 1.0
  seed: 0
  bounds: {{min: [-20.0, -20.0, 0.5], max: [20.0, 20.0, 40.0]}}
  exchange: {{speed_below: 0.05, min_interval: 1.0, max_interval: 5.0, partner: round-robin}}
smooth: {{speed: 0.5, accel: 1.0, yaw_rate: 1.0, rate: 50{extra}}}
""")
    return str(p)


def _check_traj(traj, rho: float) -> dict:
    tr = read_trajectories(traj)
    doc = tr.doc
    need = required_separation(rho)
    assert doc["separation"]["required"] == pytest.approx(need)
    assert doc["separation"]["min"] >= need
    # pair by pair on the common clock, from the file
    names = tr.names
    T = max(len(a["t"]) for a in tr.agents.values())
    pos = np.full((T, len(names), 3), np.nan)
    rate = tr.rate
    for i, n in enumerate(names):
        k = np.round(tr.agents[n]["t"] * rate).astype(int)
        pos[k, i] = tr.agents[n]["pos"]
    for k in range(0, T):
        ok = ~np.isnan(pos[k, :, 0])
        if ok.sum() > 1:
            from scipy.spatial import cKDTree

            d, _ = cKDTree(pos[k, ok]).query(pos[k, ok], k=2)
            assert d[:, 1].min() >= need - 1e-6, (k / rate, d[:, 1].min())
    return doc


def test_the_32_agent_unconverged_ring_smooths(tmp_path):
    """The issue's ring: 32 generated agents round the paper's cylinder, rho 0.5 m, 20 s of
    planning (not converged; its closest pair at rho). Retimed each on its own, uav4 and
    uav5 came 0.160 m apart and no delay helped; now the interacting agents share one time
    map and the whole fleet keeps rho."""
    m = _mission(tmp_path, "{count: 32, layout: ring}", 20.0)
    r = runner.invoke(app, ["plan", m, "-o", str(tmp_path / "plan")])
    assert r.exit_code == 0, r.output
    plan = yaml.safe_load((tmp_path / "plan" / "plan.yaml").read_text())
    assert plan["converged"] is False
    sep = plan["separation"]["min_between_agents"]
    assert required_separation(0.5) <= sep <= 0.5 + 1e-3  # pairs held at rho
    r = runner.invoke(app, ["smooth", str(tmp_path / "plan"), "-o", str(tmp_path / "traj"),
                            "-m", m])
    assert r.exit_code == 0, r.output
    assert "not certified" in r.output  # the unconverged plan: one warning line
    doc = _check_traj(tmp_path / "traj", 0.5)
    assert doc["sync"]["setting"] == "auto" and doc["sync"]["agents"]
    assert "common time map" in doc["sync"]["reason"]
    assert doc["plan_certificate"]["passed"] is False and doc["plan_certificate"]["failed"]
    names = read_plan(tmp_path / "plan").names
    assert set(doc["sync"]["agents"]) < set(names)  # only the agents whose paths interact


def test_a_200_agent_plan_with_pairs_at_rho_smooths(tmp_path):
    """200 generated agents on rings round the tower, rho 0.5 m: the planner holds pairs at
    rho (to its soft barrier's few mm); smooth used to refuse its own input ('come 0.500 m
    apart ..., under 0.5 m'); now it takes it (the whole team on one time map is covered
    by the property test above, at a size that keeps the suite fast)."""
    m = _mission(tmp_path, "{count: 200, layout: ring, altitude: [2.0, 4.0]}", 1.5,
                 structure="tower.stl", voxel=1.0)
    r = runner.invoke(app, ["plan", m, "-o", str(tmp_path / "plan")])
    assert r.exit_code == 0, r.output
    plan = yaml.safe_load((tmp_path / "plan" / "plan.yaml").read_text())
    sep = plan["separation"]["min_between_agents"]
    assert required_separation(0.5) <= sep < 0.5 + 1e-3, sep  # pairs at rho
    out = tmp_path / "traj"
    r = runner.invoke(app, ["smooth", str(tmp_path / "plan"), "-o", str(out), "-m", m])
    assert r.exit_code == 0, r.output
    doc = _check_traj(out, 0.5)
    assert doc["sync"]["setting"] == "auto" and len(doc["agents"]) == 200
    assert doc["separation"]["tolerance"] == SEPARATION_TOL == 0.01
