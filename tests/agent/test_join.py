"""A joining agent: it announces itself and receives landmarks by the normal exchange rule."""

from __future__ import annotations

import time

import numpy as np
import yaml
from agent_helpers import PAPER, agent_args, endpoint, free_tcp_ports, log, processes, watch_until

from covplan.agent import ledger
from covplan.agent._zenoh import BusOptions
from covplan.agent.watch import Observer, WatchOptions
from covplan.mission import load_mission

JOINER = {"name": "uav5", "position": [0.0, 3.0, 1.5], "direction": [0.0, -1.0, 0.0]}


def test_a_joining_agent_gets_landmarks_and_the_team_certifies(paper, tmp_path):
    _m, lm, lm_path, _ref = paper
    raw = yaml.safe_load(PAPER.read_text())
    raw["structure"]["path"] = str((PAPER.parent / raw["structure"]["path"]).resolve())
    raw["events"] = [{"t": 1000.0, "join": JOINER}]  # a name the team knows; it joins when run
    mission = tmp_path / "paper_join.yaml"
    mission.write_text(yaml.safe_dump(raw))
    m = load_mission(mission)
    names = ["uav1", "uav2", "uav3", "uav4", "uav5"]
    ports = free_tcp_ports(6)
    team = ports[:5]

    def cmd(k: int) -> list[str]:
        c = agent_args(names[k], lm_path, ports[k], team, "--time-scale", "10",
                       "--duration", "5000")  # they hold on the certificate until told to stop
        c[c.index(str(PAPER))] = str(mission)
        return c

    obs = Observer(m, lm, WatchOptions(bus=BusOptions(
        listen=(endpoint(ports[5]),), connect=tuple(endpoint(p) for p in team))))
    obs.start()
    try:
        with processes([cmd(k) for k in range(4)], tmp_path / "logs") as procs:
            watch_until(obs, time.monotonic() + 240, procs=procs)  # the four certify first
            with processes([cmd(4)], tmp_path / "joiner") as (joiner,):
                deadline = time.monotonic() + 240
                certified = False
                while time.monotonic() < deadline and joiner.poll() is None:
                    obs.sample()
                    with obs.lock:
                        here = obs.members[4].alive
                        holds = int((ledger.holder(obs.reg) == 4).sum())
                    if here and holds and obs.team_certified():
                        certified = True
                        break
                    time.sleep(0.1)
                res = obs.result("test")  # the five, certified
                # the operator removes uav1: it ends, the others take its landmarks
                obs.command("remove", "uav1")
                assert procs[0].wait(timeout=60) == 0
                gone = time.monotonic()
                while time.monotonic() - gone < 30:
                    obs.sample()
                    with obs.lock:
                        left = int((ledger.holder(obs.reg) == 0).sum())
                    if not left:
                        break
                    time.sleep(0.1)
                assert left == 0
                obs.command("stop")
                assert joiner.wait(timeout=60) == 0, log(tmp_path / "joiner", 0)
            for k, p in enumerate(procs):
                assert p.wait(timeout=60) == 0, log(tmp_path / "logs", k)
        assert "remove from the ground" in log(tmp_path / "logs", 0)
        j = log(tmp_path / "joiner", 0)
        assert certified, j
        assert res.converged, res.reason
        counts = np.bincount(res.owner, minlength=5)
        assert counts[4] > 0 and counts.sum() == len(lm), counts  # the joiner holds some
        assert res.present.all()
        assert "stop from the ground" in j
    finally:
        obs.close()
