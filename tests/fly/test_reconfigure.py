"""`covplan fly` with fly.on_vehicle_loss: reconfigure, on the simulated fleet over real UDP.

paper_sim (4 PX4-flavoured vehicles) is planned and smoothed once; each flight loses a vehicle
mid-flight and the others must re-plan without a gap in their setpoints (timed where the
simulated vehicles receive them), keep rho between every pair (their true positions) and end
holding the new tessellation. Every fleet and process a test starts is stopped.
"""

from __future__ import annotations

import csv
import gc
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from cp_helpers import ROOT
from test_fly import Helper, _when, fleet, make_traj
from typer.testing import CliRunner

from covplan.cli import app
from covplan.cli.sim import free_udp_ports
from covplan.fly import _mavlink as mv
from covplan.fly.fly import Flight, FlyOptions, VehicleLink, VehicleRun
from covplan.fly.frames import enu_to_ned, ned_to_enu
from covplan.mission import parse_mission
from covplan.plan.folder import read_plan
from covplan.plan.planner import plan
from covplan.smooth.folder import read_trajectories

runner = CliRunner()
PAPER = ROOT / "missions" / "paper_sim.yaml"
RATE = 50.0  # Hz, fly.stream_rate of these flights
# the longest setpoint gap allowed while the team re-plans: 0.25 s. A stream that waited on
# the re-planning (seconds of wall time) would show a gap of seconds; PX4 leaves offboard
# after COM_OF_LOSS_T = 1 s without setpoints. Three stream periods (70 ms with the
# simulator's 10 ms step) were seen exceeded by scheduler jitter alone on a shared 2-core
# machine (73 and 85 ms in a fresh-clone CI run, no re-planning in the stream's thread).
GAP = 0.25
NAMES = ["uav1", "uav2", "uav3", "uav4"]
# s, fly.hold of the flights that lose a vehicle while the team holds the plan's final
# tessellation: the loss (link_timeout 1.5 s, or the battery's 1.3 s below the reserve) must
# come before the hold ends. Not 3 s: at a load of 12 on two cores the four were all within
# 15 cm of their final poses only 2.4 s into the hold, and the others had finished when uav2
# was found lost (no reconfiguration at all)
HOLD = 6.0


# paper_sim's references twice as fast as the mission's smooth section (1 m/s, 2 m/s^2, at
# the stream rate): the same plan and tessellations, half the flight time
SMOOTH = {"speed": 1.0, "accel": 2.0, "yaw_rate": 2.0, "rate": RATE}


def paper_raw() -> dict:
    raw = yaml.safe_load(PAPER.read_text())
    raw["structure"]["path"] = str((PAPER.parent / raw["structure"]["path"]).resolve())
    raw["smooth"] = SMOOTH
    return raw


