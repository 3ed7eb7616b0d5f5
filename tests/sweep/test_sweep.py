"""covplan sweep on real Dask: an embedded LocalCluster, a `dask scheduler` with two
`dask worker` processes started here on loopback (identical sweep.csv), a worker killed
mid-sweep (the sweep still complete), Ctrl-C (a consistent partial sweep), and plan --starts.

Small on purpose: the paper's cylinder at a 0.25 m voxel (120 landmarks), 20 s runs."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from cp_helpers import ROOT, sigint_default
from typer.testing import CliRunner

from covplan.cli import _app as cli_app
from covplan.cli import app
from covplan.mission import load_mission
from covplan.plan.folder import read_plan
from covplan.report.report import audit, load_inputs, structure_surface

BIN = Path(sys.executable).parent
# --duration other than planner.duration (20 s): best/N/mission.yaml must record it
SWEEP_ARGS = ["--agents", "2:3", "--seed-count", "2", "--standoff", "2,2.5", "--target-seen", "0.9",
              "--duration", "18"]
MISSION = f"""
name: small
structure: {{path: {ROOT / 'examples' / 'sim_cylinder.ply'}, voxel: 0.25, k: 10}}
footprint: {{D: 2.5}}
collision: {{rho: 0.5}}
agents: {{count: 3, layout: ring, names: d}}
planner:
  duration: 20.0
  dt: 0.02
  bounds: {{min: [-10, -10, 0.5], max: [10, 10, 10]}}
fly:
  vehicles: {{d1: {{connection: "udpin:127.0.0.1:14540"}}}}
