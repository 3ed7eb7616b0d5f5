"""The live references of a flying agent: along its planned path, within the limits, ending
still at the path's end, and a reference once computed never changes."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from covplan.agent.follow import FollowOptions, PathFollower

OPT = FollowOptions(speed=0.5, accel=1.0, yaw_rate=1.0, rate=50.0, horizon=1.0, keep=1.0)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3),
                          st.floats(-np.pi, np.pi)), min_size=2, max_size=12),
       st.integers(1, 6))
def test_references_follow_the_path_within_the_limits(steps, every):
    p = np.zeros(3)
    P, U = [], []
    for dx, dy, dz, yaw in steps:
        p = p + np.array([dx, dy, dz])
        P.append(p.copy())
        U.append(np.array([np.cos(yaw), np.sin(yaw), 0.0]))
    f = PathFollower(np.zeros(3), np.array([1.0, 0.0, 0.0]), OPT)
    seen: dict[float, np.ndarray] = {}
    t, k = 0.0, 0
    for i in range(2000):
        if k < len(P):  # the path grows while it is followed (every `every` updates)
            f.extend(np.array(P[k:k + 1]), np.array(U[k:k + 1]))
            k += 1 if i % every == 0 else 0
        elif f.caught_up():
            break
        w = f.window(t)
        for tt, pp in zip(w["t"], w["pos"], strict=True):
            if tt <= t - 1e-9:  # a reference already in the past: never rewritten
                key = round(float(tt), 6)
                if key in seen:
                    assert np.allclose(seen[key], pp), (tt, seen[key], pp)
                seen[key] = pp
        t += 0.1
    w = f.window(t)
    # it ended where the path ends (to min_step: smaller moves are skipped), still
    assert np.linalg.norm(w["pos"][-1] - P[-1]) <= 2 * OPT.min_step
    assert np.allclose(w["vel"][-1], 0.0)
    times = np.array(sorted(seen))
    pos = np.array([seen[x] for x in sorted(seen)])
    v = np.linalg.norm(np.diff(pos, axis=0), axis=1) / np.diff(times)
    assert v.max() <= OPT.speed + 1e-6
    assert np.abs(w["yaw_rate"]).max() <= OPT.yaw_rate + 0.05
    # every reference lies on the planned polyline (never a shortcut between two poses)
    poly = np.vstack([np.zeros(3), P])
    for q in pos[::25]:
        d = min(_seg_dist(q, poly[i], poly[i + 1]) for i in range(len(poly) - 1))
        assert d <= 2 * OPT.min_step, d


def _seg_dist(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    n = float(ab @ ab)
    s = 0.0 if n == 0 else min(1.0, max(0.0, float((q - a) @ ab) / n))
    return float(np.linalg.norm(q - (a + s * ab)))
