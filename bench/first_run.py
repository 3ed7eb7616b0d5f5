"""The first run against the second: the README's first command, whole process, on a fresh
numba cache (NUMBA_CACHE_DIR an empty temporary folder: a fresh install compiles every
kernel) against a warm one (the same folder, filled by a first run). Prints each run and
the median ratio; asserts nothing.

    python bench/first_run.py              # covplan run missions/paper_sim.yaml -o OUT --sim
    python bench/first_run.py --runs 5
    python bench/first_run.py --command plan   # covplan plan missions/paper_sim.yaml -o OUT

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
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "covplan.cli", *[a.format(out=out) for a in args]]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-2000:]}")
    said = [line for line in r.stderr.splitlines() if "compiling the planner" in line]
    print(f"  {wall:6.1f} s  {said[0] if said else '(no compile line)'}", flush=True)
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="pairs of runs (default 3)")
    ap.add_argument("--command", choices=sorted(COMMANDS), default="run")
    a = ap.parse_args()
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