"""

runner = CliRunner()


@pytest.fixture(scope="module")
def mission_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("m") / "small.yaml"
    p.write_text(MISSION)
    return p


@pytest.fixture(scope="module")
def local_sweep(mission_file, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local") / "sweep"
    with pytest.MonkeyPatch.context() as mp:  # progress lines off a terminal, every 50 ms
        mp.setattr(cli_app.StageLines, "FIRST_LINE", 0.0)
        mp.setattr(cli_app.StageLines, "EVERY", 0.05)
        r = runner.invoke(app, ["sweep", str(mission_file), "-o", str(out), *SWEEP_ARGS,
                                "--workers", "2"])
    assert r.exit_code == 0, r.output
    (out.parent / "output.txt").write_text(r.output)
    return out


def test_sweep_off_a_terminal_prints_progress_on_a_timer(local_sweep):
    """CliRunner is no terminal: between the cluster line and the summary the sweep prints
    a progress line on the timer (more lines than runs: not only when one finishes) with
    what the bar shows, and a last one when every run has finished."""
    text = (local_sweep.parent / "output.txt").read_text()
    lines = text.splitlines()
    first = next(k for k, line in enumerate(lines) if line.startswith("sweep: "))
    progress = [line for line in lines[first + 1:] if re.match(r"sweep +\d+% ", line)]
    assert len(progress) > 8, text  # 8 runs
    for line in progress:
        assert re.fullmatch(r"sweep +\d+% \d of 8 runs(, about \d+ s left)? \[\d+ s\]", line), line
    counts = [int(re.search(r"(\d) of 8", line).group(1)) for line in progress]
    assert counts == sorted(counts) and counts[-1] == 8 and "100% 8 of 8 runs" in progress[-1]
    assert len(progress) > len(set(counts))  # a count repeated: lines between two runs
    assert text.endswith("\n") and "…" not in text


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_small_sweep_on_an_embedded_local_cluster(local_sweep, mission_file):
    rows = read_csv(local_sweep / "sweep.csv")
    # one row per run, by agents, D, seed
    keys = [(int(r["agents"]), float(r["D"]), int(r["seed"])) for r in rows]
    assert keys == [(n, d, s) for n in (2, 3) for d in (2.0, 2.5) for s in (0, 1)]
    assert [int(r["run"]) for r in rows] == list(range(8))
    for r in rows:
        assert 0 <= float(r["seen_by_owner"]) <= float(r["seen_by_any"]) <= 1
        assert float(r["total_cov"]) < 0 and r["converged"] in ("0", "1")
    timing = read_csv(local_sweep / "timing.csv")
    assert len(timing) == 8 and len({t["worker"] for t in timing}) >= 1
    doc = yaml.safe_load((local_sweep / "sweep.yaml").read_text())
    assert doc["runs"] == {"planned": 8, "finished": 8, "complete": True, "interrupted": False}
    assert (local_sweep / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # the recommendation, recomputed from the table
    best: dict[int, float] = {}
    for r in rows:
        best[int(r["agents"])] = max(best.get(int(r["agents"]), 0.0), float(r["seen_by_any"]))
    fits = [n for n in sorted(best) if best[n] >= 0.9]
    rec = doc["recommendation"]
    if fits:
        assert rec["agents"] == fits[0] and rec["plan"] == f"best/{fits[0]}"
    else:
        assert rec["agents"] is None and "no fleet of 2..3 agents" in rec["statement"]

    # best/<n> is a plan folder of the best run of that fleet size, which the report audits
    # to the same seen share, with the mission written beside it
    for n in (2, 3):
        folder = local_sweep / "best" / str(n)
        pd = read_plan(folder)
        assert len(pd.names) == n
        mine = [r for r in rows if int(r["agents"]) == n]
        top = max(mine, key=lambda r: (float(r["seen_by_any"]), float(r["total_cov"])))
        assert pd.doc["total_cov"] == pytest.approx(float(top["total_cov"]), abs=1e-3)
        m = load_mission(folder / "mission.yaml")
        assert [a.name for a in m.agents] == pd.names and float(top["D"]) == m.footprint.D
        # the settings that produced the plan: the sweep's --duration, not planner.duration
        assert m.planner.duration == 18.0 == pd.doc["parameters"]["planner"]["duration"]
        assert m.planner.seed == pd.doc["parameters"]["planner"]["seed"]
        inp = load_inputs(folder)
        doc_a, _ = audit(inp, m, structure_surface(inp, m))
        assert doc_a["coverage"]["seen_by_any"] == pytest.approx(float(top["seen_by_any"]),
                                                                 abs=1e-4)
        # and smooth takes it as it is
        r = runner.invoke(app, ["smooth", str(folder), "-o", str(local_sweep.parent / f"t{n}"),
                                "--mission", str(folder / "mission.yaml")])
        assert r.exit_code == 0, r.output


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["NUMBA_NUM_THREADS"] = "1"
    return env


def start_worker(addr: str) -> subprocess.Popen:
    """A `dask worker` process (with its nanny) for the scheduler at ``addr``."""
    return subprocess.Popen(
        [str(BIN / "dask"), "worker", addr, "--nthreads", "1", "--nworkers", "1",
         "--host", "127.0.0.1", "--no-dashboard"], env=_env(),
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


@contextlib.contextmanager
def dask_cluster(workers: int) -> Iterator[tuple[str, list[subprocess.Popen]]]:
    """A real `dask scheduler` and ``workers`` `dask worker` processes on loopback; the
    worker list is live: a worker a test appends is cleaned up too."""
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    scheduler: list[subprocess.Popen] = []
    workers_p: list[subprocess.Popen] = []
    try:
        scheduler.append(subprocess.Popen(
            [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
             "--no-dashboard"], env=_env(), stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL, start_new_session=True))
        workers_p += [start_worker(addr) for _ in range(workers)]
        yield addr, workers_p
    finally:
        procs = scheduler + workers_p
        for p in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.fixture(scope="module")
def external() -> Iterator[tuple[str, list[subprocess.Popen]]]:
    """One scheduler + two workers shared by the tests below, in any order (pytest-xdist's
    worksteal may reorder them): the test that kills a worker starts a new one."""
    with dask_cluster(2) as cluster:
        yield cluster


def test_the_same_sweep_on_a_real_scheduler_and_two_workers(local_sweep, mission_file, tmp_path,
                                                             external):
    out = tmp_path / "sweep"
    addr, _ = external
    r = runner.invoke(app, ["sweep", str(mission_file), "-o", str(out), *SWEEP_ARGS,
                            "--scheduler", addr, "--workers", "2"])
    assert r.exit_code == 0, r.output
    assert (out / "sweep.csv").read_bytes() == (local_sweep / "sweep.csv").read_bytes()
    assert (out / "sweep.yaml").read_bytes() == (local_sweep / "sweep.yaml").read_bytes()
    workers = {t["worker"] for t in read_csv(out / "timing.csv")}
    assert workers and all(w.startswith("tcp://127.0.0.1:") for w in workers)


def test_plan_best_of_k_starts(mission_file, tmp_path, external):
    # on the running scheduler's two warm workers (the embedded cluster has its own tests)
    addr, _ = external
    raw = yaml.safe_load(mission_file.read_text())
    raw["agents"] = [{"name": "a", "position": [-1.5, -1.5, 0.5]},
                     {"name": "b", "position": [-1.5, 1.5, 1.0], "direction": [1, 0, 0]},
                     {"name": "c", "position": [1.5, 1.5, 0.5], "direction": [-1, 0, 0]}]
    raw.pop("fly")
    f = tmp_path / "m.yaml"
    f.write_text(yaml.safe_dump(raw))
    one, best = tmp_path / "one", tmp_path / "best"
    r = runner.invoke(app, ["plan", str(f), "-o", str(one)])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["plan", str(f), "-o", str(best), "--starts", "4",
                            "--scheduler", addr, "--workers", "2"])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load((best / "plan.yaml").read_text())
    runs = doc["starts"]["runs"]
    assert [x["run"] for x in runs] == [0, 1, 2, 3]
    covs = np.array([x["total_cov"] for x in runs])
    assert doc["starts"]["kept"] == int(np.argmax(covs))
    assert doc["total_cov"] == pytest.approx(covs.max(), abs=1e-6)
    # run 0 is the mission's own starts: the single run's plan
    single = yaml.safe_load((one / "plan.yaml").read_text())
    assert runs[0]["total_cov"] == pytest.approx(single["total_cov"], rel=1e-9)
    assert len(set(np.round(covs, 3))) > 1, "perturbed starts should land elsewhere"
    # the kept plan starts where its run started: the first path rows
    pd = read_plan(best)
    starts = np.array([pd.paths[n][1][0] for n in pd.names])
    if doc["starts"]["kept"] != 0:
        assert not np.allclose(starts, [a["position"] for a in raw["agents"]])


def test_a_plan_whose_worker_is_gone_is_planned_again(mission_file, external):
    from covplan.cli.extract import load_landmarks_for
    from covplan.sweep import _dask
    from covplan.sweep.sweep import Shared, SweepOptions, replan, run_task, sweep_runs

    m = load_mission(mission_file)
    lm, _ = load_landmarks_for(m, None)
    runs = sweep_runs(m, SweepOptions((2, 3), 1, (2.5,), 0.9))
    addr, _ = external
    with _dask.client(addr, None) as c, _dask.session(c, Shared(m, lm, None, None), "t") as s:
        rows = dict(s.map(run_task, runs, [0] * len(runs)))
        a, b = rows[0], rows[1]
        assert a.plan is None and b.plan is None  # the rows come back without their plans
        # a worker that is not (or no longer) in the cluster: nothing to take
        assert s.take([(a.run.agents, a.run.index, "tcp://127.0.0.1:9")]) == [None]
        kept = s.take([(a.run.agents, a.run.index, a.worker), (b.run.agents, b.run.index, b.worker)])
        again = s.on(replan, [(a.run, "tcp://127.0.0.1:9")])  # any worker runs it
        assert s.take([(a.run.agents, a.run.index, a.worker)]) == [None]  # taken once
    for r, p in zip((a, b), kept, strict=True):
        assert float(p.total) == r.total_cov and len(p.names) == r.run.agents
    np.testing.assert_array_equal(again[0].path_P, kept[0].path_P)  # the same plan


def test_a_worker_killed_mid_sweep_and_the_sweep_still_completes(local_sweep, mission_file,
                                                                  external):
    import psutil
    from distributed import Client

    from covplan.cli.extract import load_landmarks_for
    from covplan.sweep.folder import sweep_csv
    from covplan.sweep.sweep import Cluster, SweepOptions, sweep

    m = load_mission(mission_file)
    lm, _ = load_landmarks_for(m, None)
    options = SweepOptions((2, 3), 2, (2.0, 2.5), 0.9)
    addr, workers = external
    killed: list[tuple[int, int]] = []  # (runs left, runs the worker held) when it died
    victims: list[str] = []

    def listening(p: subprocess.Popen) -> set[int]:
        nanny = psutil.Process(p.pid)  # `dask worker` runs its worker as a child
        return {c.laddr.port for q in [nanny, *nanny.children(recursive=True)]
                for c in q.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN}

    with Client(addr, timeout=10) as watch:  # what each worker holds, seen by the scheduler
        watch.wait_for_workers(2, timeout=120)

        def done(finished: int, total: int) -> None:
            if killed or finished == 0 or finished >= total - 1:
                return
            # A run just finished: its worker may be between runs for a moment, so look for
            # up to 2 s for one that holds a run (the others keep running meanwhile).
            for _ in range(100):
                holding = {a: len(keys) for a, keys in watch.processing().items() if keys}
                if holding:
                    break
                time.sleep(0.02)
            else:
                return
            victim = max(holding, key=lambda a: holding[a])
            proc = next(p for p in workers if int(victim.rsplit(":", 1)[1]) in listening(p))
            os.killpg(proc.pid, signal.SIGKILL)  # nanny and worker, no goodbye
            proc.wait()
            victims.append(victim)
            killed.append((total - finished, holding[victim]))

        res = sweep(m, lm, options, Cluster(addr, 2), done)
    if killed:  # a new second worker for the tests that share this cluster, in any order
        dead = next(p for p in workers if p.poll() is not None)
        workers[workers.index(dead)] = start_worker(addr)
    assert killed, "the worker was to die while it held runs, with runs still to do"
    assert res.complete and not res.interrupted
    assert sweep_csv(res) == (local_sweep / "sweep.csv").read_text()
    # every run finished after the death ran on the survivor
    survivors = {r.worker for r in res.ordered()} - set(victims)
    assert len(survivors) == 1
    # the best plan of each fleet size came back, from the worker that kept it or planned
    # again where the victim held it: the plan of its row either way
    for r in res.best_per_fleet().values():
        assert r.plan is not None and len(r.plan.names) == r.run.agents
        assert float(r.plan.total) == r.total_cov and float(r.plan.t_end) == r.t_end

    # the same runs against a target none reaches: a clear statement, no fleet
    from covplan.sweep.folder import sweep_doc
    from covplan.sweep.sweep import SweepResult

    strict = SweepResult(dataclasses.replace(options, target_seen=1.0), res.runs, res.results)
    rec = sweep_doc(strict, m, len(lm))["recommendation"]
    top = max(res.ordered(), key=lambda r: r.seen_by_any)
    assert rec["agents"] is None
    assert rec["statement"].startswith("no fleet of 2..3 agents at D = 2, 2.5 m reaches 100% ")
    assert f"the most is {100 * top.seen_by_any:.1f}%" in rec["statement"]


def test_ctrl_c_keeps_a_consistent_partial_sweep(mission_file, tmp_path):
    out = tmp_path / "sweep"
    args = [str(BIN / "covplan"), "sweep", str(mission_file), "-o", str(out), "--agents", "2:9",
            "--seed-count", "20", "--standoff", "2,2.5", "--workers", "1", "--duration", "60"]
    # the default SIGINT action even when pytest itself was started with SIGINT ignored (a
    # background job of a non-interactive shell): Python then installs its KeyboardInterrupt
    p = subprocess.Popen(args, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True,
                         preexec_fn=sigint_default)
    try:
        assert p.stderr is not None
        head = ""
        while not head.startswith("sweep:") and p.poll() is None:
            head = p.stderr.readline()  # "sweep: 1 workers ...": the cluster is up
        assert head.startswith("sweep:"), head
        time.sleep(3.0)  # some runs finish, most are pending
        os.killpg(p.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, stderr
    doc = yaml.safe_load((out / "sweep.yaml").read_text())
    rows = read_csv(out / "sweep.csv")
    assert doc["runs"]["interrupted"] is True and doc["runs"]["complete"] is False
    # 320 runs of a few tens of ms each on one worker: most are pending 3 s in
    assert doc["runs"]["finished"] == len(rows) < doc["runs"]["planned"] == 320
    assert [int(r["run"]) for r in rows] == sorted(int(r["run"]) for r in rows)
    for n in doc["best_plans"]:
        assert read_plan(out / "best" / str(n)).names
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".")], "temporary left behind"
