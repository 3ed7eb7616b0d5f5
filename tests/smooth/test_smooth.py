"""`covplan smooth`: TOPPRA references that respect their bounds, on one clock, kept apart."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from cp_helpers import ROOT, golden_table, golden_text
from hypothesis import example, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from covplan.cli import app
from covplan.io.landmarks import Landmarks, write_landmarks
from covplan.smooth.folder import read_trajectories
from covplan.smooth.smooth import MovingStart, SmoothOptions, smooth_agent, smooth_from, yaw_pitch

runner = CliRunner()
TOL = 1 + 1e-3


@pytest.fixture(scope="module", params=["paper_sim", "frost_lab"])
def pipeline(request, tmp_path_factory):
    d = tmp_path_factory.mktemp(request.param)
    mission = ROOT / f"missions/{request.param}.yaml"
    r = runner.invoke(app, ["plan", str(mission), "-o", str(d / "plan")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["smooth", str(d / "plan"), "-o", str(d / "traj"), "--mission",
                            str(mission)])
    assert r.exit_code == 0, r.output
    return request.param, d


def test_references_respect_every_bound(pipeline):
    _, d = pipeline
    tr = read_trajectories(d / "traj")
    opt = tr.doc["parameters"]
    plan = yaml.safe_load((d / "plan" / "plan.yaml").read_text())
    final = {a["name"]: a for a in plan["agents"]}
    from covplan.plan.folder import read_plan

    planned = read_plan(d / "plan").paths
    for name, a in tr.agents.items():
        assert (np.linalg.norm(a["vel"], axis=1) <= opt["speed"] * TOL).all(), name
        assert (np.linalg.norm(a["acc"], axis=1) <= opt["accel"] * TOL).all(), name
        assert (np.abs(a["yaw_rate"]) <= opt["yaw_rate"] * TOL).all(), name
        np.testing.assert_allclose(np.diff(a["t"]), 1 / opt["rate"], atol=1e-6)
        assert np.allclose(a["vel"][0], 0) and np.allclose(a["vel"][-1], 0)
        np.testing.assert_allclose(a["pos"][-1], final[name]["position"], atol=1e-3)
        np.testing.assert_allclose(a["pos"][0], planned[name][1][0], atol=1e-6)
        u = np.array(final[name]["direction"])
        if np.hypot(u[0], u[1]) > 0.1:  # heading defined
            dyaw = (a["yaw"][-1] - np.arctan2(u[1], u[0]) + np.pi) % (2 * np.pi) - np.pi
            assert abs(dyaw) < 1e-3, name
        np.testing.assert_allclose(a["pitch"][-1], np.arcsin(u[2]), atol=1e-3)
        # the pitch comes from the constrained u: never outside the camera's limits
        lim = final[name].get("camera_pitch_deg")
        if lim is not None:
            pitch = np.degrees(a["pitch"])
            assert pitch.min() >= lim[0] - 1e-6 and pitch.max() <= lim[1] + 1e-6, name
        # deviation from the planned path
        from scipy.spatial import cKDTree

        dist, _ = cKDTree(planned[name][1]).query(a["pos"])
        assert dist.max() <= 0.02, (name, dist.max())


def test_fleet_kept_apart_on_the_common_clock(pipeline):
    _, d = pipeline
    tr = read_trajectories(d / "traj")
    rho = yaml.safe_load((d / "plan" / "plan.yaml").read_text())["parameters"]["collision"]["rho"]
    names = tr.names
    t = tr.agents[names[0]]["t"]
    for a in names:
        assert np.array_equal(tr.agents[a]["t"], t)  # one clock, same ticks
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            d_ = np.linalg.norm(tr.agents[a]["pos"] - tr.agents[b]["pos"], axis=1)
            assert d_.min() >= rho


def test_golden(pipeline, update_golden):
    mission, d = pipeline
    text = (d / "traj" / "smooth.yaml").read_text()
    gold = yaml.safe_load(golden_text(f"smooth/{mission}.smooth.yaml", text, update_golden))
    doc = yaml.safe_load(text)
    assert doc["parameters"] == gold["parameters"]
    for a, b in zip(doc["agents"], gold["agents"], strict=True):
        assert a["name"] == b["name"] and a["waypoints"] == b["waypoints"]
        for key in ("duration", "path_length", "max_speed", "max_deviation"):
            np.testing.assert_allclose(a[key], b[key], rtol=1e-3, atol=1e-4, err_msg=key)
    tr = read_trajectories(d / "traj")
    rows = []
    for k, name in enumerate(tr.names):
        a = tr.agents[name]
        sel = np.arange(0, len(a["t"]), 100)
        rows.append(np.column_stack([np.full(len(sel), k), a["t"][sel], a["pos"][sel],
                                     a["vel"][sel], a["yaw"][sel]]))
    golden_table(f"smooth/{mission}.trajectories.csv",
                 ["agent", "t", "x", "y", "z", "vx", "vy", "vz", "yaw"], np.vstack(rows),
                 update_golden, atol=2e-3)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.2, 2.0), st.floats(0.3, 3.0))
def test_speed_never_exceeds_its_bound(seed, speed, accel):
    """Random planner-like flows with sharp turns: every bound holds at every sample."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 6))
    corners = np.cumsum(rng.normal(size=(n, 3)) * 1.5, axis=0)
    P = np.vstack([np.linspace(corners[k], corners[k + 1], 200) for k in range(n - 1)])
    U = rng.normal(size=3) + np.cumsum(rng.normal(size=(len(P), 3)) * 0.01, axis=0)
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    t = np.arange(len(P)) * 0.01
    opt = SmoothOptions(speed=speed, accel=accel, yaw_rate=1.0, rate=100)
    a = smooth_agent("x", t, P, U, opt)
    assert (np.linalg.norm(a.velocity, axis=1) <= speed * TOL).all()
    assert (np.linalg.norm(a.acceleration, axis=1) <= accel * TOL).all()
    assert (np.abs(a.yaw_rate) <= 1.0 * TOL).all()
    np.testing.assert_allclose(a.position[-1], P[-1], atol=1e-9)
    np.testing.assert_allclose(a.velocity[[0, -1]], 0.0)


