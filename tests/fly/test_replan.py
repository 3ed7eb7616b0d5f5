"""In-flight reconfiguration (issue 16): the team re-plans from where it is and flies on.

"Same state" for the comparison with an offline plan: the team HOLDS the final
tessellation of ``covplan plan`` (final poses = final references at rest, landmark sets =
the plan's assignment) when X leaves at flight time T; the offline equivalent is
``covplan plan`` of the same mission with the event ``{t: T', leave: X}`` for any T' after
the plan converged (the planner holds a converged team until the event, then hands X's
landmarks over from exactly those poses and sets). A join likewise, with the spare's pose.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from cp_helpers import ROOT

from covplan.errors import InputError
from covplan.extract.extract import extract
from covplan.fly.replan import MemberState, ReplanOptions, reconfigure, retime
from covplan.mission import Event, load_mission
from covplan.plan.planner import plan
from covplan.smooth.smooth import SmoothOptions, smooth

RATE = 200.0


@pytest.fixture(scope="module")
def flown():
    """paper_sim planned and smoothed as `covplan run` does: mission, landmarks, plan,
    trajectories."""
    m = load_mission(ROOT / "missions/paper_sim.yaml")
    lm = extract(m.structure.path, m.structure.options).landmarks
    r = plan(m, lm)
    assert r.converged
    opt = SmoothOptions.from_mission(m.smooth)
    paths = {n: (r.path_t, r.path_P[:, i], r.path_U[:, i]) for i, n in enumerate(r.names)}
    sr = smooth(r.names, paths, set(), m.collision.rho, r.min_separation, opt)
    assert all(a.start == 0 and a.delay == 0 for a in sr.agents)
    return m, lm, r, {a.name: a for a in sr.agents}


def state(a, tm: float) -> MemberState:
    """Agent trajectory a's reference at mission time tm as the fly loop reports it (the
    planner starts from the reference pose; the camera direction from yaw and pitch)."""
    k = int(round(tm * RATE))
    moving = k < len(a.t) - 1
    k = min(k, len(a.t) - 1)
    y, p = float(a.yaw[k]), float(a.pitch[k])
    u = np.array([np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), np.sin(p)])
    v = a.velocity[k] if moving else np.zeros(3)
    return MemberState(a.name, a.position[k], v, u, a.position[k], v, a.acceleration[k], y,
                       float(a.yaw_rate[k]) if moving else 0.0, p)


def owners_of(r) -> dict[str, np.ndarray]:
    return {n: np.flatnonzero(r.owner == i) for i, n in enumerate(r.names)}


def check_flyable(rc, states, m):
    """Continuity at t_switch, bounds at every sample, separation, certificate, owners."""
    sm = m.smooth
    dt = 1.0 / RATE
    by = {s.name: s for s in states}
    t0 = next(iter(rc.references.values()))["t"]
    assert abs(t0[0] - rc.t_switch) < 1e-12
    for name, R in rc.references.items():
        np.testing.assert_allclose(R["t"], t0)
        s = by[name]
        np.testing.assert_allclose(R["pos"][0], s.ref_position, atol=1e-12)
        np.testing.assert_allclose(R["vel"][0], s.ref_velocity, atol=1e-12)
        # no jump between the first samples: within what the bounds allow in one period
        assert np.linalg.norm(R["vel"][1] - R["vel"][0]) <= sm.accel * dt * 1.01, name
        assert np.linalg.norm(R["pos"][1] - R["pos"][0] - R["vel"][0] * dt) <= \
            0.5 * sm.accel * dt**2 * 1.01 + 1e-9, name
        speed = np.linalg.norm(R["vel"], axis=1)
        assert speed.max() <= sm.speed * (1 + 1e-9), name
        assert np.linalg.norm(R["acc"], axis=1).max() <= sm.accel * (1 + 1e-9), name
        assert np.abs(R["yaw_rate"]).max() <= sm.yaw_rate * (1 + 1e-9), name
        # velocity is the derivative of position: finite differences agree along the way
        fd = np.diff(R["pos"], axis=0) / dt
        mid = 0.5 * (R["vel"][1:] + R["vel"][:-1])
        assert np.abs(fd - mid).max() < 0.01, name
        assert np.allclose(R["vel"][-1], 0) and np.isclose(np.abs(R["yaw_rate"][-1]), 0)
        # ends at its new planner pose
        i = rc.plan.names.index(name)
        np.testing.assert_allclose(R["pos"][-1], rc.plan.positions[i], atol=1e-9)
    assert rc.min_separation >= m.collision.rho
    P = np.stack([R["pos"] for R in rc.references.values()], axis=1)
    d = np.linalg.norm(P[:, :, None] - P[:, None], axis=3)
    d[:, np.arange(len(rc.names)), np.arange(len(rc.names))] = np.inf
    assert d.min() >= m.collision.rho and np.isclose(d.min(), rc.min_separation)
    assert rc.converged and rc.certificate["passed"], rc.plan.reason
    held = np.sort(np.concatenate(list(rc.owners.values())))
    np.testing.assert_array_equal(held, np.arange(len(rc.plan.owner)))
    assert set(rc.owners) == set(rc.names) == set(rc.references)


def test_a_leave_while_holding_matches_the_offline_plan_with_that_leave(flown):
    m, lm, r, trajs = flown
    end = max(a.duration for a in trajs.values())
    states = [state(a, end + 2.0) for a in trajs.values()]
    assert all(np.allclose(s.ref_velocity, 0) for s in states)
    rc = reconfigure(m, lm, owners_of(r), states, ["uav2"], [], end + 1.0, end + 2.0, RATE,
                     ReplanOptions(), reason="link lost")
    assert rc.names == ("uav1", "uav3", "uav4") and rc.left == ("uav2",)
    check_flyable(rc, states, m)
    # the leaver's part included (directions rebuilt from yaw and pitch: float rounding)
    np.testing.assert_allclose(rc.cov_before, r.total, rtol=1e-7)
    offline = plan(dataclasses.replace(m, events=(Event(r.t_end + 5.0, leave="uav2"),)), lm)
    assert offline.converged
    assert abs(rc.cov_after - offline.total) <= 0.01 * abs(offline.total)
    assert rc.cov_after < rc.cov_before  # three drones see the cylinder worse than four
    # deterministic: the same input gives the same references
    again = reconfigure(m, lm, owners_of(r), states, ["uav2"], [], end + 1.0, end + 2.0, RATE,
                        ReplanOptions())
    for n in rc.names:
        np.testing.assert_array_equal(again.references[n]["pos"], rc.references[n]["pos"])


def test_a_leave_mid_flight_starts_from_the_moving_references_and_retimes(flown):
    m, lm, r, trajs = flown
    t_switch = 5.0
    states = [state(a, t_switch) for a in trajs.values()]
    assert min(np.linalg.norm(s.ref_velocity) for s in states) > 0.05  # all moving
    rc = reconfigure(m, lm, owners_of(r), states, ["uav3"], [], 4.0, t_switch, RATE,
                     ReplanOptions(), reason="battery 18% < reserve 20%")
    check_flyable(rc, states, m)
    # the leaver's landmarks went to the members that see them best (the planner's own
    # hand-over), and the new tessellation covers better than that first hand-over
    assert rc.cov_after >= float(np.nansum(rc.plan.cov_agents[1])) - 1e-9
    # the switch missed: the same plan smoothed from where the old references are later
    later = [state(a, t_switch + 0.5) for a in trajs.values() if a.name != "uav3"]
    rt = retime(rc, later, t_switch + 0.5, RATE)
    assert rt.plan is rc.plan and rt.cov_after == rc.cov_after
    check_flyable(rt, later, m)


def test_a_spare_joins_as_the_planners_join_event_does(flown):
    m, lm, r, trajs = flown
    end = max(a.duration for a in trajs.values())
    states = [state(a, end + 2.0) for a in trajs.values()]
    here = np.array([0.0, -2.6, 1.2])
    spare = MemberState("spare1", here, np.zeros(3), np.array([0.0, 1.0, 0.0]), here,
                        np.zeros(3), np.zeros(3), float(np.pi / 2), 0.0, 0.0)
    rc = reconfigure(m, lm, owners_of(r), states, [], [spare], end + 1.0, end + 2.0, RATE,
                     ReplanOptions(), reason="spare")
    assert rc.joined == ("spare1",) and "spare1" in rc.names
    check_flyable(rc, [*states, spare], m)
    assert len(rc.owners["spare1"]) > 0  # it started with none and won some by exchanges
    joiner = dataclasses.replace(m.agents[0], name="spare1", position=tuple(here),
                                 direction=(0.0, 1.0, 0.0))
    offline = plan(dataclasses.replace(m, events=(Event(r.t_end + 5.0, join=joiner),)), lm)
    assert abs(rc.cov_after - offline.total) <= 0.01 * abs(offline.total)
    assert rc.cov_after > rc.cov_before


def test_inconsistent_input_is_one_clear_error(flown):
    m, lm, r, trajs = flown
    states = [state(a, 0.0) for a in trajs.values()]
    own = owners_of(r)
    with pytest.raises(InputError, match="'uav9' leaves but is not a member"):
        reconfigure(m, lm, own, states, ["uav9"], [], 0.0, 0.0, RATE, ReplanOptions())
    with pytest.raises(InputError, match="held by nobody"):
        reconfigure(m, lm, {**own, "uav1": own["uav1"][1:]}, states, ["uav2"], [], 0.0, 0.0,
                    RATE, ReplanOptions())
    close = dataclasses.replace(states[0], name="spare", position=states[0].position + 0.1)
    with pytest.raises(InputError, match="would join"):
        reconfigure(m, lm, own, states, [], [close], 0.0, 0.0, RATE, ReplanOptions())


def _refs(a) -> dict[str, np.ndarray]:
    """An agent trajectory as the fly loop's reference columns (mission clock)."""
    return {"t": np.asarray(a.t, dtype=float), "pos": a.position, "vel": a.velocity,
            "acc": a.acceleration, "yaw": a.yaw, "yaw_rate": a.yaw_rate, "pitch": a.pitch}


