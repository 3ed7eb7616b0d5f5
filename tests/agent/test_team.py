"""paper_sim's four agents, each its own `covplan agent` process over real Zenoh on
loopback, against `covplan plan` from the same starts; the ground's `covplan watch`."""

from __future__ import annotations

import numpy as np
import yaml
from agent_helpers import (
    NAMES,
    PAPER,
    agent_args,
    covplan_cmd,
    endpoint,
    free_tcp_ports,
    log,
    processes,
)
from typer.testing import CliRunner

from covplan.cli import app
from covplan.plan.folder import read_plan

SCALE = "10"  # simulated s per wall s: paper_sim certifies at about t = 40 s


def test_four_agents_certify_within_one_percent_of_plan(paper, tmp_path):
    m, lm, lm_path, ref = paper
    ports = free_tcp_ports(5)
    team = ports[:4]
    cmds = [agent_args(n, lm_path, ports[k], team, "--time-scale", SCALE, "--exit-certified")
            for k, n in enumerate(NAMES)]
    watch = covplan_cmd("watch", "-m", str(PAPER), "--landmarks", str(lm_path), "-o",
                        str(tmp_path / "watch"), "--listen", endpoint(ports[4]),
                        *[a for p in team for a in ("--connect", endpoint(p))], "--timeout", "240")
    with processes([*cmds, watch], tmp_path / "logs") as procs:
        for k, p in enumerate(procs):
            assert p.wait(timeout=300) == 0, log(tmp_path / "logs", k)
    w = log(tmp_path / "logs", 4)
    assert "team certified" in w, w
    doc = yaml.safe_load((tmp_path / "watch" / "plan.yaml").read_text())
    assert doc["converged"] is True, doc["reason"]  # Definition 4 re-checked on the last poses
    assert abs(doc["total_cov"] - ref.total) <= 0.01 * abs(ref.total), (doc["total_cov"], ref.total)
    pd = read_plan(tmp_path / "watch")  # a plan folder: covplan report reads it
    # agents that only plan: no flight folder, nothing beside it
    assert not (tmp_path / "watch-plan").exists() and not (tmp_path / "watch-traj").exists()
    assert np.bincount(pd.owner, minlength=4).sum() == len(lm)
    own = np.loadtxt(tmp_path / "watch" / "ownership.csv", delimiter=",", skiprows=1, ndmin=2)
    assert len(own) > 10 and (own[:, 3] == 0).all()  # never a landmark held by no one
    for k, n in enumerate(NAMES):  # every agent ended on the team's certificate
        assert f"{n}: team certified" in log(tmp_path / "logs", k)


def test_watch_refuses_a_bad_output_before_listening(paper, tmp_path):
    _m, _lm, lm_path, _r = paper
    (tmp_path / "x").write_text("not a folder")
    r = CliRunner().invoke(app, ["watch", "-m", str(PAPER), "--landmarks", str(lm_path),
                                 "-o", str(tmp_path / "x")])
    assert r.exit_code != 0 and "x" in r.output and "Traceback" not in r.output
    # the folders written beside a flight folder are checked before anything runs too
    (tmp_path / "w-traj").mkdir()
    (tmp_path / "w-traj" / "notes.txt").write_text("mine")
    r = CliRunner().invoke(app, ["watch", "-m", str(PAPER), "--landmarks", str(lm_path),
                                 "-o", str(tmp_path / "w")])
    assert r.exit_code != 0 and "w-traj: not empty and not a covplan folder" in r.output, r.output
    assert "Traceback" not in r.output and not (tmp_path / "w").exists()


def test_an_agent_not_in_the_mission_is_one_line(paper):
    _m, _lm, lm_path, _r = paper
    r = CliRunner().invoke(app, ["agent", "-m", str(PAPER), "--landmarks", str(lm_path),
                                 "--name", "uav9", "--start-timeout", "0"])
    assert r.exit_code != 0 and "uav9" in r.output and "Traceback" not in r.output



def test_watch_takes_operator_commands_and_writes_nothing_without_a_team(paper, tmp_path):
    _m, _lm, lm_path, _r = paper
    (port,) = free_tcp_ports(1)
    r = CliRunner().invoke(app, ["watch", "-m", str(PAPER), "--landmarks", str(lm_path),
                                 "-o", str(tmp_path / "w"), "--listen", endpoint(port)],
                           input="dance\npartition uav1 uav9 5\nabort\n")
    assert r.exit_code != 0
    assert "partition: no agent uav9" in r.output, r.output
    assert "unknown command 'dance'" in r.output and "no agent of paper-sim was heard" in r.output
    assert not (tmp_path / "w").exists()
