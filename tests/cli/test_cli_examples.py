"""Every command's help example, run as written on the bundled missions.

The examples run in a folder holding copies of the bundled missions and a link to the bundled
examples, one after the other as a user would: extract, plan, smooth and schema; sim (in its
own process, as a user starts it) and fly against its fleet; export, then upload against a
second `covplan sim` of the pier mission; sweep; run, then report on what run wrote.

The one change to what the help writes: UDP ports. The copies of the missions name free ports
instead of the bundled ones (14540..), and so does an example that names a port itself
(upload's --vehicle): every 127.0.0.1:PORT becomes 127.0.0.1:FREE, the same FREE for the same
PORT everywhere, so that the test never meets another process on a fixed port. Every process
the test starts is stopped at its end.
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from cp_helpers import ROOT, help_examples
from typer.testing import CliRunner

from covplan.cli import app

runner = CliRunner()
PORT = re.compile(r"127\.0\.0\.1:(\d+)")


def free_block(n: int) -> int:
    """The first of n consecutive free UDP ports on 127.0.0.1 (a sim's --base-port)."""
    import random
    import socket

    for _ in range(100):
        base = random.randint(20000, 60000 - n)
        socks = []
        try:
            for port in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", port))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        return base
    raise AssertionError("no block of free UDP ports")


class Ports:
    """Bundled port -> free port: the ports a text names that are new get a block of free
    consecutive ports in the same order (vehicle k of a sim sends to its base port + k)."""

    def __init__(self) -> None:
        self.map: dict[str, str] = {}

    def sub(self, text: str) -> str:
        new = sorted({int(p) for p in PORT.findall(text) if p not in self.map})
        if new:
            base = free_block(new[-1] - new[0] + 1)
            self.map.update({str(p): str(base + p - new[0]) for p in new})
        return PORT.sub(lambda mt: f"127.0.0.1:{self.map[mt.group(1)]}", text)


def workspace(tmp_path: Path) -> Ports:
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    (tmp_path / "missions").mkdir()
    ports = Ports()
    for f in sorted((ROOT / "missions").glob("*.yaml")):
        (tmp_path / "missions" / f.name).write_text(ports.sub(f.read_text()))
    return ports


class Sim:
    """`covplan sim WORDS` in its own process in ``cwd``, until stop()."""

    def __init__(self, words: list[str], cwd: Path, vehicles: int) -> None:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(
            [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]), "COLUMNS": "200"}
        self.proc = subprocess.Popen([sys.executable, "-m", "covplan.cli", "sim", *words],
                                     cwd=cwd, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()
        t_end = time.monotonic() + 60
        while sum("sysid" in line for line in self.lines) < vehicles:
            assert self.proc.poll() is None, "".join(self.lines)
            assert time.monotonic() < t_end, "".join(self.lines)
            time.sleep(0.05)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.reader.join(timeout=5)
        assert self.proc.stdout is not None
        self.proc.stdout.close()
        return "".join(self.lines)


def invoke(name: str, words: list[str]) -> str:
    r = runner.invoke(app, [name, *words], env={"COLUMNS": "200"})
    assert r.exit_code == 0, (name, words, r.output)
    return r.output


def test_every_example_runs_as_written(tmp_path, monkeypatch):
    ports = workspace(tmp_path)
    monkeypatch.chdir(tmp_path)
    ex = {name: shlex.split(ports.sub(shlex.join(words)))
          for name, words in help_examples().items()}
    assert set(ex) >= {"extract", "plan", "smooth", "schema", "sim", "fly", "export", "upload",
                       "sweep", "run", "report"}

    for name in ("extract", "plan", "smooth", "schema"):
        invoke(name, ex[name])
    assert (tmp_path / "traj/trajectories.csv").is_file()

    # sim, and fly (a dry run) against its fleet: the mission the sim example names, its 4
    # vehicles on the ports of the mission's copy
    sim = Sim(ex["sim"], tmp_path, 4)
    try:
        text = invoke("fly", ex["fly"])
    finally:
        log = sim.stop()
    assert "ardupilot" in log
    assert "covplan fly --dry-run (nothing armed)" in text, text  # each vehicle answered:
    assert text.count("nothing (ready)") == 4, text  # the exit code says every one is ready

    # export, of a trajectory of the geo-anchored pier mission planned here (the paper's
    # mission has no geo anchor), and upload of what it wrote to a `covplan sim` of the pier
    # on the ports the upload example names
    mission = ex["export"][ex["export"].index("-m") + 1]
    assert mission == "missions/pier.yaml" and ex["export"][0] == "pier/traj"
    (tmp_path / "pier").mkdir()
    invoke("plan", ["-m", mission, "-o", "pier/plan", "--duration", "10"])
    invoke("smooth", ["pier/plan", "-o", "pier/traj", "-m", mission])
    invoke("export", ex["export"])
    folder = ex["export"][ex["export"].index("-o") + 1]
    assert ex["upload"][:3] == [folder, "-m", mission]
    conns = [w.split("=", 1) for w in ex["upload"] if w.startswith("p") and "=" in w]
    assert [n for n, _ in conns] == ["p1", "p2", "p3"]  # the pier's agents, in order
    base = int(conns[0][1].rsplit(":", 1)[1])
    assert [c for _, c in conns] == [f"udpin:127.0.0.1:{base + k}" for k in range(3)]
    sim = Sim(["-m", mission, "--base-port", str(base), "--ready-delay", "0.2"], tmp_path, 3)
    try:
        text = invoke("upload", ex["upload"])
    finally:
        sim.stop()
    assert text.count("identical") == 3, text

    text = invoke("sweep", ex["sweep"])
    assert "recommended" in text or "no recommendation" in text

    invoke("run", ex["run"])  # frost_lab's two drones, flown on the fleet run starts
    out = ex["run"][ex["run"].index("-o") + 1]
    assert ex["report"][0] == out
    invoke("report", ex["report"])
    assert (tmp_path / ex["report"][ex["report"].index("-o") + 1] / "report.html").is_file()