def _closest(sets: list[dict[str, np.ndarray]]) -> float:
    n = min(len(s["t"]) for s in sets)
    P = np.stack([s["pos"][:n] for s in sets], axis=1)
    return min(float(np.linalg.norm(P[:, i] - P[:, j], axis=1).min())
               for i in range(len(sets)) for j in range(i + 1, len(sets)))


def test_the_team_stops_along_its_references_on_one_time_map_and_goes_on(flown):
    """The pause a team change starts with (covplan.fly.pause): from the moving references
    (position and velocity continuous) to still poses on them, within the added acceleration,
    every member on one time map (no pair closer than over the same stretch of their
    references); resumed, the references go on shifted by the pause; new references that
    start later are joined on one evenly sampled set."""
    from covplan.fly.pause import grid, paused, stop_time, then
    from covplan.fly.state import ref_at

    _, _, _, trajs = flown
    src = [_refs(a) for a in trajs.values()]
    t_b, accel = 5.0, 0.5
    assert min(float(np.linalg.norm(ref_at(s, t_b, RATE)[1])) for s in src) > 0.05  # moving
    T = stop_time(src, t_b, accel, 0.01)
    assert T > 0.05
    stops = [paused(s, t_b, T, RATE) for s in src]
    for s, b in zip(src, stops, strict=True):
        np.testing.assert_allclose(b["pos"][0], ref_at(s, t_b, RATE)[0], atol=1e-9)
        np.testing.assert_allclose(b["vel"][0], ref_at(s, t_b, RATE)[1], atol=1e-9)
        assert np.all(b["vel"][-1] == 0) and b["yaw_rate"][-1] == 0
        np.testing.assert_allclose(b["pos"][-1], [np.interp(t_b + T / 2, s["t"], s["pos"][:, i])
                                                  for i in range(3)], atol=1e-9)
        # the velocity is the positions' own, and the slowing down adds at most accel
        fd = np.diff(b["pos"], axis=0) * RATE
        np.testing.assert_allclose(fd, (b["vel"][1:] + b["vel"][:-1]) / 2, atol=0.02)
        added = np.linalg.norm(np.diff(b["vel"], axis=0) * RATE, axis=1).max()
        assert added <= float(np.linalg.norm(s["acc"], axis=1).max()) + accel + 0.05
        # yaw continuous (the references' own branch)
        assert np.abs(np.diff(b["yaw"])).max() < 0.1
    window = [{"t": s["t"][k], "pos": s["pos"][k]} for s in src
              for k in [(s["t"] >= t_b - 1e-9) & (s["t"] <= t_b + T + 1e-9)]]
    assert _closest(stops) >= _closest(window) - 1e-9
    # resumed 3 s after the stop: the references again, 3 s + T later
    t_go = t_b + T + 3.0
    for s in src:
        go = paused(s, t_b, T, RATE, t_go)
        assert np.abs(np.diff(go["t"]) - 1 / RATE).max() < 1e-9
        for w in (t_go + T + 0.5, t_go + T + 2.0):
            p, v = ref_at(go, w, RATE)[:2]
            q = [np.interp(w - (t_go - t_b), s["t"], s["pos"][:, i]) for i in range(3)]
            np.testing.assert_allclose(p, q, atol=0.01)  # (ref_at: the nearest sample)
        # still from the stop to t_go
        mid = (go["t"] > t_b + T) & (go["t"] < t_go)
        assert mid.any() and np.all(go["vel"][mid] == 0)
    # new references from a later switch, after the stop held
    t_sw = grid(t_b + T + 1.234, t_b, RATE)
    assert t_sw >= t_b + T + 1.234 and abs((t_sw - t_b) * RATE - round((t_sw - t_b) * RATE)) < 1e-6
    new = {**{c: np.repeat(stops[0][c][-1:], 50, axis=0) for c in stops[0]},
           "t": t_sw + np.arange(50) / RATE}
    j = then(stops[0], new, RATE)
    assert np.abs(np.diff(j["t"]) - 1 / RATE).max() < 1e-9 and j["t"][0] == t_b
    assert np.abs(j["pos"][len(stops[0]["t"]):] - stops[0]["pos"][-1]).max() < 1e-12
    assert np.all(j["vel"][len(stops[0]["t"]) - 1:] == 0)


