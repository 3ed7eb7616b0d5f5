"""Benchmark in-flight re-planning (issue 16): latency from a loss to new references ready.

    python bench/replan.py [--case paper_sim|tower|all] [--runs 3] [--cap S] [--prepare-only]

The latency is the wall time of covplan.fly.replan.reconfigure (integration: a library call
in a warm process): the leave hand-over, the continued plan to a certified tessellation,
TOPPRA for every remaining member from its current reference position and velocity, and
the separation check. Two scenarios per mission: the team holding its final tessellation
when a member leaves ("hold"), and the team mid-flight, every member moving, at 40 % of the
longest trajectory ("mid-flight").

Missions: missions/paper_sim.yaml (goal < 1 s), and 16 agents round a 10^5-landmark tower
(bench/plan.py's tower_landmarks and ring_mission, exchanges on). Preparing a mission (its
plan to convergence and its smoothing, as `covplan run` would fly it) is not timed and is
cached in --cache (default /tmp/covplan-bench-replan): run once with --prepare-only under
/work/notes/light, then time under /work/notes/quiet. Without --cap the tower's continued
plan runs to convergence or its planner.duration (1500 s of planner time: about 200 s wall
per call on 2 shared cores); --cap S caps it at S s of planner time instead (a team that
flies to where it got and may re-plan again later: ``converged`` False). Figures only:
nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from plan import ring_mission, tower_landmarks  # noqa: E402  (bench/plan.py's synthetic missions)

from covplan.extract.extract import extract  # noqa: E402
from covplan.fly.replan import MemberState, ReplanOptions, reconfigure  # noqa: E402
from covplan.mission import load_mission  # noqa: E402
from covplan.plan.planner import plan, warm_up  # noqa: E402
from covplan.smooth.smooth import SmoothOptions, smooth  # noqa: E402

RATE = 200.0


def prepare(case: str, cache: Path) -> tuple:
    """(mission, landmarks, plan result, {name: AgentTrajectory}), from the cache if there."""
    f = cache / f"{case}.pickle"
    if f.exists():
        return pickle.loads(f.read_bytes())
    t = time.perf_counter()
    if case == "paper_sim":
        m = load_mission(ROOT / "missions/paper_sim.yaml")
        lm = extract(m.structure.path, m.structure.options).landmarks
        r = plan(m, lm)
    else:
        m = ring_mission(16, 1500.0, exchanges=True)
        lm = tower_landmarks(100_000)
        r = plan(m, lm, record_every=50)
    opt = SmoothOptions.from_mission(m.smooth, rate=RATE)
    paths = {n: (r.path_t, r.path_P[:, i], r.path_U[:, i]) for i, n in enumerate(r.names)}
    sr = smooth(r.names, paths, set(), m.collision.rho, r.min_separation, opt)
    trajs = {a.name: a for a in sr.agents}
    print(f"prepared {case}: plan {'converged' if r.converged else 'NOT converged'} at "
          f"t={r.t_end:.1f} s, smoothed; {time.perf_counter() - t:.0f} s (not timed)")
    cache.mkdir(parents=True, exist_ok=True)
    f.write_bytes(pickle.dumps((m, lm, r, trajs)))
    return m, lm, r, trajs


def state(a, tm: float) -> MemberState:
    """Trajectory a's reference at mission time tm (after its departure delay), as the fly
    loop passes it: the planner starts from the reference pose."""
    k = int(round((tm - a.start - a.delay) * RATE))
    moving = 0 <= k < len(a.t) - 1
    k = min(max(k, 0), len(a.t) - 1)
    y, p = float(a.yaw[k]), float(a.pitch[k])
    u = np.array([np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), np.sin(p)])
    v = a.velocity[k] if moving else np.zeros(3)
    return MemberState(a.name, a.position[k], v, u, a.position[k], v, a.acceleration[k], y,
                       float(a.yaw_rate[k]) if moving else 0.0, p)


def time_case(case: str, prepared: tuple, runs: int, cap: float | None) -> None:
    m, lm, r, trajs = prepared
    owners = {n: np.flatnonzero(r.owner == i) for i, n in enumerate(r.names)}
    end = max(a.start + a.delay + a.duration for a in trajs.values())
    leaver = r.names[1]
    opts = ReplanOptions() if cap is None else ReplanOptions(duration=cap)
    for scenario, tm in (("hold", end + 1.0), ("mid-flight", 0.4 * end)):
        states = [state(a, tm) for a in trajs.values()]
        moving = sum(bool(np.linalg.norm(s.ref_velocity) > 1e-3) for s in states)
        walls, last = [], None
        for _ in range(runs):
            t = time.perf_counter()
            last = reconfigure(m, lm, owners, states, [leaver], [], tm, tm + 1.0, RATE, opts,
                               reason="bench")
            walls.append(time.perf_counter() - t)
        assert last is not None
        planner = sum(last.plan.seconds.values())
        wall = float(np.median(walls))
        print(f"{case:<10} {len(lm):>7} {len(r.names):>3} {scenario:<10} {moving:>2} moving  "
              f"{wall:8.3f} s  (median of {runs}: {' '.join(f'{w:.3f}' for w in walls)})  "
              f"planner {planner:7.3f} s, smoothing + check {last.wall_s - planner:6.3f} s; "
              f"{'converged' if last.converged else 'NOT converged'} after "
              f"{last.plan.t_end:.1f} s planner time{'' if cap is None else f' (cap {cap:g} s)'}"
              f", certificate {'passed' if last.certificate['passed'] else 'not passed'}; "
              f"Cov {last.cov_before:.1f} -> {last.cov_after:.1f}; min separation "
              f"{last.min_separation:.2f} m")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", choices=["paper_sim", "tower", "all"], default="all")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--cap", type=float, default=None,
                    help="time the tower with the continued plan capped at S s of planner time")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/covplan-bench-replan"))
    ap.add_argument("--prepare-only", action="store_true")
    args = ap.parse_args()
    cases = ["paper_sim", "tower"] if args.case == "all" else [args.case]
    prepared = {c: prepare(c, args.cache) for c in cases}
    if args.prepare_only:
        return
    print(f"uptime: {os.popen('uptime').read().strip()}")
    warm_up()
    if "paper_sim" in prepared:  # loads TOPPRA and every kernel the timed calls use
        time_case("warm-up", prepared["paper_sim"], 1, None)
    print(f"{'mission':<10} {'landm.':>7} {'N':>3} {'scenario':<10}")
    for c in cases:
        time_case(c, prepared[c], args.runs, args.cap if c == "tower" else None)
    print("latency = reconfigure() wall time, integration (library call in a warm process); "
          "goal for paper_sim < 1 s")
    print(f"uptime: {os.popen('uptime').read().strip()}")


if __name__ == "__main__":
    main()
