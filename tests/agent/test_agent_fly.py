"""Agents that fly: four `covplan agent --vehicle` processes, each streaming to its own vehicle
of the built-in fleet over real UDP (three PX4-flavoured, one ArduPilot-flavoured), over real
Zenoh on loopback, and `covplan watch` recording it. One run (the agents are slow to start)
serves five checks: the vehicles reach their converged poses; a partition of the team (the
fault injector's) and its heal; a killed agent's vehicle falls to its autopilot's
offboard-loss failsafe; the last agent, whose peers are all gone, lands its own vehicle; the
watch's flight folder is fly's, and `covplan report` reads it."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
import yaml
from agent_helpers import (
    NAMES,
    PAPER,
    agent_args,
    covplan_cmd,
    endpoint,
    free_tcp_ports,
    log,
    partition_run,
    processes,
    watch_until,
)

from covplan.agent._zenoh import BusOptions
from covplan.agent.watch import Observer, WatchOptions
from covplan.cli.sim import free_udp_ports, sim_vehicles
from covplan.fly.sim import SimFleet, SimOptions

LEASE = 1.0
CUT_FOR = 6.0  # s: the partition


def enu(v) -> np.ndarray:  # type: ignore[no-untyped-def]
    """A simulated vehicle's true position in the world (its NED frame shares the world's
    origin: the mission has no geo and no origin)."""
    return np.array([v.p[1], v.p[0], -v.p[2]])


@pytest.fixture(scope="module")
def flown(paper, tmp_path_factory):
    """The run: fly, wait for the team's certificate and the vehicles at their poses, SIGKILL
    uav4, then uav2 and uav3; what was seen at each step."""
    m, lm, lm_path, _ref = paper
    tmp = tmp_path_factory.mktemp("agents_fly")
    udp = free_udp_ports(4)
    starts = {a.name: tuple(a.position) for a in m.agents}
    # uav3 flies the ArduPilot flavour (GUIDED), the others PX4's (OFFBOARD)
    fleet = SimFleet(sim_vehicles(NAMES, starts, udp, {}, None, None,
                                  options={"uav3": SimOptions(autopilot="ardupilot")}),
                     SimOptions()).start()
    ports = free_tcp_ports(6)
    team = ports[:4]
    cmds = [agent_args(n, lm_path, ports[k], team, "--time-scale", "10", "--duration", "5000",
                       "--lease", str(LEASE), "--vehicle", f"{n}=udpin:127.0.0.1:{udp[k]}",
                       "-o", str(tmp / f"flight_{n}"), "--fault-control")
            for k, n in enumerate(NAMES)]
    # the ground's recorder, its own process: it ends once every agent has gone
    cmds.append(covplan_cmd("watch", "-m", str(PAPER), "--landmarks", str(lm_path), "--listen",
                            endpoint(ports[5]), *[a for p in team for a in ("--connect",
                                                                           endpoint(p))],
                            "--lease", str(LEASE), "--keep-watching", "--timeout", "400",
                            "-o", str(tmp / "watch")))
    obs = Observer(m, lm, WatchOptions(grace=LEASE + 1.0, bus=BusOptions(
        listen=(endpoint(ports[4]),), connect=tuple(endpoint(p) for p in team), lease=LEASE)))
    obs.start()
    seen: dict = {"logs": tmp / "logs", "tmp": tmp}
    try:
        with processes(cmds, tmp / "logs") as procs:
            seen["certified"] = watch_until(obs, time.monotonic() + 240, procs=procs)
            end = time.monotonic() + 60
            gaps = [np.inf] * 4
            while time.monotonic() < end and seen["certified"]:  # the vehicles get there
                obs.sample()
                rows = obs.table()
                gaps = [float(np.linalg.norm(enu(fleet.vehicles[n]) - np.array(rows[k]["p"])))
                        for k, n in enumerate(NAMES)]
                if max(gaps) < 0.1:
                    break
                time.sleep(0.2)
            seen["gaps"] = gaps
            seen["flying"] = [p.poll() is None for p in procs[:4]]
            if seen["certified"]:  # uav1, uav2 | uav3, uav4, in flight
                seen["partition"], seen["recertified"] = partition_run(
                    obs, len(lm), ([0, 1], [2, 3]), CUT_FOR)
                seen["after"] = obs.result("test")
                seen["doubles"] = obs.samples[-1].doubles
                seen["flying_after"] = [p.poll() is None for p in procs[:4]]
            v4 = fleet.vehicles["uav4"]
            seen["uav4_mode_before"] = v4.mode
            seen["uav3_mode_before"] = fleet.vehicles["uav3"].mode
            os.killpg(procs[3].pid, signal.SIGKILL)
            killed = time.monotonic()
            while time.monotonic() - killed < 5 and v4.mode == "OFFBOARD":
                time.sleep(0.05)
            seen["uav4_failsafe_after"] = time.monotonic() - killed
            seen["uav4_mode"] = v4.mode
            time.sleep(1.0)  # the survivors take its landmarks and go on
            for k in (1, 2):
                os.killpg(procs[k].pid, signal.SIGKILL)
            seen["uav1_rc"] = procs[0].wait(timeout=60)
            v1 = fleet.vehicles["uav1"]
            seen["uav1_mode"] = v1.mode
            landed = time.monotonic()
            while time.monotonic() - landed < 20 and v1.armed:
                time.sleep(0.1)
            seen["uav1_armed"] = v1.armed
            seen["uav1_z"] = float(-v1.p[2])
            seen["uav4_z"] = float(-v4.p[2])
            seen["watch_rc"] = procs[4].wait(timeout=30)
    finally:
        obs.close()
        fleet.stop()
    return seen


def test_four_agents_fly_to_their_converged_poses(flown):
    assert flown["certified"], [log(flown["logs"], k) for k in range(4)]
    assert all(flown["flying"]), [log(flown["logs"], k) for k in range(4)]
    # each vehicle within 0.1 m of the pose its agent certified (the vehicle's true position)
    assert max(flown["gaps"]) < 0.1, flown["gaps"]
    assert flown["uav3_mode_before"] == "GUIDED"  # ArduPilot's flavour, flown the same way


def test_a_partition_each_side_covers_everything_and_the_team_recertifies_after(flown):
    """By the ledger's rule each landmark keeps one holder (the largest register); but each
    side, past the lease, takes the other side's landmarks (it cannot tell a partition from
    deaths), so every landmark is held on both sides; once it heals the larger registers win,
    every landmark has one holder in every belief again and the team re-certifies."""
    assert flown["certified"]
    both = flown["partition"]
    late = [b for b in both if b[0] > LEASE + 0.2 + 1.0 + 1.0]  # lease, settle, fallback
    assert late, both
    assert all(b[1] == 0 and b[2] == 0 for b in late), late
    assert max(b[3] for b in late) > 0, late  # ... so some are held on both sides
    texts = [log(flown["logs"], k) for k in range(4)]
    assert all("took" in x for x in texts), texts
    assert flown["recertified"], texts
    res = flown["after"]
    assert res.converged, res.reason
    assert flown["doubles"] == 0
    assert all(flown["flying_after"]), texts  # each side still had a peer: nobody landed


def test_a_killed_agents_vehicle_falls_to_its_offboard_loss_failsafe(flown):
    assert flown["uav4_mode_before"] == "OFFBOARD"
    # PX4: COM_OF_LOSS_T (1 s) without setpoints, then its offboard-loss action (the built-in
    # fleet returns; PX4's framework without RC would hold: see the README)
    assert flown["uav4_mode"] in ("RTL", "LOITER", "LAND"), flown["uav4_mode"]
    assert 0.9 <= flown["uav4_failsafe_after"] < 3.0, flown["uav4_failsafe_after"]


def test_an_agent_that_cannot_hear_its_team_lands_its_vehicle(flown):
    text = log(flown["logs"], 0)
    assert "cannot hear the team" in text and "sent LAND (ACCEPTED)" in text, text
    assert flown["uav1_rc"] == 4, text  # the flight did not complete: one line says why
    assert "Traceback" not in text
    assert flown["uav1_mode"] == "LAND" and not flown["uav1_armed"], flown
    assert flown["uav1_z"] < 0.05
    doc = yaml.safe_load((flown["tmp"] / "flight_uav1" / "flight.yaml").read_text())
    (v,) = doc["vehicles"]
    assert v["status"] == "left" and "cannot hear the team" in v["reason"], v
    assert v["max_error"] < 1.0
    rows = (flown["tmp"] / "flight_uav1" / "flight.csv").read_text().splitlines()
    assert len(rows) > 100  # the log of the references against the measured poses


def flight_csv(folder) -> dict[str, np.ndarray]:  # type: ignore[no-untyped-def]
    lines = (folder / "flight.csv").read_text().splitlines()
    assert lines[0] == "agent,t,x_ref,y_ref,z_ref,yaw_ref,pitch_ref,x,y,z,yaw,pitch"
    rows: dict[str, list] = {}
    for ln in lines[1:]:
        f = ln.split(",")
        rows.setdefault(f[0], []).append([float(x) if x else np.nan for x in f[1:]])
    return {n: np.array(r) for n, r in rows.items()}


def test_the_watch_records_the_flight_as_fly_does_and_report_reads_it(flown, tmp_path):
    """`covplan watch -o FLIGHT_DIR` of agents that fly: fly's flight folder (fly's own
    writer), from the agents' flight messages, with the plan and the references beside it;
    `covplan report` reads the three."""
    from typer.testing import CliRunner

    from covplan.cli import app

    tmp = flown["tmp"]
    text = log(flown["logs"], 4)
    assert flown["watch_rc"] == 0, text
    assert "every agent left" in text and "flight folder" in text, text
    watch = tmp / "watch"
    assert (tmp / "watch-plan" / "plan.yaml").exists() and \
        (tmp / "watch-traj" / "smooth.yaml").exists()
    doc = yaml.safe_load((watch / "flight.yaml").read_text())
    own = yaml.safe_load((tmp / "flight_uav1" / "flight.yaml").read_text())
    assert list(doc) == list(own) and doc["trajectories"] == "watch-traj"
    veh = {v["name"]: v for v in doc["vehicles"]}
    assert list(veh) == NAMES
    assert [veh[n]["autopilot"] for n in NAMES] == ["px4", "px4", "ardupilot", "px4"]
    assert all(list(v) == list(own["vehicles"][0]) for v in veh.values())
    # the agent that landed its vehicle sent its last state: what its own folder says
    assert veh["uav1"]["status"] == own["vehicles"][0]["status"] == "left"
    assert veh["uav1"]["reason"] == own["vehicles"][0]["reason"]
    assert veh["uav1"]["connection"] == own["vehicles"][0]["connection"]
    # fly's tracking errors, as heard (a lost message would leave some out, never add any)
    assert 0.5 * own["vehicles"][0]["max_error"] <= veh["uav1"]["max_error"] <= \
        own["vehicles"][0]["max_error"]
    # the killed ones went silent: left, at their last row heard, as fly records a loss
    for n in ("uav2", "uav3", "uav4"):
        assert veh[n]["status"] == "left" and "went silent" in veh[n]["reason"], veh[n]
    assert doc["outcome"] == "aborted"
    rows, mine = flight_csv(watch), flight_csv(tmp / "flight_uav1")
    assert sorted(rows) == NAMES and all(len(r) > 100 for r in rows.values())
    for n in ("uav2", "uav3", "uav4"):
        assert abs(veh[n]["left_at"] - rows[n][-1, 0]) < 1e-3
    # uav1's measured poses as heard are its own log's (its last row: the same pose), on the
    # team's clock (its own shifted by when the team began)
    assert np.allclose(rows["uav1"][-1, 6:9], mine["uav1"][-1, 6:9], atol=1e-5)
    shift = mine["uav1"][-1, 0] - rows["uav1"][-1, 0]
    assert shift > 0 and np.allclose(rows["uav1"][:, 0] + shift,
                                     mine["uav1"][-len(rows["uav1"]):, 0], atol=2e-4)
    # (without the mission: its structure's surface would cost seconds, and is not the point)
    r = CliRunner().invoke(app, ["report", str(watch), "-o", str(tmp_path / "report"),
                                 "--no-html"])
    assert r.exit_code == 0, r.output
    audit = yaml.safe_load((tmp_path / "report" / "audit.yaml").read_text())
    assert f"flight {watch}" in audit["inputs"], audit["inputs"]


def test_agent_vehicle_options_are_checked_before_anything_flies(paper, tmp_path):
    from agent_helpers import PAPER
    from typer.testing import CliRunner

    from covplan.cli import app

    _m, _lm, lm_path, _r = paper
    base = ["agent", "-m", str(PAPER), "--landmarks", str(lm_path), "--name", "uav1",
            "--start-timeout", "0"]
    r = CliRunner().invoke(app, [*base, "--vehicle", "uav2=udpin:127.0.0.1:9", "-o",
                                 str(tmp_path / "f")])
    assert r.exit_code != 0 and "--vehicle uav1=CONNECTION" in r.output, r.output
    r = CliRunner().invoke(app, [*base, "--vehicle", "uav1=udpin:127.0.0.1:9"])
    assert r.exit_code != 0 and "-o FLIGHT_DIR is required" in r.output, r.output
    r = CliRunner().invoke(app, [*base, "--vehicle", "nonsense"])
    assert r.exit_code != 0 and "NAME=CONNECTION" in r.output, r.output
    assert "Traceback" not in r.output and not (tmp_path / "f").exists()