def _team(tmp_path, n: int = 3):
    """A fleet of n streaming members on straight references (test_fly.make_traj, 4 m in x
    over 4 s), the mission clock at 1 s (all moving), and its Reconfigurer."""
    import time
    from types import SimpleNamespace

    from test_fly import make_traj

    from covplan.fly.options import FlyOptions
    from covplan.fly.reconfigure import Reconfigurer
    from covplan.fly.state import Fleet, VehicleRun
    from covplan.smooth.folder import read_trajectories

    make_traj(tmp_path / "traj", n, length=4.0)
    traj = read_trajectories(tmp_path / "traj")
    fleet = Fleet(traj, FlyOptions(reconfigure_lead=0.5), None, None)
    fleet.t0 = time.monotonic() - 1.0
    fleet.go.set()
    for name in traj.names:
        link = SimpleNamespace(vel_ned=np.zeros(3))
        fleet.runs.append(VehicleRun(name, link, None, traj.agents[name], phase="stream"))  # type: ignore[arg-type]
    reconf = Reconfigurer(fleet, None)
    reconf.replan = object()  # type: ignore[assignment]
    reconf.owners = {name: np.array([k]) for k, name in enumerate(traj.names)}
    return fleet, reconf, traj


def test_a_late_re_planning_starts_the_new_references_from_the_stop_when_ready(tmp_path):
    """The re-planning takes 1.5 s, past its switch time (detection + 0.5 s lead): the team
    stopped along its references meanwhile, and the new references (still at the stop at
    their start) begin when they are ready, joined to the stop without a jump; never in the
    past (no jump ahead along them)."""
    import time

    from covplan.fly.replan import Reconfiguration
    from covplan.fly.state import ref_at

    fleet, reconf, traj = _team(tmp_path)
    rate = traj.rate
    asked = {}

    class Slow:
        def call(self, fn, owners, states, left, joined, t, t_switch, rate_, reason=""):
            time.sleep(1.5)
            asked.update(t_switch=t_switch, states={s.name: s for s in states})
            refs = {}
            for s in states:  # 2 s of climbing 1 m from the stop, then holding
                k = np.arange(int(2 * rate_) + 1)
                u = k / k[-1]
                z = 1.0 * (10 * u**3 - 15 * u**4 + 6 * u**5)
                pos = np.asarray(s.ref_position) + np.outer(z, [0.0, 0.0, 1.0])
                vel = np.gradient(pos, 1 / rate_, axis=0)
                refs[s.name] = {"t": t_switch + k / rate_, "pos": pos, "vel": vel,
                                "acc": np.gradient(vel, 1 / rate_, axis=0),
                                "yaw": np.full(len(k), s.ref_yaw), "yaw_rate": np.zeros(len(k)),
                                "pitch": np.full(len(k), float(s.ref_pitch))}
            names = tuple(n for n in refs if n not in left)
            return Reconfiguration(t, t_switch, tuple(left), (), reason, names,
                                   {n: refs[n] for n in names},
                                   {n: owners[n] for n in names}, {"passed": True}, -1.0, -1.0,
                                   1.5, 2.9, True, None, None, 0.5)  # type: ignore[arg-type]

    reconf.replanner = Slow()  # type: ignore[assignment]
    reconf._check = lambda r: ""  # type: ignore[method-assign]
    by = {r.name: r for r in fleet.runs}
    by["v1"].left = True
    t = fleet.clock()
    reconf._reconfigure("leave", "v1", "link lost", t)
    (rec,) = fleet.reconfigurations
    assert rec["applied"] and rec["held_s"] > 0.5 and rec["t_stop"] < t + 1.0, rec
    assert rec["t_switch"] >= t + 1.5 and rec["t_switch"] > fleet.clock() - 0.05, rec
    for name in ("v0", "v2"):
        run = by[name]
        t_b, refs = run.pending
        assert t_b <= rec["t_stop"] and np.abs(np.diff(refs["t"]) - 1 / rate).max() < 1e-9
        s = asked["states"][name]
        assert np.all(s.ref_velocity == 0)  # the re-planning started from the stop, still
        # from the old references at t_b, to the stop, still until the switch, then the new
        old = ref_at(traj.agents[name], t_b, rate)  # (its nearest sample)
        np.testing.assert_allclose(refs["pos"][0], old[0], atol=0.01)
        np.testing.assert_allclose(refs["vel"][0], old[1], atol=0.05)
        assert np.linalg.norm(old[1]) > 0.1  # it was moving
        held = (refs["t"] > rec["t_stop"] + 1e-6) & (refs["t"] < rec["t_switch"] - 1e-6)
        assert held.any() and np.all(refs["vel"][held] == 0)
        np.testing.assert_allclose(ref_at(refs, rec["t_switch"], rate)[0], s.ref_position,
                                   atol=1e-9)
        step = np.linalg.norm(np.diff(refs["pos"], axis=0), axis=1).max()
        assert step < 1.0 / rate + 1e-6, step  # no jump anywhere (at most 1 m/s)
        assert abs(float(refs["t"][-1]) - (rec["t_switch"] + 2.0)) < 1e-3  # (rounded in rec)
    assert by["v1"].pending is None  # the leaver is not stopped, nor given references
    assert fleet.end == pytest.approx(rec["t_switch"] + 2.0, abs=1e-3)


