"""The team under faults: an agent process killed mid-run, and a lossy, slow transport."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
from agent_helpers import NAMES, agent_args, endpoint, free_tcp_ports, log, processes, watch_until

from covplan.agent import ledger
from covplan.agent._zenoh import BusOptions
from covplan.agent.watch import Observer, WatchOptions

LEASE = 1.0  # s: the liveliness timeout of these teams


def observer(m, lm, listen: int, team: list[int]) -> Observer:  # type: ignore[no-untyped-def]
    bus = BusOptions(listen=(endpoint(listen),), connect=tuple(endpoint(p) for p in team),
                     lease=LEASE)
    obs = Observer(m, lm, WatchOptions(grace=LEASE + 1.0, bus=bus))
    obs.start()
    return obs


def test_a_killed_agents_landmarks_go_to_the_survivors_in_time(paper, tmp_path):
    m, lm, lm_path, _ref = paper
    ports = free_tcp_ports(5)
    team = ports[:4]
    cmds = [agent_args(n, lm_path, ports[k], team, "--time-scale", "10", "--exit-certified",
                       "--lease", str(LEASE)) for k, n in enumerate(NAMES)]
    victim = NAMES.index("uav2")
    obs = observer(m, lm, ports[4], team)
    killed: list[float] = []
    held_by_victim: list[tuple[float, int]] = []
    try:
        with processes(cmds, tmp_path / "logs") as procs:
            def on_sample(smp) -> None:  # type: ignore[no-untyped-def]
                if not killed and smp.t >= 12.0:  # mid-run: paper_sim certifies near 40 s
                    os.killpg(procs[victim].pid, signal.SIGKILL)
                    killed.append(time.monotonic())
                with obs.lock:
                    n = int((ledger.holder(obs.reg) == victim).sum())
                held_by_victim.append((time.monotonic(), n))

            certified = watch_until(obs, time.monotonic() + 240, on_sample, procs)
            for k, p in enumerate(procs):
                if k != victim:
                    assert p.wait(timeout=60) == 0, log(tmp_path / "logs", k)
        assert killed and certified, [log(tmp_path / "logs", k) for k in range(4)]
        t_kill = killed[0]
        after = [(t, n) for t, n in held_by_victim if t > t_kill]
        taken = min(t for t, n in after if n == 0)
        assert taken - t_kill <= LEASE + 1.0, taken - t_kill
        # every sample: each landmark held by a present agent, or by the victim only before
        # its deadline (held by no one after it: never)
        assert all(s.dead_held == 0 for s in obs.samples)
        res = obs.result("test")
        assert res.converged, res.reason  # convergence after, re-checked on the last poses
        assert not res.present[victim] and (res.owner != victim).all()
        assert "took" in "".join(log(tmp_path / "logs", k) for k in range(4) if k != victim)
    finally:
        obs.close()


def test_ten_percent_loss_and_50_ms_delay_still_certify(paper, tmp_path):
    m, lm, lm_path, ref = paper
    ports = free_tcp_ports(5)
    team = ports[:4]
    cmds = [agent_args(n, lm_path, ports[k], team, "--time-scale", "10", "--exit-certified",
                       "--loss", "0.1", "--delay", "0.05", "--fault-seed", str(k),
                       "--duration", "400")
            for k, n in enumerate(NAMES)]
    obs = observer(m, lm, ports[4], team)
    try:
        with processes(cmds, tmp_path / "logs") as procs:
            certified = watch_until(obs, time.monotonic() + 240, procs=procs)
            for k, p in enumerate(procs):
                assert p.wait(timeout=60) == 0, log(tmp_path / "logs", k)
        assert certified, [log(tmp_path / "logs", k) for k in range(4)]
        res = obs.result("test")
        assert res.converged, res.reason
        assert abs(res.total - ref.total) <= 0.01 * abs(ref.total), (res.total, ref.total)
        assert all(s.dead_held == 0 for s in obs.samples)
        counts = np.bincount(res.owner, minlength=4)
        assert counts.sum() == len(lm) and (counts > 0).all()
    finally:
        obs.close()

