"""Benchmark `covplan agent`: a team of agent processes against `covplan plan`.

    python bench/agents.py [--agents 16] [--landmarks 10000] [--runs 3] [--time-scale 1000]

A tower of M landmarks (bench/plan.py's) and a ring of N agents round it, exchanges on.
Measures, whole process both, median of --runs:
- `covplan plan` in a fresh process on the mission (start-up, planning, writing);
- N `covplan agent --exit-certified` processes plus a `covplan watch` on loopback Zenoh,
  from launching them until every one has exited on the team's certificate (start-ups
  included; --time-scale simulated s per wall s, high = as fast as each process can go);
- the team's total Cov beside the plan's, and messages and bytes each agent sent per wall
  second of its run (its own count: poses, registers, offers, replies, exchange records).
Figures only: nothing is asserted. On a 2-core machine the N processes share the cores.
"""

from __future__ import annotations

import argparse
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from plan import ring_raw, tower_landmarks  # noqa: E402

from covplan.io.landmarks import write_landmarks  # noqa: E402

COVPLAN = [sys.executable, "-m", "covplan.cli"]
SENT = re.compile(r"sent (\d+) messages, (\d+) bytes in ([\d.]+) s \(([^)]*)\)")
KIND = re.compile(r"(\w+) (\d+) (\d+)")


def free_ports(n: int) -> list[int]:
    socks = []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def env() -> dict:
    import os

    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT)
    return e


def run_plan(mission: Path, out: Path) -> tuple[float, float]:
    t = time.perf_counter()
    subprocess.run([*COVPLAN, "plan", str(mission), "-o", str(out), "--force"], check=True,
                   capture_output=True, env=env())
    wall = time.perf_counter() - t
    return wall, float(yaml.safe_load((out / "plan.yaml").read_text())["total_cov"])


def run_team(mission: Path, names: list[str], out: Path, scale: float
             ) -> tuple[float, float, bool, list[tuple[float, float]], dict[str, list]]:
    ports = free_ports(len(names) + 1)
    eps = [a for p in ports[:-1] for a in ("--connect", f"tcp/127.0.0.1:{p}")]
    logs = []
    procs = []
    t = time.perf_counter()
    try:
        for k, n in enumerate(names):
            f = tempfile.TemporaryFile()  # noqa: SIM115 - closed after the run
            logs.append(f)
            procs.append(subprocess.Popen(
                [*COVPLAN, "agent", "-m", str(mission), "--name", n, "--listen",
                 f"tcp/127.0.0.1:{ports[k]}", *eps, "--time-scale", str(scale),
                 "--exit-certified", "--start-timeout", "300", "--duration", "3000"],
                stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env()))
        w = subprocess.run([*COVPLAN, "watch", "-m", str(mission), "-o", str(out), "--force",
                            "--listen", f"tcp/127.0.0.1:{ports[-1]}", *eps, "--timeout",
                            "1500"], capture_output=True, text=True, stdin=subprocess.DEVNULL,
                           env=env())
        for p in procs:
            p.wait(timeout=600)
        wall = time.perf_counter() - t
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    rates = []
    kinds: dict[str, list] = {}
    for f in logs:
        f.seek(0)
        text = f.read().decode(errors="replace")
        f.close()
        mt = SENT.search(text.replace("\n", " "))
        if mt:
            msgs, byts, secs = int(mt[1]), int(mt[2]), float(mt[3])
            rates.append((msgs / secs, byts / secs))
            for k, n, b in KIND.findall(mt[4]):
                c = kinds.setdefault(k, [0, 0, 0.0])
                c[0] += int(n)
                c[1] += int(b)
                c[2] += secs
    doc = yaml.safe_load((out / "plan.yaml").read_text())
    return wall, float(doc["total_cov"]), bool(doc["converged"]) and "certified" in w.stdout, \
        rates, kinds


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--agents", type=int, default=16)
    ap.add_argument("--landmarks", type=int, default=10_000)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--time-scale", type=float, default=1000.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        lm_path = d / "tower.ply"
        write_landmarks(lm_path, tower_landmarks(a.landmarks))
        raw = ring_raw(a.agents, 1500.0, exchanges=True)
        raw["landmarks"] = str(lm_path)
        mission = d / "ring.yaml"
        mission.write_text(yaml.safe_dump(raw))
        names = [x["name"] for x in raw["agents"]]
        plans, teams = [], []
        for k in range(a.runs):  # alternated, each figure printed as it comes
            plans.append(run_plan(mission, d / "plan"))
            print(f"run {k + 1}: covplan plan {plans[-1][0]:.1f} s, total Cov {plans[-1][1]:.6g}",
                  flush=True)
            teams.append(run_team(mission, names, d / "watch", a.time_scale))
            t = teams[-1]
            r = np.array(t[3]) if t[3] else np.zeros((1, 2))
            print(f"run {k + 1}: covplan agent x{a.agents} {t[0]:.1f} s, certified {t[2]}, "
                  f"total Cov {t[1]:.6g}, per agent {np.median(r[:, 0]):.1f} msg/s "
                  f"{np.median(r[:, 1]) / 1e3:.1f} kB/s", flush=True)
            print("  by kind, per agent per wall s: " + "; ".join(
                f"{kind} {c[0] / c[2]:.1f} msg/s {c[1] / c[2] / 1e3:.2f} kB/s"
                for kind, c in sorted(t[4].items())), flush=True)
    pw = float(np.median([w for w, _ in plans]))
    tw = float(np.median([w for w, *_ in teams]))
    print(f"{a.agents} agents, {a.landmarks} landmarks, median of {a.runs} (whole process):")
    print(f"  covplan plan:   {pw:.1f} s  (runs {', '.join(f'{w:.1f}' for w, _ in plans)}); "
          f"total Cov {plans[0][1]:.6g}")
    print(f"  covplan agent:  {tw:.1f} s  (runs {', '.join(f'{t[0]:.1f}' for t in teams)}) to "
          f"every agent exiting on the team's certificate; certified "
          f"{sum(t[2] for t in teams)}/{a.runs}; total Cov "
          f"{', '.join(f'{t[1]:.6g}' for t in teams)}")
    rates = [r for t in teams for r in t[3]]
    if rates:
        m = np.array(rates)
        print(f"  per agent: {np.median(m[:, 0]):.1f} messages/s (max {m[:, 0].max():.1f}), "
              f"{np.median(m[:, 1]) / 1e3:.1f} kB/s (max {m[:, 1].max() / 1e3:.1f})")


if __name__ == "__main__":
    main()
