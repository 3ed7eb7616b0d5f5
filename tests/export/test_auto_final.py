"""``fly --auto``'s final pose: where the vehicle held its last waypoint, the median of its
measured position over that waypoint's hold, which ends when the autopilot reports the item
reached (both autopilots report it once the hold is over: PX4 navigator/mission_block.cpp:
418-427, :505 and mission_base.cpp:336-346; ArduCopter mode_auto.cpp:2230-2254); its first
half is still the arrival, so the median is over the second. Properties
of :func:`covplan.fly.auto.final_pose`, and a push at the end of the final hold on the built-in
fleet's PX4 flavour over real UDP: one late instant does not make the final error."""

from __future__ import annotations

import threading

import numpy as np
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from test_px4_home import exported, frost, px4_fleet
from typer.testing import CliRunner

from covplan.cli import app
from covplan.fly.auto import SETTLED_SHARE, final_pose
from covplan.io import mavitems as mi

runner = CliRunner()
coord = st.floats(-50.0, 50.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=40),
       st.floats(0.1, 10.0), st.floats(-5.0, 20.0))
def test_the_final_pose_is_the_median_over_the_hold_only(held, hold, t0):
    """Samples before the hold's settled end (the approach, the hold's first part) and after
    its end (the next item) never count; inside it, the per-axis median."""
    held = np.array(held)
    n = len(held)
    t_end = t0 + hold
    settled = SETTLED_SHARE * hold
    t_in = np.linspace(t_end - 0.999 * settled, t_end, n)
    far = np.full((3, 3), 1e3)
    t = np.concatenate([t_end - 1.001 * settled - np.arange(3.0), t_in,
                        t_end + 0.1 + np.arange(3.0)])
    pos = np.concatenate([far, held, -far])
    got = final_pose(t, pos, t_end, hold)
    assert got is not None
    assert np.allclose(got, np.median(held, axis=0))
    assert np.all(got >= held.min(axis=0) - 1e-9) and np.all(got <= held.max(axis=0) + 1e-9)


@settings(max_examples=60, deadline=None)
@given(st.tuples(coord, coord, coord), st.integers(5, 30), st.floats(0.0, 0.49),
       st.tuples(coord, coord, coord))
def test_an_excursion_of_less_than_half_the_hold_does_not_move_it(p, n, share, push):
    """A vehicle at ``p`` for most of its hold's settled end and pushed anywhere for less than
    half of it: the final pose is still ``p``."""
    t = np.linspace(5.0 - SETTLED_SHARE * 5.0, 5.0, n)
    pos = np.tile(np.array(p), (n, 1))
    k = int(share * n)
    if k:
        pos[-k:] = np.array(push)  # the last instants, the one the next item begins at
    assert np.allclose(final_pose(t, pos, 5.0, 5.0), p)


def test_without_a_hold_the_final_pose_is_the_last_sample_before_the_end():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    pos = np.arange(12.0).reshape(4, 3)
    assert np.allclose(final_pose(t, pos, 2.5, 0.0), pos[2])
    assert np.allclose(final_pose(t, pos, 2.5, 0.2), pos[2])  # no sample inside: the last
    assert final_pose(t, pos, -1.0, 1.0) is None


@frost
def test_a_push_at_the_end_of_the_final_hold_is_not_the_final_pose(smoothed, tmp_path):
    """PX4 flavour, frost_lab exported with a 3 s final hold: a gust gives each vehicle 3 m/s
    north 0.5 s before its final hold ends, so it is far off when the land item begins. The
    final error is where it held (the median of the hold's last 1.5 s), not that instant."""
    _, _, _, traj = smoothed
    names, ports, m = exported(smoothed, tmp_path)
    raw = yaml.safe_load(m.read_text())
    raw["fly"]["hold"] = 3.0
    m.write_text(yaml.safe_dump(raw, sort_keys=False))
    r = runner.invoke(app, ["export", str(traj), "-m", str(m), "-o", str(tmp_path / "export"),
                            "--format", "qgc", "--autopilot", "px4", "--force"])
    assert r.exit_code == 0, r.output
    with px4_fleet(m, names, ports, jumps=()) as f:
        r = runner.invoke(app, ["upload", str(tmp_path / "export"), "-m", str(m)])
        assert r.exit_code == 0, r.output
        pushed: dict[str, float] = {}  # name -> m from the hold point as the hold ended
        stop = threading.Event()

        def pusher() -> None:
            hold_point: dict[str, np.ndarray] = {}  # name -> NED m, where it was held
            while not stop.is_set() and len(pushed) < len(names):
                for n, v in f.vehicles.items():
                    items = v.mission.items[mi.MISSION_TYPE_MISSION]
                    final = max(k for k, it in enumerate(items) if it.command == mi.NAV_WAYPOINT)
                    leg = v.mission.leg
                    if leg is None:
                        continue
                    if n not in hold_point and leg["seq"] == final and leg["arrived"] is not None \
                            and v.now() - leg["arrived"] >= leg["hold"] - 0.5:
                        with v.lock:
                            v.v = v.v + np.array([3.0, 0.0, 0.0])  # a gust
                        hold_point[n] = leg["b"].copy()
                    elif n in hold_point and n not in pushed and leg["seq"] > final:
                        pushed[n] = float(np.linalg.norm(v.p[:2] - hold_point[n][:2]))
                stop.wait(0.005)

        th = threading.Thread(target=pusher, daemon=True)
        th.start()
        try:
            r = runner.invoke(app, ["fly", str(traj), "-m", str(m), "-o",
                                    str(tmp_path / "flight"), "--auto"], env={"COLUMNS": "200"})
        finally:
            stop.set()
            th.join(5.0)
        assert r.exit_code == 0, r.output
    assert sorted(pushed) == sorted(names), pushed
    # the instant the next item began: over 0.5 m off (without the gust the flavour's own
    # hold is within 0.15 m of its point at the end of a 2 s hold)
    assert all(d > 0.5 for d in pushed.values()), pushed
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    for v in doc["vehicles"]:
        assert v["status"] == "completed" and v["final_error"] < 0.3, (v, pushed)
