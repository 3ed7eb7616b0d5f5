"""Benchmark `covplan report` on 1,000,000 landmarks (goals: < 60 s, < 1 GB, page <= ~100k points).

    python bench/report.py [--landmarks 1000000] [--runs 3]

Plans 16 agents round a tower of M landmarks for 2 s simulated (a plan folder of M
landmarks), then runs `covplan report` on it in a fresh process: wall time (whole
process), peak resident memory of that process, the size of report.html and how many
landmarks it draws, and the progress lines it printed with stderr not a terminal.
Figures only: nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))

from plan import ring_raw, tower_landmarks  # noqa: E402

from covplan.io.landmarks import write_landmarks  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--landmarks", type=int, default=1_000_000)
    ap.add_argument("--runs", type=int, default=3, help="report runs (the median is printed)")
    args = ap.parse_args()
    print(f"uptime: {os.popen('uptime').read().strip()}")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        write_landmarks(d / "tower.ply", tower_landmarks(args.landmarks))
        raw = ring_raw(16, 2.0, exchanges=True)
        raw["landmarks"] = "tower.ply"
        (d / "m.yaml").write_text(yaml.safe_dump(raw))
        subprocess.run([sys.executable, "-m", "covplan.cli", "plan", str(d / "m.yaml"), "-o",
                        str(d / "plan")], check=True, env=env, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        walls = []
        for k in range(args.runs):
            out = d / ("rep" if k == 0 else f"rep{k}")
            t = time.perf_counter()
            p = subprocess.run([sys.executable, "-m", "covplan.cli", "report", str(d / "plan"),
                                "-o", str(out)], env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True)
            walls.append(time.perf_counter() - t)
        wall = sorted(walls)[len(walls) // 2]
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # MB (max child)
        page = (d / "rep" / "report.html").read_text() if p.returncode == 0 else ""
        note = [ln for ln in page.split("<p>") if "The 3-D view draws" in ln]
        print(f"report of {args.landmarks:,} landmarks x 16 agents: exit {p.returncode}, "
              f"{wall:.1f} s whole process, median of {len(walls)} "
              f"({' '.join(f'{w:.1f}' for w in walls)}) (goal < 60 s), peak RSS {rss:.0f} MB (largest child "
              "process; goal < 1024 MB), report.html "
              f"{(d / 'rep' / 'report.html').stat().st_size / 1e6 if page else 0:.1f} MB")
        print(f"    page: {note[0].split('</p>')[0] if note else '(no decimation note)'}")
        lines = p.stderr.strip().splitlines()
        print(f"    progress lines on stderr (not a terminal): {len(lines)}, e.g. "
              f"{lines[:2] + lines[-1:] if lines else []}")
    print(f"uptime: {os.popen('uptime').read().strip()}")


if __name__ == "__main__":
    main()