def test_degenerate_paths():
    opt = SmoothOptions()
    P = np.tile([1.0, 2.0, 3.0], (50, 1))
    U = np.tile([1.0, 0, 0], (50, 1))
    a = smooth_agent("still", np.arange(50) * 0.01, P, U, opt)  # never moves: a hold
    assert a.hold and a.duration == 0 and np.allclose(a.position, [1, 2, 3])
    P2 = np.array([[0, 0, 1.0], [0, 0, 1.0], [1, 0, 1.0], [1, 0, 1.0], [1, 0, 1.0]])  # duplicates
    b = smooth_agent("dup", np.arange(5) * 0.01, P2, np.tile([1.0, 0, 0], (5, 1)), opt)
    assert not b.hold and np.allclose(b.position[-1], [1, 0, 1])
    c = smooth_agent("two", np.array([0.0, 1.0]), P2[[0, 2]], np.tile([0, 1.0, 0], (2, 1)), opt)
    assert np.allclose(c.position[-1], [1, 0, 1]) and c.duration > 2.0  # 1 m at <= 0.5 m/s
    # a turn on the spot is a path too
    U3 = np.column_stack([np.cos(np.linspace(0, 1.5, 50)), np.sin(np.linspace(0, 1.5, 50)),
                          np.zeros(50)])
    d = smooth_agent("turn", np.arange(50) * 0.01, P, U3, opt)
    assert not d.hold and abs(d.yaw[-1] - 1.5) < 1e-6 and (np.abs(d.yaw_rate) <= 1.0 * TOL).all()


def test_yaw_is_held_while_looking_straight_down():
    U = np.array([[1.0, 0, 0], [0.7, 0.7, 0.0], [0.1, -0.1, -1.0], [0, 0, -1.0]])
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    yaw, pitch = yaw_pitch(U)
    np.testing.assert_allclose(yaw, [0, np.pi / 4, np.pi / 4, np.pi / 4])
    np.testing.assert_allclose(pitch[-1], -np.pi / 2)


def _synthetic_plan(folder, paths, rho):
    """A minimal plan folder for agents with given flows {name: (t, P, U)}."""
    folder.mkdir()
    names = list(paths)
    doc = {"agents": [{"name": n, "present": True, "position": paths[n][1][-1].tolist(),
                       "direction": paths[n][2][-1].tolist()} for n in names],
           "parameters": {"collision": {"rho": rho}}, "separation": {"min_between_agents": None}}
    (folder / "plan.yaml").write_text(yaml.safe_dump(doc))
    lines = ["agent,t,x,y,z,ux,uy,uz"]
    for n in names:
        t, P, U = paths[n]
        lines += [f"{n},{t[k]:.4f}," + ",".join(f"{x:.6f}" for x in (*P[k], *U[k]))
                  for k in range(len(t))]
    (folder / "paths.csv").write_text("\n".join(lines) + "\n")
    write_landmarks(folder / "landmarks.ply", Landmarks(np.zeros((1, 3)), np.array([[0, 0, 1.0]])))
    (folder / "assignment.csv").write_text(f"landmark,agent\n0,{names[0]}\n")


