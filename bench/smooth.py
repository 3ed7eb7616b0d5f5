"""Benchmark `covplan smooth` on a 16-agent plan (goal: under 2 s on a 2-core machine).

    python bench/smooth.py

Plans 16 agents round a 100,000-landmark tower (bench/plan.py's ring), then times smoothing
the plan: TOPPRA per agent, sampling at 200 Hz, and the fleet's separation on one clock.
Figures only: nothing is asserted.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))

from plan import ring_mission, tower_landmarks  # noqa: E402

from covplan.plan.planner import plan  # noqa: E402
from covplan.smooth.smooth import SmoothOptions, smooth  # noqa: E402


def main() -> None:
    lm = tower_landmarks(100_000)
    r = plan(ring_mission(16, 30.0, exchanges=True), lm)
    paths = {}
    for i, name in enumerate(r.names):
        sel = r.path_present[:, i]
        paths[name] = (r.path_t[sel], r.path_P[sel, i], r.path_U[sel, i])
    samples = sum(len(p[0]) for p in paths.values())
    opt = SmoothOptions(speed=2.0, accel=1.0, yaw_rate=1.0, rate=200)
    smooth(r.names[:1], {r.names[0]: paths[r.names[0]]}, set(), 1.0, np.inf, opt)  # warm up
    t = time.perf_counter()
    res = smooth(r.names, paths, set(), 1.0, r.min_separation, opt)
    wall = time.perf_counter() - t
    refs = sum(len(a.t) for a in res.agents)
    print(f"16-agent plan: {samples} planner samples -> {refs} references at 200 Hz, "
          f"min separation {res.min_separation:.2f} m: {wall:.2f} s (goal < 2 s)")
    for a in res.agents[:3]:
        print(f"  {a.name}: {a.waypoints} waypoints, {a.length:.2f} m in {a.duration:.2f} s")


if __name__ == "__main__":
    main()
