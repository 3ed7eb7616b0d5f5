"""Benchmark `covplan smooth`: 16 agents (goal < 2 s) and 200 agents (goal < 60 s).

    python bench/smooth.py [--agents 16,200]

Plans N agents round a 100,000-landmark tower (bench/plan.py's ring, 30 s simulated), then
times smoothing the plan: TOPPRA per agent, sampling at 200 Hz, and the fleet's separation
on one clock (a k-d tree per sample; delays searched per pair). Figures only: nothing is
asserted. Other processes on a shared machine change absolute figures.
"""

from __future__ import annotations

import argparse
import os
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

GOALS = {16: 2.0, 200: 60.0}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--agents", default="16,200")
    args = ap.parse_args()
    print(f"uptime: {os.popen('uptime').read().strip()}")
    lm = tower_landmarks(100_000)
    opt = SmoothOptions(speed=2.0, accel=1.0, yaw_rate=1.0, rate=200)
    for n in (int(x) for x in args.agents.split(",")):
        t = time.perf_counter()
        r = plan(ring_mission(n, 30.0, exchanges=True), lm)
        t_plan = time.perf_counter() - t
        paths = {}
        for i, name in enumerate(r.names):
            sel = r.path_present[:, i]
            paths[name] = (r.path_t[sel], r.path_P[sel, i], r.path_U[sel, i])
        samples = sum(len(p[0]) for p in paths.values())
        smooth(r.names[:1], {r.names[0]: paths[r.names[0]]}, set(), 1.0, np.inf, opt)  # warm up
        t = time.perf_counter()
        res = smooth(r.names, paths, set(), 1.0, r.min_separation, opt)
        wall = time.perf_counter() - t
        refs = sum(len(a.t) for a in res.agents)
        print(f"{n}-agent plan ({t_plan:.0f} s to plan): {samples} planner samples -> {refs} "
              f"references at 200 Hz, {len(res.resolutions)} notes/delays, min separation "
              f"{res.min_separation:.2f} m: {wall:.2f} s smoothing (goal < {GOALS.get(n, 60):g} s)")
    print(f"uptime: {os.popen('uptime').read().strip()}")


if __name__ == "__main__":
    main()