def test_crossing_paths_are_resolved_by_a_delay(tmp_path):
    t = np.linspace(0, 8, 801)
    s = np.linspace(-2, 2, 801)
    z = np.zeros(801)
    paths = {"a": (t, np.column_stack([s, z, z + 1]), np.tile([1.0, 0, 0], (801, 1))),
             "b": (t, np.column_stack([z, s, z + 1]), np.tile([0, 1.0, 0], (801, 1)))}
    _synthetic_plan(tmp_path / "plan", paths, rho=0.5)
    r = runner.invoke(app, ["smooth", str(tmp_path / "plan"), "-o", str(tmp_path / "traj")])
    assert r.exit_code == 0, r.output
    assert "delayed" in r.output
    tr = read_trajectories(tmp_path / "traj")
    doc = tr.doc
    assert any(a["delay"] > 0 for a in doc["agents"]) and doc["resolutions"]
    d = np.linalg.norm(tr.agents["a"]["pos"] - tr.agents["b"]["pos"], axis=1)
    assert d.min() >= 0.5
    # without resolution they would meet: the same references with no delay
    undelayed = [a for a in doc["agents"] if a["delay"] > 0][0]
    assert undelayed["delay"] >= 0.5


def test_unresolvable_conflict_names_the_pair_and_time(tmp_path):
    t = np.linspace(0, 4, 401)
    z = np.zeros(401)
    s = np.linspace(-1, 1, 401)
    # b sits on a's path the whole time: no delay of either helps
    paths = {"a": (t, np.column_stack([s, z, z + 1]), np.tile([1.0, 0, 0], (401, 1))),
             "b": (t[:2], np.array([[0.0, 0.1, 1.0], [0.0, 0.1, 1.0]]), np.tile([1.0, 0, 0], (2, 1)))}
    _synthetic_plan(tmp_path / "plan", paths, rho=0.5)
    r = runner.invoke(app, ["smooth", str(tmp_path / "plan"), "-o", str(tmp_path / "traj")])
    assert r.exit_code == 2, r.output
    assert "agents 'a' and 'b' come" in r.output and "at t=" in r.output
    assert not (tmp_path / "traj").exists()


@pytest.mark.parametrize("breakage,message", [
    ("missing paths", "paths.csv is missing"),
    ("missing plan.yaml", "plan.yaml is missing"),
    ("bad header", "expected columns agent,t,x,y,z,ux,uy,uz"),
    ("bad number", "line 3: column 't': expected a number"),
    ("not a folder", "no such plan folder"),
])
def test_bad_plan_folder(tmp_path, breakage, message):
    t = np.linspace(0, 2, 21)
    P = np.column_stack([t, t * 0, t * 0 + 1])
    _synthetic_plan(tmp_path / "plan", {"a": (t, P, np.tile([1.0, 0, 0], (21, 1)))}, rho=0.5)
    plan = tmp_path / "plan"
    if breakage == "missing paths":
        (plan / "paths.csv").unlink()
    elif breakage == "missing plan.yaml":
        (plan / "plan.yaml").unlink()
    elif breakage == "bad header":
        text = (plan / "paths.csv").read_text().replace("agent,t,x", "agent,time,x")
        (plan / "paths.csv").write_text(text)
    elif breakage == "bad number":
        lines = (plan / "paths.csv").read_text().splitlines()
        lines[2] = lines[2].replace("0.", "zero.", 1)
        (plan / "paths.csv").write_text("\n".join(lines) + "\n")
    else:
        plan = tmp_path / "nothing"
    r = runner.invoke(app, ["smooth", str(plan), "-o", str(tmp_path / "traj")])
    assert r.exit_code == 2, r.output
    assert message in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "traj").exists()


