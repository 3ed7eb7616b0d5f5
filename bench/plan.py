"""Benchmark `covplan plan`: every figure of issue 12 beside its goal, in one run.

    python bench/plan.py [--quick] [--long SECONDS] [--only acdbef] [--b-runs N] [--rr-reference]
                         [--against KERNELS.py]

(a) missions/paper_sim.yaml to convergence: wall time (goal < 0.1 s).
(b) 100,000 landmarks x 16 agents (a tower, bench/ring) to convergence (limit 1500 s) with the
    default exchange schedule and tolerance: wall time (goal < 60 s; median of --b-runs) and
    final Cov beside the best Cov of a run with min_gain 0 for up to --long s (goal: within
    0.1 %); --rr-reference adds the same reference with partner round-robin, to show the
    schedule does not settle in a worse tessellation.
(c) integration throughput at 1e5 landmarks x 16 agents, 1000 steps, no exchanges
    (landmarks summed over agents x steps / integration wall time; goal >= 150 M/s on 2
    cores), beside the whole-process throughput of the same run as `covplan plan` in a
    fresh process (start-up, loading, planning and writing the folder).
(d) (c) and (a) again with a CPU-bound process spinning on one core: slowdown (goals <= 2.5x
    and <= 2x).
(e) scaling 10^3 .. 10^6 landmarks x 4 agents, and a straightforward numpy step beside it.
(f) (c) with the camera footprint (``footprint.model: camera``) beside the paper's, runs
    alternating in the same process: integration throughput of each, median of 3, and the
    ratio (goal >= 0.7). Both count the same: landmarks x planner steps (one dt of the whole
    team, whatever its halvings and retries cost) / wall seconds inside kernels.advance;
    then the landmark sums alone (kernels.eval_blocks, one thread) of the paper, circular
    camera and rectangular camera footprints, and with --against FILE
    the same of another copy of covplan/plan/kernels.py (e.g. `git show
    main:covplan/plan/kernels.py > /tmp/k.py`), alternating in the same run. On a loaded
    machine NUMBA_NUM_THREADS=1 gives the steadier ratio (no thread waits at the per-step
    barrier for a core another process holds).
--only runs some parts (each quiet measurement stays under 10 minutes). Figures only:
nothing is asserted. Compiled kernels are loaded before timing. Other
processes on a shared machine change absolute figures: compare ratios within one run.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from covplan.extract.extract import extract  # noqa: E402
from covplan.io.landmarks import Landmarks, write_landmarks  # noqa: E402
from covplan.mission import load_mission, parse_mission  # noqa: E402
from covplan.plan.model import FootprintParams, agent_cov  # noqa: E402
from covplan.plan.planner import plan, warm_up  # noqa: E402


def tower_landmarks(m: int, seed: int = 0) -> Landmarks:
    """m landmarks on a cylinder of radius 10 m and height 40 m (a tower), outward normals."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, m)
    z = rng.uniform(0, 40, m)
    n = np.column_stack([np.cos(th), np.sin(th), np.zeros(m)])
    return Landmarks(np.column_stack([10 * n[:, 0], 10 * n[:, 1], z]), n)


def ring_raw(n_agents: int, duration: float, exchanges: bool = False,
             model: str = "paper") -> dict:
    agents = []
    for k in range(n_agents):
        a = 2 * np.pi * k / n_agents
        agents.append({"name": f"a{k}", "position": [float(16 * np.cos(a)), float(16 * np.sin(a)),
                                                     5 + 30 * (k % 4) / 3],
                       "direction": [float(-np.cos(a)), float(-np.sin(a)), 0.0]})
    return {"name": "bench", "footprint": {"D": 5.0, "model": model}, "collision": {"rho": 1.0},
            "agents": agents, "planner": {"duration": duration, "dt": 0.02, "max_speed": 2.0,
                                          "exchange": {"min_interval": 1.0, "max_interval": 5.0}
                                          if exchanges else {"min_interval": 1e9,
                                                             "max_interval": 1e9}}}


def ring_mission(n_agents: int, duration: float, exchanges: bool = False, model: str = "paper",
                 **exchange):
    raw = ring_raw(n_agents, duration, exchanges, model)
    raw["planner"]["exchange"].update(exchange)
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


