"""`covplan plan` under stress: Ctrl-C at any moment, bounded work, progress off a terminal."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from cp_helpers import ROOT
from typer.testing import CliRunner

from covplan.cli import app
from covplan.io.folders import MARKER, marker_text
from covplan.io.landmarks import Landmarks, write_landmarks
from covplan.plan.budget import MAX_PATH_ROWS

runner = CliRunner()


def _tower_mission(tmp_path, m=150_000, n_agents=8, duration=600.0):
    """A plan that runs for many seconds: m landmarks on a tower, n agents round it."""
    rng = np.random.default_rng(0)
    th, z = rng.uniform(0, 2 * np.pi, m), rng.uniform(0, 40, m)
    n = np.column_stack([np.cos(th), np.sin(th), np.zeros(m)])
    write_landmarks(tmp_path / "tower.ply", Landmarks(np.column_stack([10 * n[:, :2], z]), n))
    agents = [{"name": f"a{k}",
               "position": [float(16 * np.cos(a)), float(16 * np.sin(a)), 5 + 30 * (k % 4) / 3],
               "direction": [float(-np.cos(a)), float(-np.sin(a)), 0.0]}
              for k, a in enumerate(2 * np.pi * np.arange(n_agents) / n_agents)]
    raw = {"name": "tower", "landmarks": "tower.ply", "footprint": {"D": 5.0},
           "collision": {"rho": 1.0}, "agents": agents,
           "planner": {"duration": duration, "dt": 0.02, "max_speed": 2.0}}
    path = tmp_path / "tower.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


@pytest.fixture(scope="module")
def tower(tmp_path_factory):
    return _tower_mission(tmp_path_factory.mktemp("tower"))


def _interrupt(mission, out, wait_line: bool, delay: float):
    """Start `covplan plan`, wait for its first progress line on stderr (or not), then
    ``delay`` s, send SIGINT; returns (exit code, stderr, seconds from signal to exit)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "covplan.cli", "plan", str(mission), "-o",
                             str(out)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    try:
        seen = ""
        if wait_line:  # the first line of the integration's progress: "plan  x% t=..."
            while True:
                line = proc.stderr.readline()
                assert line, f"exited before any progress ({proc.wait()})"
                seen += line
                if line.startswith("plan ") and "t=" in line:
                    break
        time.sleep(delay)
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=30)
        took = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, seen + rest, took


@pytest.mark.parametrize("wait_line,delay", [(False, 1.5), (True, 0.0), (True, 0.37),
                                             (True, 1.1)],
                         ids=["start-up", "kernel-at-first-line", "kernel+0.37s", "kernel+1.1s"])
def test_ctrl_c_stops_within_a_second_and_leaves_the_output_alone(tower, tmp_path, wait_line,
                                                                  delay):
    out = tmp_path / "plan"
    out.mkdir()
    (out / "plan.yaml").write_text("an earlier plan\n")
    (out / MARKER).write_text(marker_text("plan"))  # an earlier covplan plan: replaceable
    code, stderr, took = _interrupt(tower, out, wait_line, delay)
    assert code == 130, stderr
    assert "interrupted" in stderr
    assert "Traceback" not in stderr and "SystemError" not in stderr, stderr
    # a second of work at most per kernel call is the bound; the call itself lasts ~0.1 s
    assert took < 1.0, f"{took:.2f} s from SIGINT to exit"
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "plan.yaml"]
    assert (out / "plan.yaml").read_text() == "an earlier plan\n"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".plan")]


def _paper(tmp_path, **planner):
    raw = yaml.safe_load((ROOT / "missions/paper_sim.yaml").read_text())
    raw["structure"]["path"] = str(ROOT / "examples/sim_cylinder.ply")
    raw["planner"].update(planner)
    p = tmp_path / "m.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


@pytest.mark.parametrize("planner,args,message", [
    ({"dt": 1e-12}, [], "planner.dt: duration 100 s / dt 1e-12 s means 1e+14 integration steps"),
    ({"duration": 1e7}, [], "planner.dt: duration 1e+07 s / dt 0.01 s means 1e+09"),
    ({}, ["--duration", "1e9"], "--duration: 1e+09 s at planner.dt 0.01 s means 1e+11"),
    ({}, ["--duration", "2e5", "--record-every", "3"],
     "--record-every 3: 20000000 steps x 4 agents would record"),
], ids=["dt", "duration", "--duration", "--record-every"])
def test_work_beyond_the_limits_is_one_line_before_any_work(tmp_path, planner, args, message):
    out = tmp_path / "plan"
    t = time.perf_counter()
    r = runner.invoke(app, ["plan", str(_paper(tmp_path, **planner)), "-o", str(out), *args])
    assert r.exit_code == 2, r.output
    assert message in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output
    assert time.perf_counter() - t < 5  # refused up front, not after planning
    assert not out.exists()


def test_the_record_interval_is_chosen_to_fit_the_budget_and_said(tmp_path):
    """4 agents x 300,000 steps would be 1.2 M rows: every 2nd step is recorded, and said.
    The run stops at convergence long before (t ~ 35 s), so it stays short."""
    out = tmp_path / "plan"
    r = runner.invoke(app, ["plan", str(_paper(tmp_path, duration=3000.0)), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "recording one step in 2 (--record-every 2)" in r.output, r.output
    with open(out / "paths.csv") as fh:
        t = sorted({float(line.split(",")[1]) for line in list(fh)[1:]
                    if line.startswith("uav1,")})
    steps = np.round(np.array(t) / 0.01).astype(int)
    # every kept step is on the grid, but for the states right after an exchange that moved
    # landmarks and the last one
    doc = yaml.safe_load((out / "plan.yaml").read_text())
    moved_at = {round(e[0] / 0.01) for e in doc["exchanges"]["with_moves"]}
    assert all(s % 2 == 0 or s in moved_at or s == doc["steps"] for s in steps)
    assert 4 * len(t) <= MAX_PATH_ROWS


def test_progress_is_shown_off_a_terminal(tower, tmp_path):
    """stderr is a pipe here: rich alone would print nothing; stage lines still appear."""
    code, stderr, _ = _interrupt(tower, tmp_path / "plan", True, 0.0)
    assert code == 130
    lines = [ln for ln in stderr.splitlines() if ln.startswith("plan ")]
    assert lines, stderr  # stage lines ("plan loading ... [2 s]") may come first
    bar = [ln for ln in lines if "t=" in ln]
    assert bar and "Cov" in bar[0] and "%" in bar[0], stderr
