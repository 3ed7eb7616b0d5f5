"""Benchmark `covplan plan`: throughput, scaling, memory, and a straightforward numpy step.

    python bench/plan.py [--quick]

Prints, for (a) missions/paper_sim.yaml: wall time to convergence; (b) 100,000 landmarks x
16 agents; (c) 10^3 .. 10^6 landmarks x 4 agents: landmark-steps per second (landmarks
summed over agents x integration steps / wall time), time per step and peak memory per
landmark (tracemalloc, which sees numpy's buffers). Beside each, a straightforward
per-agent numpy implementation of the same step (gradient, saturation, one trial step and
its acceptance test) runs on the same data in the same process, and the ratio is printed.
Figures only: nothing is asserted. Compiled kernels are loaded before timing.
"""

from __future__ import annotations

import argparse
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from covplan.extract.extract import extract  # noqa: E402
from covplan.io.landmarks import Landmarks  # noqa: E402
from covplan.mission import load_mission, parse_mission  # noqa: E402
from covplan.plan.model import FootprintParams, agent_cov  # noqa: E402
from covplan.plan.planner import plan  # noqa: E402


def tower_landmarks(m: int, seed: int = 0) -> Landmarks:
    """m landmarks on a cylinder of radius 10 m and height 40 m (a tower), outward normals."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, m)
    z = rng.uniform(0, 40, m)
    n = np.column_stack([np.cos(th), np.sin(th), np.zeros(m)])
    return Landmarks(np.column_stack([10 * n[:, 0], 10 * n[:, 1], z]), n)


def ring_mission(n_agents: int, duration: float, exchanges: bool = False):
    agents = []
    for k in range(n_agents):
        a = 2 * np.pi * k / n_agents
        agents.append({"name": f"a{k}", "position": [16 * np.cos(a), 16 * np.sin(a),
                                                     5 + 30 * (k % 4) / 3],
                       "direction": [-np.cos(a), -np.sin(a), 0]})
    raw = {"name": "bench", "footprint": {"D": 5.0}, "collision": {"rho": 1.0},
           "agents": agents, "planner": {"duration": duration, "dt": 0.02, "max_speed": 2.0,
                                         "exchange": {"min_interval": 1.0, "max_interval": 5.0}
                                         if exchanges else {"min_interval": 1e9,
                                                            "max_interval": 1e9}}}
    return parse_mission(raw, ROOT / "bench" / "ring.yaml")


def numpy_step(P, U, fps, LP, LV, owner, dt, vmax, wmax):
    """The same step, straightforwardly: per agent, numpy over its landmarks."""
    for i in range(len(P)):
        sel = owner == i
        if not sel.any():
            continue
        Pi, Vi = LP[sel], LV[sel]
        others = np.delete(P, i, axis=0)
        c0, gp, gu = agent_cov(P[i], U[i], fps[i], Pi, Vi, others, 1.0)
        m = sel.sum()
        v = gp / m
        sp = np.linalg.norm(v)
        if sp > vmax:
            v *= vmax / sp
        w = (gu - (gu @ U[i]) * U[i]) / m
        wn = np.linalg.norm(w)
        if wn > wmax:
            w *= wmax / wn
        p2 = P[i] + v * dt
        u2 = U[i] + w * dt
        u2 /= np.linalg.norm(u2)
        if agent_cov(p2, u2, fps[i], Pi, Vi, others, 1.0)[0] >= c0:
            P[i], U[i] = p2, u2


def run_case(label: str, m: int, n_agents: int, steps: int, numpy_steps: int) -> None:
    lm = tower_landmarks(m)
    mission = ring_mission(n_agents, steps * 0.02)
    tracemalloc.start()
    t = time.perf_counter()
    r = plan(mission, lm, record_every=max(1, steps))
    wall = time.perf_counter() - t
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    lsteps = m * r.steps
    # straightforward numpy version, same data and assignment
    P, U = r.path_P[0].copy(), r.path_U[0].copy()
    fps = [FootprintParams(5.0, 0.515, 0.485, 1.0)] * n_agents
    owner = r.owner.copy()
    t = time.perf_counter()
    for _ in range(numpy_steps):
        numpy_step(P, U, fps, lm.positions, lm.view_directions, owner, 0.02, 2.0, 1.0)
    base = (time.perf_counter() - t) / numpy_steps
    integ = r.seconds["integrate"]
    print(f"{label:<22} {m:>9} {n_agents:>3} {r.steps:>6} {wall:8.3f} s {lsteps / wall / 1e6:7.1f} "
          f"{lsteps / integ / 1e6:7.1f} M/s {integ / r.steps * 1e3:8.3f} ms "
          f"{peak / m:6.0f} B   {base * 1e3:8.3f} ms  x{base / (integ / r.steps):6.1f}   "
          f"(setup {r.seconds['setup']:.2f} s, certificate {r.seconds['certificate']:.2f} s)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller sizes")
    args = ap.parse_args()
    # load the compiled kernels
    run_case_warm = ring_mission(2, 0.1)
    plan(run_case_warm, tower_landmarks(20_000))

    m = load_mission(ROOT / "missions/paper_sim.yaml")
    lm = extract(m.structure.path, m.structure.options).landmarks
    plan(m, lm)
    t = time.perf_counter()
    r = plan(m, lm)
    wall = time.perf_counter() - t
    print(f"(a) paper_sim: {len(lm)} landmarks x {len(m.agents)} agents, "
          f"{'converged' if r.converged else 'NOT converged'} at t={r.t_end:.2f} s after "
          f"{r.steps} steps and {len(r.exchanges)} exchanges: {wall:.3f} s wall "
          f"({len(lm) * r.steps / wall / 1e6:.1f} M landmark-steps/s; goal < 0.3 s)")
    print()
    print("throughput: landmark-steps/s over the whole run, and over integration alone; per "
          "step: integration; numpy: the straightforward step; x: its time / ours")
    print(f"{'case':<22} {'landmarks':>9} {'N':>3} {'steps':>6} {'wall':>10} {'whole':>7} "
          f"{'integ.':>7}     {'per step':>8} {'memory':>8} {'numpy':>11}  {'x':>6}")
    run_case("(b) 100k x 16 agents", 100_000, 16, 100 if args.quick else 300, 3)
    if not args.quick:
        lm = tower_landmarks(100_000)
        t = time.perf_counter()
        r = plan(ring_mission(16, 600.0, exchanges=True), lm, record_every=50)
        wall = time.perf_counter() - t
        print(f"(b) 100k x 16 to convergence: {'converged' if r.converged else 'NOT converged'} "
              f"at t={r.t_end:.1f} s simulated, {r.steps} steps, {len(r.exchanges)} exchanges, "
              f"{wall:.2f} s wall ({100_000 * r.steps / wall / 1e6:.1f} M landmark-steps/s; "
              f"integrate {r.seconds['integrate']:.2f} s, exchanges {r.seconds['exchanges']:.2f} s, "
              f"certificates {r.seconds['certificate']:.2f} s)")
        if not r.converged:
            print(f"    why: {r.reason}; {sum(1 for e in r.exchanges if e.moved)} exchanges still "
                  "moved landmarks: the team creeps, trading landmarks along its Voronoi borders "
                  "(as Lloyd's iteration does on near-symmetric layouts)")
    sizes = [1_000, 10_000, 100_000] + ([] if args.quick else [1_000_000])
    for m_ in sizes:
        run_case("(c) scaling", m_, 4, 200 if m_ < 1_000_000 else 50, 3 if m_ < 1_000_000 else 1)
    print()
    print("Goals: >= 50 M landmark-steps/s, >= 12x the straightforward numpy step, time linear "
          "in landmarks, <= 1 KB/landmark. What limits it: per landmark the kernel does ~60 "
          "flops with 2 square roots and 2 divisions, run twice per step (the gradient at the "
          "pose and the trial step of the step control); at small sizes the fixed cost per step "
          "(collision terms, saturation, acceptance, thread start-up) dominates.")


if __name__ == "__main__":
    main()