def median_of(runs: int, fn):  # type: ignore[no-untyped-def]
    vals = [fn() for _ in range(runs)]
    return float(np.median(vals)), vals


def integration(m: int, n_agents: int, steps: int, model: str = "paper") -> tuple[float, object]:
    """M landmark-steps/s of integration alone over a fixed number of steps."""
    lm = tower_landmarks(m)
    r = plan(ring_mission(n_agents, steps * 0.02, model=model), lm, record_every=steps)
    return m * r.steps / r.seconds["integrate"] / 1e6, r


def paper_sim() -> tuple[float, object]:
    m = load_mission(ROOT / "missions/paper_sim.yaml")
    lm = extract(m.structure.path, m.structure.options).landmarks
    t = time.perf_counter()
    r = plan(m, lm)
    return time.perf_counter() - t, r


def whole_process(m: int, n_agents: int, steps: int, folder: Path) -> float:
    """Wall time of `covplan plan` in a fresh process on m landmarks (file) x n agents."""
    write_landmarks(folder / "tower.ply", tower_landmarks(m))
    raw = ring_raw(n_agents, steps * 0.02)
    raw["landmarks"] = "tower.ply"
    (folder / "ring.yaml").write_text(yaml.safe_dump(raw))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "covplan.cli", "plan", str(folder / "ring.yaml"), "-o",
                    str(folder / "out")], check=True, env=env, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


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
    P, U = r.path_P[0].copy(), r.path_U[0].copy()
    fps = [FootprintParams(5.0, 0.515, 0.485, 1.0)] * n_agents
    owner = r.owner.copy()
    t = time.perf_counter()
    for _ in range(numpy_steps):
        numpy_step(P, U, fps, lm.positions, lm.view_directions, owner, 0.02, 2.0, 1.0)
    base = (time.perf_counter() - t) / numpy_steps
    integ = r.seconds["integrate"]
    print(f"{label:<14} {m:>9} {n_agents:>3} {r.steps:>6} {wall:8.3f} s {lsteps / integ / 1e6:7.1f} "
          f"M/s {integ / r.steps * 1e3:8.3f} ms {peak / m:6.0f} B   {base * 1e3:8.3f} ms  "
          f"x{base / (integ / r.steps):6.1f}")


