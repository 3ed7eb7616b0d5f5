"""Benchmark `covplan sweep` and `covplan plan --starts`.

    python bench/sweep.py [--agents 4:16] [--seeds 4] [--voxel V] [--duration T]
                          [--workers 1,2] [--repeat 3] [--starts 8] [--no-starts] [--no-sweep]

Prints, for a missions/u_building.yaml sweep of --agents x --seeds at the mission's D: the
wall time of the whole sweep (the `sweep()` call: cluster start, scatter, every run, the
audit) with an embedded LocalCluster of 1 worker and of 2 workers, median and spread of
--repeat passes each, the speed-up (the issue's goal: >= 1.7x on 2 cores), the planning time
summed over the runs and the runs in flight on average (that sum / the wall time), and the
recommended fleet. Then for missions/paper_sim.yaml: the total
Cov of the single run (the mission's starts) against the best of --starts starts, and the
wall time of that best-of-K pass (--repeat passes). Figures only: nothing is asserted. The
defaults are the issue's full bench: every fleet size 4..16 x 4 seeds = 52 runs per pass,
at the mission's own voxel and duration. All timings are integration timings (the library
call in this process), not whole-process ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from covplan.cli.extract import load_landmarks_for  # noqa: E402
from covplan.cli.sweep import parse_counts  # noqa: E402
from covplan.mission import load_mission  # noqa: E402
from covplan.sweep.folder import sweep_csv  # noqa: E402
from covplan.sweep.sweep import Cluster, SweepOptions, best_of_starts, sweep  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--agents", default="4:16")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--voxel", type=float, default=None, help="landmark voxel (default: the mission's)")
    ap.add_argument("--duration", type=float, default=None, help="s per run (default: the mission's)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--workers", default="1,2", help="worker counts to compare, e.g. 1,2")
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--no-starts", action="store_true")
    ap.add_argument("--no-sweep", action="store_true")
    a = ap.parse_args()
    print(f"cores: {os.cpu_count()}; load average at start: "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}")

    if not a.no_sweep:
        m = load_mission(ROOT / "missions" / "u_building.yaml")
        if a.voxel is not None:
            assert m.structure is not None
            opts = dataclasses.replace(m.structure.options, voxel=a.voxel)
            m = dataclasses.replace(m, structure=dataclasses.replace(m.structure, options=opts))
        lm, _ = load_landmarks_for(m, None)
        options = SweepOptions(parse_counts(a.agents), a.seeds, None, 0.9, a.duration)
        runs = len(options.agents) * a.seeds
        print(f"u_building sweep: agents {a.agents} x {a.seeds} seeds = {runs} runs, "
              f"{len(lm)} landmarks, duration {a.duration or m.planner.duration:g} s, "
              f"D {m.footprint.D:g} m")
        counts = [int(x) for x in a.workers.split(",")]
        walls: dict[int, list[float]] = {w: [] for w in counts}
        last = None
        tables: set[str] = set()
        for k in range(a.repeat):
            for w in counts:
                t0 = time.perf_counter()
                res = sweep(m, lm, options, Cluster(workers=w))
                walls[w].append(time.perf_counter() - t0)
                plan_s = sum(r.wall for r in res.ordered())
                cpu_s = sum(r.cpu for r in res.ordered())
                # runs in flight on average: how well the cluster is kept busy, whatever else
                # the machine is doing (a loaded machine slows each run, not this figure)
                print(f"  pass {k + 1}, {w} worker{'s' if w > 1 else ''}: {walls[w][-1]:.1f} s "
                      f"whole sweep, {plan_s:.1f} s of runs on the workers ({plan_s / walls[w][-1]:.2f} "
                      f"runs in flight, {100 * cpu_s / plan_s:.0f}% of their wall time on a core); "
                      f"load {os.getloadavg()[0]:.2f}", flush=True)
                last = res
                tables.add(sweep_csv(res))
        digest = ", ".join(sorted(hashlib.sha256(t.encode()).hexdigest()[:12] for t in tables))
        print(f"  sweep.csv identical over the {a.repeat * len(counts)} sweeps: "
              f"{'yes' if len(tables) == 1 else f'no ({len(tables)} versions)'}; sha256 {digest}")
        for w in counts:
            print(f"  {w} worker{'s' if w > 1 else ''}: median {statistics.median(walls[w]):.1f} s "
                  f"(min {min(walls[w]):.1f}, max {max(walls[w]):.1f}) of {len(walls[w])} passes")
        if 1 in walls and 2 in walls:
            m1, m2 = statistics.median(walls[1]), statistics.median(walls[2])
            print(f"  speed-up: {m1 / m2:.2f}x (goal >= 1.7x on 2 cores)")
        assert last is not None
        for r in last.best_per_combination():
            print(f"    {r.run.agents:2d} agents: best seen by any {100 * r.seen_by_any:5.1f}% "
                  f"(seed {r.run.seed}, Cov {r.total_cov:.6g}, converged {r.converged})")
        rec = last.recommendation()
        if rec is None:
            top = max(last.best_per_fleet().values(), key=lambda r: r.seen_by_any)
            print(f"  recommended fleet: none reaches 90% seen; the most is "
                  f"{100 * top.seen_by_any:.1f}% with {top.run.agents} agents")
        else:
            print(f"  recommended fleet: {rec.run.agents} agents at D = {rec.run.D:g} m "
                  f"({100 * rec.seen_by_any:.1f}% seen)")

    if not a.no_starts:
        m = load_mission(ROOT / "missions" / "paper_sim.yaml")
        lm, _ = load_landmarks_for(m, None)
        w = max(int(x) for x in a.workers.split(","))
        for k in range(a.repeat if a.no_sweep else 1):
            t0 = time.perf_counter()
            res = best_of_starts(m, lm, a.starts, cluster=Cluster(workers=w))
            wall = time.perf_counter() - t0
            covs = [r.total_cov for r in res.runs]
            print(f"paper_sim pass {k + 1}: single run (the mission's starts) Cov {covs[0]:.6g}; "
                  f"best of {a.starts} starts Cov {res.best.total_cov:.6g} (run {res.kept}); all "
                  f"runs {', '.join(f'{c:.6g}' for c in covs)}; {wall:.1f} s on {w} workers "
                  f"({sum(r.wall for r in res.runs):.1f} s of runs); load "
                  f"{os.getloadavg()[0]:.2f}", flush=True)


if __name__ == "__main__":
    main()