def test_a_failed_re_planning_resumes_the_old_references_shifted_by_the_pause(tmp_path):
    """The re-planning fails: the team, stopped along its references, speeds up again along
    them from where it stopped, shifted by the pause; the flight's end with them."""
    import time

    from covplan.fly.options import FlightError
    from covplan.fly.state import ref_at

    fleet, reconf, traj = _team(tmp_path)
    rate = traj.rate
    end = fleet.end

    class Fails:
        def call(self, *args, **kwargs):
            time.sleep(0.8)
            raise FlightError("the re-planning worker process is gone (exit code -9)")

    reconf.replanner = Fails()  # type: ignore[assignment]
    t = fleet.clock()
    with pytest.raises(FlightError, match="worker process is gone"):
        reconf._reconfigure("leave", "v2", "link lost", t)
    shift = fleet.end - end
    assert shift > 0.8
    for name in ("v0", "v1"):
        t_b, refs = fleet.runs[int(name[1])].pending
        np.testing.assert_allclose(refs["pos"][0], ref_at(traj.agents[name], t_b, rate)[0],
                                   atol=0.01)
        w = end - 0.5 + shift  # late on the old references, shifted
        np.testing.assert_allclose(ref_at(refs, w, rate)[0],
                                   ref_at(traj.agents[name], w - shift, rate)[0], atol=0.02)
        step = np.linalg.norm(np.diff(refs["pos"], axis=0), axis=1).max()
        assert step < 1.5 / rate, step