def spinner() -> subprocess.Popen:
    """A CPU-bound process (a busy loop): on 2 cores it holds one."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller sizes, no long runs")
    ap.add_argument("--long", type=float, default=1800.0,
                    help="simulated s of the reference run of (b) (min_gain 0)")
    ap.add_argument("--only", default="acdbef",
                    help="which parts to run, e.g. 'b' or 'acd' (default: all)")
    ap.add_argument("--b-runs", type=int, default=1, help="runs of (b) (the median is printed)")
    ap.add_argument("--rr-reference", action="store_true",
                    help="(b): also run the round-robin schedule (min_gain 0) as a reference")
    ap.add_argument("--against", type=Path, default=None,
                    help="(f): also time the kernels of this copy of covplan/plan/kernels.py")
    args = ap.parse_args()
    only = set(args.only)
    print(f"uptime: {os.popen('uptime').read().strip()}")
    warm_up()
    paper_sim()
    runs = 3

    wall_a = integ_c = 0.0
    if "a" in only or "d" in only:
        wall_a, vals = median_of(runs, lambda: paper_sim()[0])
    if "a" in only:
        _print_a(wall_a, vals, runs)
    steps = 300 if args.quick else 1000
    if "c" in only or "d" in only:
        integ_c, vals = median_of(runs, lambda: integration(100_000, 16, steps)[0])
    if "c" in only:
        _print_c(integ_c, vals, runs, steps)
    if "d" in only:
        _part_d(integ_c, wall_a, runs, steps)
    if "b" in only and not args.quick:
        _part_b(args)
    if "e" in only:
        _part_e(args)
    if "f" in only:
        _part_f(runs, steps, args.against)
    print(f"uptime: {os.popen('uptime').read().strip()}")


def _print_a(wall_a: float, vals: list, runs: int) -> None:
    r = paper_sim()[1]
    print(f"(a) paper_sim: {'converged' if r.converged else 'NOT converged'} at t={r.t_end:.2f} s, "
          f"{r.steps} steps, {len(r.exchanges)} exchanges: {wall_a:.3f} s wall, median of {runs} "
          f"({' '.join(f'{v:.3f}' for v in vals)}); goal < 0.1 s")



def _print_c(integ_c: float, vals: list, runs: int, steps: int) -> None:
    print(f"(c) integration, 100k x 16, {steps} steps: {integ_c:.1f} M landmark-steps/s, median "
          f"of {runs} ({' '.join(f'{v:.0f}' for v in vals)}); goal >= 150 M/s")
    with tempfile.TemporaryDirectory() as tmp:
        whole = [whole_process(100_000, 16, steps, Path(tmp)) for _ in range(runs)]
    w = float(np.median(whole))
    print(f"    whole process (`covplan plan`, fresh process, file in, folder out): {w:.2f} s "
          f"-> {100_000 * steps / w / 1e6:.1f} M landmark-steps/s (median of {runs}: "
          f"{' '.join(f'{v:.2f}' for v in whole)})")



def _part_d(integ_c: float, wall_a: float, runs: int, steps: int) -> None:
    busy = spinner()
    try:
        time.sleep(0.5)
        integ_d, vals_d = median_of(runs, lambda: integration(100_000, 16, steps)[0])
        wall_d, vals_a = median_of(runs, lambda: paper_sim()[0])
    finally:
        busy.kill()
        busy.wait()
    print(f"(d) one core busy: integration {integ_d:.1f} M/s ({' '.join(f'{v:.0f}' for v in vals_d)})"
          f" -> slowdown x{integ_c / integ_d:.2f} (goal <= 2.5); paper_sim {wall_d:.3f} s "
          f"({' '.join(f'{v:.3f}' for v in vals_a)}) -> slowdown x{wall_d / wall_a:.2f} "
          f"(goal <= 2)")



def _part_f(runs: int, steps: int, against: Path | None = None) -> None:
    vals: dict[str, list[float]] = {"paper": [], "camera": []}
    for _ in range(runs):
        for model in vals:
            vals[model].append(integration(100_000, 16, steps, model)[0])
    med = {k: float(np.median(v)) for k, v in vals.items()}
    print(f"(f) integration (the whole advance loop), 100k x 16, {steps} steps, alternating: "
          f"paper {med['paper']:.1f} M/s ({' '.join(f'{v:.0f}' for v in vals['paper'])}), "
          f"camera {med['camera']:.1f} M/s ({' '.join(f'{v:.0f}' for v in vals['camera'])}): "
          f"camera / paper = {med['camera'] / med['paper']:.2f}, median of {runs} (goal >= 0.7)")
    kern = _kernel_only(runs, against)
    print("    the landmark sums alone (kernels.eval_blocks, 1e5 landmarks of 16 agents, CPU "
          "time, one thread, best of runs x 5 alternating batches):")
    for what, k in kern.items():
        print(f"    {what}: " + ", ".join(f"{f} {v:.0f} M/s" for f, v in k.items())
              + f"; camera / paper {k['camera'] / k['paper']:.2f}")


def _kernel_only(runs: int, against: Path | None = None) -> dict[str, dict[str, float]]:
    """M landmarks/s of kernels.eval_blocks per footprint (best of runs x 5 alternating
    batches, process CPU time, one thread: the per-landmark cost without the integrator),
    for this checkout's kernels and, with ``against``, another copy of the module."""
    import importlib.util

    from covplan.plan import _numba, kernels

    mods = {"this checkout": kernels}
    if against is not None:
        spec = importlib.util.spec_from_file_location("kernels_against", against)
        assert spec is not None and spec.loader is not None
        mods[str(against)] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mods[str(against)])
    lm = tower_landmarks(100_000)
    n = 16
    owner = np.arange(len(lm)) * n // len(lm)
    ang = 2 * np.pi * np.arange(n) / n
    P = np.column_stack([16 * np.cos(ang), 16 * np.sin(ang), 5 + 30 * (np.arange(n) % 4) / 3])
    U = -P / np.linalg.norm(P, axis=1, keepdims=True)
    ba, bs, be = [], [], []
    for i in range(n):
        idx = np.flatnonzero(owner == i)
        for st in range(idx[0], idx[-1] + 1, kernels.BLOCK):
            ba.append(i)
            bs.append(st)
            be.append(min(st + kernels.BLOCK, idx[-1] + 1))
    blocks = (np.array(ba), np.array(bs), np.array(be), np.ones(n, dtype=np.bool_))
    fps = {"paper": FootprintParams(5.0),
           "camera": FootprintParams(5.0, model="camera", near=2.5, far=7.5, transition=0.5),
           "rectangular camera": FootprintParams(5.0, model="camera", near=2.5, far=7.5,
                                                 transition=0.5, fov_v_deg=60.0)}
    args = {k: (P, U, np.tile(f.as_array(), (n, 1)), lm.positions, lm.view_directions, *blocks)
            for k, f in fps.items()}
    before = _numba.get_num_threads()
    _numba.set_num_threads(1)
    best = {(w, k): np.inf for w in mods for k in fps}
    try:
        for _ in range(runs * 5):
            for w, mod in mods.items():
                for k, a in args.items():
                    mod.eval_blocks(*a)
                    t = time.process_time()
                    for _ in range(5):
                        mod.eval_blocks(*a)
                    best[w, k] = min(best[w, k], time.process_time() - t)
    finally:
        _numba.set_num_threads(before)
    return {w: {k: 5 * len(lm) / best[w, k] / 1e6 for k in fps} for w in mods}


