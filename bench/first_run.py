"""The first run against the second: the README's first command, whole process, on a fresh
numba cache (NUMBA_CACHE_DIR an empty temporary folder: a fresh install compiles every
kernel) against a warm one (the same folder, filled by a first run). Prints each run and
the median ratio; asserts nothing.

    python bench/first_run.py              # covplan run missions/paper_sim.yaml -o OUT --sim
    python bench/first_run.py --runs 5
    python bench/first_run.py --command plan   # covplan plan missions/paper_sim.yaml -o OUT
    python bench/first_run.py --compile        # compile_ahead(1) and (2) alone, fresh cache

``--compile`` calibrates the one-line estimate (covplan.plan._numba.COMPILE_SECONDS: the CPU
seconds of compile_ahead(1); LARGEST_SHARE: the wall of compile_ahead(2) over that).

Run it under the suite lock on a shared machine (the compile is CPU work: load skews it).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = {
    "run": ["run", "missions/paper_sim.yaml", "-o", "{out}", "--sim", "--force"],
    "plan": ["plan", "missions/paper_sim.yaml", "-o", "{out}", "--force"],
}


def once(args: list[str], cache: Path, out: Path) -> float:
    log = out.parent / f"{out.name}.log"
    log.unlink(missing_ok=True)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT), COVPLAN_LOG=str(log))
    cmd = [sys.executable, "-m", "covplan.cli", *[a.format(out=out) for a in args]]
    start = time.time()
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-2000:]}")
    said = [line for line in r.stderr.splitlines() if "compiling the planner" in line]
    print(f"  {wall:6.1f} s  {said[0] if said else '(no compile line)'}; {stages(log, start)}",
          flush=True)
    return wall


def stages(log: Path, start: float) -> str:
    """When each stage's summary line came, from the start (the --log file's UTC stamps, to
    the second): where the time went."""
    import calendar

    ends = {}
    for line in log.read_text().splitlines() if log.exists() else []:
        stamp, _, text = line.partition(" ")
        stage = text.split(":", 1)[0]
        if stage in ("extract", "plan", "smooth") and stage not in ends and ":" in text:
            t = calendar.timegm(time.strptime(stamp, "%Y-%m-%dT%H:%M:%SZ"))
            ends[stage] = t - start
    return ", ".join(f"{k} done at {v:.0f} s" for k, v in ends.items()) or "(no stage lines)"


def compile_only(runs: int) -> None:
    """compile_ahead(1) and compile_ahead(2) on fresh caches: wall and CPU (all processes)."""
    import resource

    code = "import sys; from covplan.plan._numba import compile_ahead; compile_ahead(int(sys.argv[1]))"
    got: dict[int, list[tuple[float, float]]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory(prefix="covplan-compile-") as tmp:
        for k in range(runs):
            for n in (1, 2):
                cache = Path(tmp) / f"c{k}-{n}"
                env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-c", code, str(n)], cwd=ROOT, env=env, check=True)
                wall = time.perf_counter() - t0
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
                got[n].append((wall, cpu))
                print(f"  compile_ahead({n}): {wall:5.1f} s wall, {cpu:5.1f} s CPU "
                      f"(load {os.getloadavg()[0]:.1f})", flush=True)
                shutil.rmtree(cache, ignore_errors=True)
    one = statistics.median(c for _, c in got[1])
    two = statistics.median(w for w, _ in got[2])
    print(f"median: compile_ahead(1) {one:.1f} s CPU, compile_ahead(2) {two:.1f} s wall: "
          f"COMPILE_SECONDS ~ {one:.0f}, LARGEST_SHARE ~ {two / one:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="pairs of runs (default 3)")
    ap.add_argument("--command", choices=sorted(COMMANDS), default="run")
    ap.add_argument("--compile", action="store_true", help="time compile_ahead(1) and (2) "
                    "alone (calibrates the one-line estimate)")
    a = ap.parse_args()
    if a.compile:
        compile_only(a.runs)
        return
    args = COMMANDS[a.command]
    print(f"covplan {' '.join(args)}: fresh cache, then warm; {a.runs} pairs; "
          f"load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    fresh, warm = [], []
    with tempfile.TemporaryDirectory(prefix="covplan-first-run-") as tmp:
        for k in range(a.runs):
            cache = Path(tmp) / f"cache{k}"
            out = Path(tmp) / f"out{k}"
            print(f"pair {k + 1}: fresh")
            fresh.append(once(args, cache, out))
            print(f"pair {k + 1}: warm")
            warm.append(once(args, cache, out))
            shutil.rmtree(cache, ignore_errors=True)
    f, w = statistics.median(fresh), statistics.median(warm)
    print(f"median fresh {f:.1f} s, warm {w:.1f} s: ratio {f / w:.2f} (goal <= 1.3; whole "
          f"process; load {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