@pytest.fixture(scope="module")
def paper(tmp_path_factory) -> Path:
    """paper_sim planned and smoothed: DIR/plan, DIR/traj."""
    d = tmp_path_factory.mktemp("paper")
    (d / "m.yaml").write_text(yaml.safe_dump(paper_raw()))
    r = runner.invoke(app, ["plan", str(d / "m.yaml"), "-o", str(d / "plan")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["smooth", str(d / "plan"), "-o", str(d / "traj"), "--mission",
                            str(d / "m.yaml")])
    assert r.exit_code == 0, r.output
    return d


def mission(path: Path, ports: dict[str, int], spares: dict[str, int] | None = None,
            **fly) -> Path:
    """paper_sim with these vehicles' connections and fly settings (reconfigure)."""
    raw = paper_raw()
    raw["fly"] = {"stream_rate": RATE, "hold": 0.5, "link_timeout": 1.5, "on_finish": "hold",
                  "on_vehicle_loss": "reconfigure", **fly,
                  "vehicles": {n: {"connection": f"udpin:127.0.0.1:{p}"} for n, p in ports.items()}}
    if spares:
        raw["fly"]["spares"] = {n: {"connection": f"udpin:127.0.0.1:{p}"}
                                for n, p in spares.items()}
    path.write_text(yaml.safe_dump(raw))
    return path


def streaming(f, name: str) -> bool:
    """The simulated vehicle flies its references: in OFFBOARD, in the air and 0.3 m
    (horizontally) from where it took off."""
    v = f.vehicles[name]
    return v.mode == "OFFBOARD" and v.p[2] < -0.3 and np.linalg.norm(v.p[:2] - v.home[:2]) > 0.3


def max_gap(v, t_from: float, t_to: float) -> float:
    """The longest time (s) between two setpoints covplan sent vehicle v in [t_from, t_to]
    (its own clock): their time_boot_ms, covplan's monotonic clock, which the simulator
    shares (sp_sent), so that a late round of the simulator's own thread on a loaded machine
    (its receive times, sp_rx) is not taken for a gap in the stream."""
    sent = np.array([t for t in list(v.sp_sent) if t_from <= t <= t_to])
    assert len(sent) > 10, (v.name, t_from, t_to)
    return float(np.diff(np.sort(sent)).max())


def closest_pair(f, names: list[str], t_from: float = 0.0) -> float:
    """The closest two of these vehicles came (m, true positions) while both were in the air,
    from fleet time t_from on."""
    best = np.inf
    for t, ps in list(f.track):
        if t < t_from:
            continue
        up = [ned_to_enu(ps[n]) for n in names if ps[n][2] < -0.2]
        for i in range(len(up)):
            for j in range(i + 1, len(up)):
                best = min(best, float(np.linalg.norm(up[i] - up[j])))
    return best


def holding(f, name: str, traj) -> bool:
    """The simulated vehicle holds at its planned final pose: within 15 cm, slower than
    0.1 m/s. Not 5 cm: on a loaded machine (a fresh-clone CI run, three workers on two cores)
    a vehicle stopped 9 cm past its final pose and took the whole 3 s hold to come back to
    5 cm, so four at once within 5 cm never happened and the kill never came."""
    v = f.vehicles[name]
    final = enu_to_ned(traj.agents[name]["pos"][-1])
    return v.mode == "OFFBOARD" and np.linalg.norm(v.p - final) < 0.15 and \
        np.linalg.norm(v.v) < 0.1


def offline_cov(paper: Path, events: list[dict]) -> float:
    """The final Cov of `covplan plan`'s planner on paper_sim with these events (times after
    the plan converged: the planner holds the converged team until them) from the same
    landmarks: the reference of a reconfiguration of a team holding the plan's final
    tessellation (covplan.fly.replan, "same state")."""
    raw = paper_raw()
    raw["events"] = events
    raw["planner"]["duration"] = max(e["t"] for e in events) + 100.0
    res = plan(parse_mission(raw, PAPER), read_plan(paper / "plan").landmarks)
    assert res.converged
    return float(res.total)


def flight_rows(folder: Path) -> dict[str, np.ndarray]:
    with open(folder / "flight.csv") as fh:
        rows = list(csv.DictReader(fh))
    return {n: np.array([float(r["t"]) for r in rows if r["agent"] == n]) for n in
            {r["agent"] for r in rows}}


def test_a_vehicle_killed_mid_flight_leaves_and_the_others_reconfigure(paper, tmp_path,
                                                                      monkeypatch):
    """uav2's link dies while the team surveys from the plan's tessellation: the other three
    re-plan from there, switch on the common clock without a setpoint gap, keep rho, and hold
    a certified tessellation whose Cov is the offline planner's with the same leave. The
    re-planning takes 4 s more than it does (a loaded ground station): the team holds still
    at its stop meanwhile and its new references start from there, later (never a jump
    ahead along them: every member's tracking error stays small)."""
    from covplan.fly.replan_worker import Replanner

    slow = Replanner.call

    def call(self, fn, *args, **kwargs):
        out = slow(self, fn, *args, **kwargs)
        if fn == "reconfigure":
            time.sleep(4.0)
        return out

    monkeypatch.setattr(Replanner, "call", call)
    from covplan.fly.memory import huge_pages_off
    from covplan.fly.supervisor import Supervisor

    watch, frozen, thp_off = Supervisor.watch, [], []

    def watched(self, pilots):  # what the heap holds while the flight is watched
        frozen.append(gc.get_freeze_count())
        thp_off.append(huge_pages_off())
        return watch(self, pilots)

    monkeypatch.setattr(Supervisor, "watch", watched)
    traj = read_trajectories(paper / "traj")
    starts = {n: tuple(float(x) for x in a["pos"][0]) for n, a in traj.agents.items()}
    ports = dict(zip(NAMES, free_udp_ports(4), strict=True))
    m = mission(tmp_path / "m.yaml", ports, hold=HOLD)
    killed = {}
    with fleet(starts, ports, ready_delay=0.2, heading_refusals=0) as f:
        def kill() -> None:
            _when(lambda: streaming(f, "uav2"), 240, "uav2 streaming")
            _when(lambda: all(holding(f, n, traj) for n in NAMES), 60, "all holding")
            killed["t"] = f.vehicles["uav2"].now()
            f.vehicles["uav2"].muted = True

        helper = Helper(kill)
        r = runner.invoke(app, ["fly", str(paper / "traj"), "-m", str(m), "-o",
                                str(tmp_path / "flight")], env={"COLUMNS": "200"})
        helper.check()
        assert r.exit_code == 0, r.output
        assert "uav2 left" in r.output and "link lost" in r.output
        # the test runner's heap (numba's, open3d's: the plan above) frozen while it flew,
        # and given back to the collector after
        assert frozen[0] > 10000 and gc.get_freeze_count() == 0, frozen
        assert thp_off == [True]  # khugepaged kept off the process's memory map meanwhile
        doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
        team = ["uav1", "uav3", "uav4"]
        for n in team:  # the setpoints never waited on the re-planning
            v = f.vehicles[n]
            assert max_gap(v, killed["t"], _end_time(v)) <= GAP, n
        assert closest_pair(f, team) >= 0.5 - 1e-3
    assert doc["outcome"] == "completed" and doc["on_vehicle_loss"] == "reconfigure"
    (rec,) = doc["reconfigurations"]
    assert rec["left"] == ["uav2"] and rec["joined"] == [] and rec["applied"], rec
    assert rec["reason"].startswith("link lost") and rec["team"] == team
    assert rec["t_switch"] > rec["t"] and rec["converged"] and rec["certificate"]["passed"]
    # it held at its stop until the late re-planning, then switched from there
    assert rec["held_s"] >= 2.0 and rec["t_switch"] >= rec["t"] + 4.0, rec
    assert rec["t_stop"] <= rec["t"] + 1.5 and rec["wall_s"] >= 4.0, rec
    t_end = yaml.safe_load((paper / "plan" / "plan.yaml").read_text())["t_end"]
    want = offline_cov(paper, [{"t": t_end + 1.0, "leave": "uav2"}])
    assert abs(rec["cov_after"] - want) <= 0.01 * abs(want), (rec["cov_after"], want)
    by = {v["name"]: v for v in doc["vehicles"]}
    assert by["uav2"]["status"] == "left" and by["uav2"]["left_at"] == pytest.approx(rec["t"])
    for n in team:
        assert by[n]["status"] == "completed" and by[n]["final_error"] < 0.15, by[n]
        assert by[n]["max_error"] < 0.3, by[n]
    rows = flight_rows(tmp_path / "flight")
    assert rows["uav2"].max() <= by["uav2"]["left_at"] + 0.05  # no rows after it left
    assert all(rows[n].max() > rec["t_switch"] for n in team)


def _end_time(v) -> float:
    """When the vehicle was sent to on_finish (hold) at the end of the flight."""
    return next(t for t, text in v.log if text == "mode LOITER")


def test_a_low_battery_lands_and_a_spare_joins(paper, tmp_path):
    """uav3's battery drains below fly.battery_reserve mid-flight: it is sent to LAND (before
    its own failsafe, COM_LOW_BAT_ACT 3 at 7%, would), the other three re-plan, and the spare,
    prepared on the ground from the start, takes off where it is and joins them: four again."""
    traj = read_trajectories(paper / "traj")
    starts = {n: tuple(float(x) for x in a["pos"][0]) for n, a in traj.agents.items()}
    starts["spare1"] = (-3.5, 0.0, 0.0)  # on the ground where nobody flies
    ports = dict(zip([*NAMES, "spare1"], free_udp_ports(5), strict=True))
    m = mission(tmp_path / "m.yaml", {n: ports[n] for n in NAMES}, {"spare1": ports["spare1"]},
                battery_reserve=20, hold=HOLD)
    per = {"uav3": {"battery": 24.0, "params": (("COM_LOW_BAT_ACT", 3.0),)}}
    with fleet(starts, ports, per, ready_delay=0.2, heading_refusals=0) as f:
        drained = {}

        def drain() -> None:
            _when(lambda: streaming(f, "uav3"), 240, "uav3 streaming")
            _when(lambda: all(holding(f, n, traj) for n in NAMES), 60, "all holding")
            drained["t"] = f.vehicles["uav3"].now()
            f.vehicles["uav3"].battery_drain = 3.0  # %/s: below 20% within 1.5 s

        helper = Helper(drain)
        r = runner.invoke(app, ["fly", str(paper / "traj"), "-m", str(m), "-o",
                                str(tmp_path / "flight")], env={"COLUMNS": "200"})
        helper.check()
        assert r.exit_code == 0, r.output
        doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
        uav3 = f.vehicles["uav3"]
        texts = [t for _, t in uav3.log]
        assert "mode LAND" in texts, texts
        assert uav3.at_mode["LAND"] and "mode RTL" not in texts  # covplan's LAND came first
        team = ["uav1", "uav2", "uav4", "spare1"]
        spare = f.vehicles["spare1"]
        t_called = next(t for t, text in spare.log if text == "arm requested")
        assert t_called > drained["t"]  # it stayed on the ground until uav3 left
        for n in ["uav1", "uav2", "uav4"]:
            v = f.vehicles[n]
            assert max_gap(v, drained["t"], _end_time(v)) <= GAP, n
        assert max_gap(spare, t_called + 2.0, _end_time(spare)) <= GAP
        assert closest_pair(f, team) >= 0.5 - 1e-3
    assert doc["outcome"] == "completed"
    leave, join = doc["reconfigurations"]
    assert leave["left"] == ["uav3"] and leave["applied"], leave
    assert leave["reason"].startswith("battery ") and "< reserve 20%" in leave["reason"]
    assert leave["team"] == ["uav1", "uav2", "uav4"]
    assert join["joined"] == ["spare1"] and join["applied"] and join["team"] == team, join
    assert join["t"] > leave["t_switch"]
    t_end = yaml.safe_load((paper / "plan" / "plan.yaml").read_text())["t_end"]
    for rec in (leave, join):
        assert rec["converged"] and rec["certificate"]["passed"], rec
    want = offline_cov(paper, [{"t": t_end + 1.0, "leave": "uav3"}])
    assert abs(leave["cov_after"] - want) <= 0.01 * abs(want), (leave["cov_after"], want)
    pose = join["joined_pose"]["spare1"]
    want = offline_cov(paper, [{"t": t_end + 1.0, "leave": "uav3"},
                               {"t": t_end + 60.0, "join": {"name": "spare1", **pose}}])
    assert abs(join["cov_after"] - want) <= 0.01 * abs(want), (join["cov_after"], want)
    by = {v["name"]: v for v in doc["vehicles"]}
    assert by["uav3"]["status"] == "left" and by["uav3"]["battery"] < 20
    assert by["spare1"]["role"] == "spare" and by["spare1"]["joined_at"] == join["t_switch"]
    for n in team:
        assert by[n]["status"] == "completed" and by[n]["final_error"] < 0.15, by[n]
    rows = flight_rows(tmp_path / "flight")
    assert join["t"] <= rows["spare1"].min() < join["t_switch"]  # from its join on


def test_why_a_vehicle_leaves(tmp_path):
    """The watchdog's reasons from a real link's state (a socket, no vehicle behind it): a
    pilot's mode, the autopilot's own RTL on a low battery, covplan's battery reserve (the
    vehicle is sent to on_leave), a lost link, a position that is not a number (LAND)."""
    make_traj(tmp_path / "traj", 1)
    traj = read_trajectories(tmp_path / "traj")
    port = free_udp_ports(1)[0]
    opt = FlyOptions(battery_reserve=20.0, on_leave="rtl", link_timeout=1.5)
    flight = Flight(traj, {"v0": f"udpin:127.0.0.1:{port}"}, opt)
    link = VehicleLink("v0", f"udpin:127.0.0.1:{port}", 255)
    try:
        run = VehicleRun("v0", link, None, traj.agents["v0"], phase="stream",
                         expect_mode="OFFBOARD", mode_seen=True)
        link.autopilot, link.last_hb = "px4", time.monotonic()
        link.pos_ned, link.battery = np.zeros(3), 50.0
        link.custom_mode = mv.px4_custom_mode("OFFBOARD")
        assert flight._loss(run) is None
        link.custom_mode = mv.px4_custom_mode("POSCTL")
        assert flight._loss(run)[:2] == ("pilot took over (mode POSCTL)", None)
        link.custom_mode, link.battery = mv.px4_custom_mode("RTL"), 6.0
        assert flight._loss(run)[:2] == ("autopilot took over (battery 6%, mode RTL)", None)
        link.custom_mode, link.battery = mv.px4_custom_mode("OFFBOARD"), 19.0
        assert flight._loss(run)[:2] == ("battery 19% < reserve 20%", "rtl")
        link.battery = float("nan")  # not reported: not watched
        assert flight._loss(run) is None
        link.pos_ned = np.array([np.nan, 0.0, 0.0])
        assert flight._loss(run)[:2] == ("position not a number", "land")
        link.last_hb = time.monotonic() - 2.0
        reason, send, abort_msg, _ = flight._loss(run)
        assert reason.startswith("link lost (nothing heard for 2.") and send is None
        assert abort_msg.startswith("vehicle 'v0' lost (nothing heard")  # policy abort: as before
        # any message of the vehicle is a life sign, not only its 1 Hz heartbeat
        link.seen[mv.MSG_LOCAL_POSITION_NED] = time.monotonic() - 0.2
        assert flight._loss(run)[0] == "position not a number"  # (set above), not lost
        link.seen.clear()
        # covplan did not run from 1.5 s to 0.5 s ago: its silence counts from then, 0.5 s
        stalls = flight.supervisor.stalls
        now = time.monotonic()
        stalls.deaf.append((now - 1.5, now - 0.5))
        assert stalls.silence(link, now) == pytest.approx(0.5, abs=0.05)
        assert flight._loss(run)[0] == "position not a number"
        link.pos_ned = np.zeros(3)
        assert flight._loss(run) is None
        # nor while its receive thread is overdue: that time is not its silence either
        link._stop.set()  # its receive thread stops coming round (a real one: 1 s overdue)
        link._thread.join(2)
        link.read_at = now - 0.2  # from 0.3 s after the stall on, it did not listen
        assert stalls.silence(link, now + 1.0) == pytest.approx(0.3, abs=0.05)
        # a pilot's switch just after another link's receive thread was late, or after a stall
        # shorter than its COM_OF_LOSS_T: the streams ran, or not long enough for PX4's
        # offboard loss; the pilot's, as ever
        link.last_hb, link.custom_mode = time.monotonic(), mv.px4_custom_mode("POSCTL")
        stalls._record(now - 2.0, now - 1.4, "the receive thread of 'v9' did not run", 0.0)
        assert flight._loss(run)[0] == "pilot took over (mode POSCTL)"
        link.params["COM_OF_LOSS_T"] = 2.0
        stalls._record(now - 2.5, now - 1.5, "the process did not run", 0.0)
        assert flight._loss(run)[0] == "pilot took over (mode POSCTL)"
        assert "v0" not in flight.supervisor._failsafe
        # its autopilot takes a mode just after covplan's stall (as long as its
        # COM_OF_LOSS_T): its failsafe, and the flight aborts whatever on_vehicle_loss says
        link.params["COM_OF_LOSS_T"] = 1.0
        link.last_hb, link.custom_mode = time.monotonic(), mv.px4_custom_mode("RTL")
        reason, send, abort_msg, _ = flight._loss(run)
        assert reason == "autopilot took over (its failsafe after covplan's stall of 1.0 s: " \
            "the process did not run, mode RTL)", reason
        assert "the flight aborts" in abort_msg and "v0" in flight.supervisor._failsafe
    finally:
        link.close()


def test_the_stalls_of_covplan_are_measured_not_losses(tmp_path):
    """The watchdog's own clock: a round late by more than fly.stall_time is covplan's stall
    (recorded, the common clock stopped for as long); two links silent at once are no loss;
    a receive thread's gap is its own stall."""
    from covplan.fly.stalls import covered

    assert covered([(0, 2), (1, 3), (5, 6)], 0.5, 5.5) == pytest.approx(3.0)
    assert covered([], 0, 1) == 0.0 and covered([(2, 3)], 0, 1) == 0.0
    make_traj(tmp_path / "traj", 2)
    traj = read_trajectories(tmp_path / "traj")
    ports = free_udp_ports(2)
    flight = Flight(traj, {f"v{k}": f"udpin:127.0.0.1:{p}" for k, p in enumerate(ports)},
                    FlyOptions(link_timeout=1.5))
    links = [VehicleLink(f"v{k}", f"udpin:127.0.0.1:{p}", 255) for k, p in enumerate(ports)]
    try:
        for k in links:  # only the gaps this test gives them, at the times it says
            k._stop.set()
            k._thread.join(2)
            k.read_at = math.inf
        stalls, fleet = flight.supervisor.stalls, flight.fleet
        fleet.go.set()
        fleet.t0 = t0 = time.monotonic() - 10.0
        now = time.monotonic()
        # (3.03 s: no figure of the message on a rounding edge, 2.95 s was "2.9" or "3.0"
        # depending on the clock's last bits)
        stalls.tick(now - 3.03, links)
        stalls.tick(now, links)  # the supervisor did not run for 3.03 s
        (rec,) = stalls.records
        # (less the supervisor's own sleep between two rounds)
        assert rec["duration"] == pytest.approx(2.98) and rec["what"] == "the process did not run"
        assert rec["t"] == pytest.approx(7.02, abs=1e-3)
        assert fleet.t0 == pytest.approx(t0 + 2.96)  # the mission clock stood still meanwhile
        assert "covplan stalled for 3.0 s at 7.0 s" in fleet.events[-1]
        for k in links:  # heard 4 s ago: its silence counts from the stall's end
            k.last_hb = now - 4.0
        assert stalls.silence(links[0], now + 1.0) == pytest.approx(1.0)
        for k in links:  # both silent for 2 s while covplan listened: no loss, a silence
            k.last_hb = now
        for t in np.arange(0.1, 2.0, 0.1):  # the supervisor's rounds, on time
            stalls.tick(now + t, links)
        stalls.tick(now + 2.0, links)
        assert stalls.all_silent(now + 2.0) == pytest.approx(2.0)
        links[0].last_hb = now + 2.02
        stalls.tick(now + 2.03, links)
        assert stalls.all_silent(now + 2.03) == 0.0
        assert stalls.records[-1]["what"] == "every link (2) silent at once"
        # v1 is still silent: lost only if it stays so while v0 is heard (from now + 2.03)
        assert stalls.silence(links[1], now + 3.0) == pytest.approx(0.97)
        links[1].read_gaps.append((now + 1.0, now + 1.8))  # its receive thread late 0.8 s
        stalls.tick(now + 2.04, links)
        assert stalls.records[-1]["what"] == "the receive thread of 'v1' did not run"
        links[1].last_hb = now + 2.5  # heard again
        links[1].read_gaps.append((now + 2.6, now + 3.2))
        assert stalls.silence(links[1], now + 3.5) == pytest.approx(0.3)  # from the gap's end
        stalls.tick(now + 2.05, links)
        assert len(stalls.records) == 4  # each once
    finally:
        for k in links:
            k.close()


def test_what_was_alive_before_the_flight_is_frozen_while_it_flies():
    """No full garbage collection walks the heap the flight found (covplan.fly.stalls.
    frozen_heap): it is frozen while the flight runs, what the flight makes is not (it is
    collected as usual), and everything is the collector's again after (also when the flight
    raises). (Counts only: walking gc.get_objects() would itself hold the lock for a second.)"""
    from covplan.fly.stalls import frozen_heap

    assert gc.get_freeze_count() == 0
    with frozen_heap():
        frozen = gc.get_freeze_count()
        made = [[k] for k in range(1000)]  # the flight's own objects: not frozen
        # (a frozen object may still be freed by its reference count: fewer, never more)
        assert frozen > 1000 and gc.get_freeze_count() <= frozen and gc.is_tracked(made[0])
        gc.collect()  # a full collection meanwhile leaves the frozen ones where they are
        assert frozen - 100 < gc.get_freeze_count() <= frozen
    assert gc.get_freeze_count() == 0
    with pytest.raises(RuntimeError), frozen_heap():
        raise RuntimeError("the flight failed")
    assert gc.get_freeze_count() == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl(2) is Linux's")
def test_no_huge_page_scan_holds_the_memory_map_while_a_flight_or_fleet_runs():
    """covplan.fly.memory.unscanned_memory: transparent huge pages are off for the process
    (so khugepaged never holds its memory map) from the first user's start to the last one's
    end, whatever the order they end in, also when one raises; the processes it starts (the
    re-planning worker) inherit it; a process that had them off keeps them off."""
    from covplan.fly.memory import PR_SET_THP_DISABLE, _prctl, huge_pages_off, unscanned_memory

    def child() -> str:
        out = subprocess.run([sys.executable, "-c", "print(open('/proc/self/status').read())"],
                             capture_output=True, text=True, check=True).stdout
        return out.split("THP_enabled:")[1].split()[0]

    assert not huge_pages_off() and child() == "1"
    a, b = unscanned_memory(), unscanned_memory()
    a.__enter__()
    assert huge_pages_off() and child() == "0"
    b.__enter__()
    a.__exit__(None, None, None)  # the fleet stops before the flight ends: still off
    assert huge_pages_off()
    b.__exit__(None, None, None)
    assert not huge_pages_off()
    with pytest.raises(RuntimeError), unscanned_memory():
        assert huge_pages_off()
        raise RuntimeError("the flight failed")
    assert not huge_pages_off()
    assert _prctl(PR_SET_THP_DISABLE, 1) == 0  # set by whoever started us
    try:
        with unscanned_memory():
            pass
        assert huge_pages_off()
    finally:
        _prctl(PR_SET_THP_DISABLE, 0)


def test_a_pilot_takes_one_and_the_operator_removes_another(paper, tmp_path):
    """`covplan fly` in its own process: uav1's pilot flips to POSCTL mid-flight (it is left to
    the pilot: no more setpoints, no LAND), then the operator types `remove uav4` (it is sent
    to fly.on_leave, LAND); uav2 and uav3 carry on to the end."""
    traj = read_trajectories(paper / "traj")
    starts = {n: tuple(float(x) for x in a["pos"][0]) for n, a in traj.agents.items()}
    ports = dict(zip(NAMES, free_udp_ports(4), strict=True))
    m = mission(tmp_path / "m.yaml", ports)

    def thp_as_the_system_has_it() -> None:  # not inherited from this process's fleet
        if sys.platform.startswith("linux"):
            from covplan.fly.memory import PR_SET_THP_DISABLE, _prctl

            _prctl(PR_SET_THP_DISABLE, 0)

    with fleet(starts, ports, ready_delay=0.2, heading_refusals=0) as f:
        proc = subprocess.Popen([sys.executable, "-m", "covplan.cli", "fly",
                                 str(paper / "traj"), "-m", str(m), "-o",
                                 str(tmp_path / "flight")], cwd=ROOT, stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=thp_as_the_system_has_it)
        try:
            _when(lambda: streaming(f, "uav1"), 240, "uav1 streaming")
            # the flying process keeps khugepaged off its memory map (memory.unscanned_memory)
            status = Path(f"/proc/{proc.pid}/status")
            if status.exists():
                assert "THP_enabled:\t0" in status.read_text()
            f.vehicles["uav1"].pilot("POSCTL")
            time.sleep(1.5)
            proc.stdin.write("remove uav4\n")
            proc.stdin.flush()
            out, err = proc.communicate(timeout=180)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0, err
        uav1, uav4 = f.vehicles["uav1"], f.vehicles["uav4"]
        assert uav1.mode == "POSCTL" and uav1.armed  # still the pilot's
        t_pilot = next(t for t, text in uav1.log if text == "pilot switch: POSCTL")
        # the ground learns of the switch only from the next HEARTBEAT (1 Hz, as PX4 sends it),
        # then the watchdog's 50 ms poll: no setpoint once that has had time to arrive
        assert not [t for t in uav1.sp_rx if t > t_pilot + 1.5]
        assert "mode LAND" in [t for _, t in uav4.log]  # fly.on_leave
        # (the setpoint gaps are checked by the two flights above; here, with fly in its own
        # process and two re-plans in quick succession, up to ~90 ms were seen under load)
        assert closest_pair(f, ["uav2", "uav3"]) >= 0.5 - 1e-3
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    assert doc["outcome"] == "completed"
    first, second = doc["reconfigurations"]
    assert first["left"] == ["uav1"] and first["reason"] == "pilot took over (mode POSCTL)"
    assert second["left"] == ["uav4"] and second["reason"] == "removed by operator"
    assert second["team"] == ["uav2", "uav3"] and first["applied"] and second["applied"]
    by = {v["name"]: v for v in doc["vehicles"]}
    assert [by[n]["status"] for n in NAMES] == ["left", "completed", "completed", "left"]