def _part_b(args: argparse.Namespace) -> None:
    lm = tower_landmarks(100_000)
    walls = []
    for _ in range(max(1, args.b_runs)):
        t = time.perf_counter()
        r = plan(ring_mission(16, 1500.0, exchanges=True), lm, record_every=50)
        walls.append(time.perf_counter() - t)
    wall = float(np.median(walls))
    moving = sum(1 for e in r.exchanges if e.moved)
    ex = r.params['planner']['exchange']
    print(f"(b) 100k x 16, partner {ex['partner']} (round_robin_every "
          f"{ex['round_robin_every']}), min_gain {ex['min_gain']}: "
          f"{'converged' if r.converged else 'NOT converged'} at t={r.t_end:.1f} s simulated, "
          f"{wall:.1f} s wall, median of {len(walls)} ({' '.join(f'{w:.1f}' for w in walls)}) "
          f"(goal < 60 s); {len(r.exchanges)} exchanges, {moving} moved landmarks; integrate "
          f"{r.seconds['integrate']:.1f} s, exchanges {r.seconds['exchanges']:.1f} s, "
          f"certificates {r.seconds['certificate']:.2f} s; final Cov {r.total:.1f}")
    if not r.converged:
        print(f"    why: {r.reason}")
    refs = [("the same schedule", {})]
    if args.rr_reference:
        refs.append(("partner round-robin", {"partner": "round-robin"}))
    for what, kw in refs:
        t = time.perf_counter()
        ref = plan(ring_mission(16, args.long, exchanges=True, min_gain=0.0, **kw), lm,
                   record_every=500)
        best = float(np.nanmax(np.nansum(ref.cov_agents, axis=1)))
        state = f"converged at t={ref.t_end:.1f} s" if ref.converged else "not converged"
        print(f"    reference, {what}, min_gain 0 for up to {args.long:g} s simulated ({state}, "
              f"{time.perf_counter() - t:.0f} s wall): best Cov {best:.1f}; (b)'s final Cov "
              f"{r.total:.1f} is {100 * (best - r.total) / abs(best):.3f} % below it "
              f"(goal <= 0.1 %)")


def _part_e(args: argparse.Namespace) -> None:
    print()
    print(f"{'(e) scaling':<14} {'landmarks':>9} {'N':>3} {'steps':>6} {'wall':>10} {'integ.':>7}"
          f"     {'per step':>8} {'memory':>8} {'numpy':>11}  {'x':>6}")
    sizes = [1_000, 10_000, 100_000] + ([] if args.quick else [1_000_000])
    for m_ in sizes:
        run_case("", m_, 4, 200 if m_ < 1_000_000 else 50, 3 if m_ < 1_000_000 else 1)
    print()
    print("Per landmark the kernel does ~60 flops with 2 square roots and 2 divisions, once per "
          "accepted step (the trial pose's cov and gradient in one pass; an accepted step's "
          "gradient is the next step's); a halved step costs one more pass for that agent. At "
          "small sizes the fixed cost per step (collision terms, saturation, acceptance) "
          "dominates.")


if __name__ == "__main__":
    main()