def test_a_many_agent_fleet_is_kept_apart_with_progress():
    """40 agents (the bench covers 200): rows of agents crossing columns of agents, so that
    pairs meet; every pair ends at least rho apart on the common clock (checked here pair by
    pair, the N^2 way the k-d trees replace), and progress reaches the separation check."""
    from covplan.smooth.smooth import closest_pair, mission_clock, smooth

    n_side, rho = 20, 0.5
    t = np.linspace(0, 8, 301)
    s = np.linspace(-8, 8, 301)  # every start and end lies outside the lanes' square
    z = np.full(301, 2.0)
    paths = {}
    for k in range(n_side):
        off = -6 + 12 * (k + 0.5) / n_side  # lanes 0.6 m apart
        paths[f"r{k}"] = (t, np.column_stack([s, np.full(301, off), z]), np.tile([1.0, 0, 0], (301, 1)))
        paths[f"c{k}"] = (t, np.column_stack([np.full(301, off + 0.3), s[::-1], z + 0.1]),
                          np.tile([0, -1.0, 0], (301, 1)))
    seen = []
    opt = SmoothOptions(speed=2.0, accel=2.0, rate=50, max_delay=200.0)
    res = smooth(list(paths), paths, set(), rho, np.inf, opt, lambda text, f: seen.append(f))
    tc, pos = mission_clock(res.agents, opt.rate)
    n = pos.shape[1]
    brute = min(np.linalg.norm(pos[:, a] - pos[:, b], axis=1).min()
                for a in range(n) for b in range(a + 1, n))
    assert brute >= rho
    assert np.isclose(res.min_separation, brute)
    assert res.resolutions  # the crossings did meet: delays were needed
    assert seen and max(seen) <= 1.0 and seen == sorted(seen)
    # and the same check without delays finds the crossings the delays resolved
    for a in res.agents:
        a.delay = 0.0
    tc, pos = mission_clock(res.agents, opt.rate)
    d, *_ , close = closest_pair(tc, pos, [a.name for a in res.agents],
                                 np.ones(pos.shape[:2], dtype=bool), rho)
    assert d < rho and close


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 1.0), st.floats(0.3, 2.0),
       st.floats(-1.0, 1.0))
# starts turning at the yaw-rate bound, with the yaw rate overshooting it between TOPPRA's
# gridpoints just after the start (0) and near the path's end (1): no parameterization
# until the start's yaw rate could be lowered under a tightened bound
@example(0, 0.5, 1.0, 1.0)
@example(1, 0.5, 1.0, -1.0)
def test_a_moving_start_continues_its_motion_without_a_jump(seed, frac, accel, yaw_rate):
    """smooth_from (re-planning in flight): from any current velocity within the speed
    bound (any direction against the new path: on, across, back) the references start at
    the given position and velocity, keep every bound at every sample and stop at the
    path's end."""
    rng = np.random.default_rng(seed)
    speed = 0.5
    n = int(rng.integers(2, 5))
    corners = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    P = np.vstack([np.linspace(corners[k], corners[k + 1], 100) for k in range(n - 1)])
    U = rng.normal(size=3) + np.cumsum(rng.normal(size=(len(P), 3)) * 0.01, axis=0)
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    v = rng.normal(size=3)
    v *= frac * speed / np.linalg.norm(v)
    yaw0 = float(np.arctan2(U[0, 1], U[0, 0])) + 2 * np.pi * int(rng.integers(-2, 3))
    start = MovingStart(P[0] + rng.normal(size=3) * 0.01, v, yaw0, yaw_rate,
                        float(np.arcsin(U[0, 2])))
    opt = SmoothOptions(speed=speed, accel=accel, yaw_rate=1.0, rate=100)
    a = smooth_from("x", np.arange(len(P)) * 0.01, P, U, start, opt)
    dt = 1 / opt.rate
    np.testing.assert_allclose(a.position[0], start.position, atol=1e-12)
    moving = np.linalg.norm(v) >= 1e-3
    np.testing.assert_allclose(a.velocity[0], v if moving else 0.0, atol=1e-12)
    assert abs(a.yaw[0] - yaw0) < 1e-9  # on the start's branch of the unwrapped yaw
    # the start's yaw rate continued, or lowered (towards 0, never reversed) to fit the bound
    assert 0.0 <= a.yaw_rate[0] * np.sign(yaw_rate) <= abs(yaw_rate) + 1e-12 if moving \
        else a.yaw_rate[0] == 0.0
    assert np.linalg.norm(a.velocity[1] - a.velocity[0]) <= accel * dt * TOL
    assert np.linalg.norm(np.diff(a.position[:3], axis=0) / dt
                          - 0.5 * (a.velocity[:2] + a.velocity[1:3]), axis=1).max() < 0.01
    assert (np.linalg.norm(a.velocity, axis=1) <= speed * (1 + 1e-9)).all()
    assert (np.linalg.norm(a.acceleration, axis=1) <= accel * (1 + 1e-9)).all()
    assert (np.abs(a.yaw_rate) <= 1.0 * (1 + 1e-9)).all()
    np.testing.assert_allclose(a.position[-1], P[-1], atol=1e-9)
    np.testing.assert_allclose(a.velocity[-1], 0.0)
