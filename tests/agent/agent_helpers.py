"""Agent teams for the tests: each `covplan agent` its own process on loopback Zenoh (peer
mode, explicit endpoints on 127.0.0.1, free ports, no multicast), every process stopped at
the end."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

from cp_helpers import ROOT

from covplan.cli.sim import free_ports

PAPER = ROOT / "missions" / "paper_sim.yaml"
NAMES = ["uav1", "uav2", "uav3", "uav4"]


def free_tcp_ports(n: int) -> list[int]:
    return free_ports(n, tcp=True)


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def covplan_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "covplan.cli", *args]


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT)
    e["NUMBA_NUM_THREADS"] = "1"
    return e


def agent_args(name: str, landmarks: Path, listen: int, team: list[int], *extra: str) -> list[str]:
    args = ["agent", "-m", str(PAPER), "--name", name, "--landmarks", str(landmarks),
            "--listen", endpoint(listen)]
    for p in team:
        args += ["--connect", endpoint(p)]
    return covplan_cmd(*args, *extra)


@contextlib.contextmanager
def processes(cmds: list[list[str]], logs: Path, stdin: int | None = subprocess.DEVNULL
              ) -> Iterator[list[subprocess.Popen]]:
    """Start every command (its own process group, output to logs/<k>.log); kill whatever
    is still running at the end."""
    logs.mkdir(parents=True, exist_ok=True)
    procs: list[subprocess.Popen] = []
    files = []
    try:
        for k, c in enumerate(cmds):
            f = open(logs / f"{k}.log", "wb")  # noqa: SIM115 - closed below
            files.append(f)
            procs.append(subprocess.Popen(c, stdout=f, stderr=subprocess.STDOUT, stdin=stdin,
                                          env=env(), start_new_session=True))
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=10)
        for f in files:
            f.close()


def log(logs: Path, k: int) -> str:
    return (logs / f"{k}.log").read_text(errors="replace")


def watch_until(obs, deadline: float, on_sample=None, procs=()) -> bool:  # type: ignore[no-untyped-def]
    """Sample the in-process observer every 0.1 s until the team is certified (True) or
    ``deadline`` (time.monotonic()) passes or every process in procs has ended for 2 s
    (False); on_sample(sample) after each."""
    import time

    ended = None
    while time.monotonic() < deadline:
        if procs and all(p.poll() is not None for p in procs):
            ended = ended or time.monotonic()
            if time.monotonic() - ended > 2.0:
                return False
        smp = obs.sample()
        if on_sample is not None:
            on_sample(smp)
        if obs.team_certified():
            return True
        time.sleep(0.1)
    return False


def partition_run(obs, lm_count: int, sides: tuple[list[int], list[int]], cut_for: float,
                  heal_within: float = 120.0) -> tuple[list[tuple[float, int, int, int]], bool]:  # type: ignore[no-untyped-def]
    """Split the team (agents run with --fault-control) into the two sides for cut_for s;
    every 0.2 s meanwhile: (s since the cut, landmarks held by no agent of side 0 in its own
    registers, the same for side 1, landmarks held on both sides). Then whether the team
    re-certified within heal_within s of the heal."""
    import time

    import numpy as np

    from covplan.agent import ledger

    names = [[obs.names[k] for k in side] for side in sides]
    obs.partition(names, cut_for)
    cut = time.monotonic()
    both = []
    while time.monotonic() - cut < cut_for - 0.3:
        obs.sample()
        with obs.lock:
            regs = [None if mb.reg is None else mb.reg.copy() for mb in obs.members]
        held = [np.zeros(lm_count, bool), np.zeros(lm_count, bool)]
        for s, side in enumerate(sides):
            for k in side:
                if regs[k] is not None:
                    held[s] |= ledger.holder(regs[k]) == k
        both.append((time.monotonic() - cut, int((~held[0]).sum()), int((~held[1]).sum()),
                     int((held[0] & held[1]).sum())))
        time.sleep(0.2)
    healed = time.monotonic()
    obs.certified_since = None
    while time.monotonic() - healed < heal_within:
        obs.sample()
        if time.monotonic() - healed > 2.0 and obs.team_certified():
            return both, True
        time.sleep(0.1)
    return both, False
