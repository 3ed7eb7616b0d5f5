"""A stall of covplan's own process is a stall, not four losses: `covplan fly` in its own
process, stopped with SIGSTOP for 3 s mid-flight over real UDP on the built-in fleet.

With PX4's COM_OF_LOSS_T longer than the stall the vehicles hold their last setpoint and the
flight goes on where it was (the common clock stood still); with PX4's default (1 s) they
fall into their offboard-loss failsafe (RTL here, PX4 SITL without RC), and covplan says so
and aborts: the autopilot took over, no vehicle was lost. Every fleet and process is stopped.
"""

from __future__ import annotations

import csv
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from cp_helpers import ROOT
from test_fly import _when, fleet, make_mission, make_traj

from covplan.cli.sim import free_udp_ports
from covplan.fly import _mavlink as mv

MAV = mv.MAV

STALL = 3.0  # s of SIGSTOP


def streaming(v) -> bool:
    return v.mode == "OFFBOARD" and abs(v.v[1]) > 0.05


@pytest.mark.parametrize("loss_t", [5.0, 1.0], ids=["holds", "failsafe"])
def test_a_stopped_ground_process_is_a_stall_and_loses_no_vehicle(tmp_path, loss_t):
    starts = make_traj(tmp_path / "traj", 2, length=4.0)
    ports = dict(zip(starts, free_udp_ports(2), strict=True))
    mission = make_mission(tmp_path / "m.yaml", starts, ports, link_timeout=1.5)
    with fleet(starts, ports, ready_delay=0.2, params=(("COM_OF_LOSS_T", loss_t),)) as f:
        proc = subprocess.Popen([sys.executable, "-m", "covplan.cli", "fly",
                                 str(tmp_path / "traj"), "-m", str(mission), "-o",
                                 str(tmp_path / "flight")], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "COLUMNS": "250"})
        try:
            _when(lambda: proc.poll() is not None or
                  all(streaming(v) for v in f.vehicles.values()), 240, "streaming")
            assert proc.poll() is None, proc.communicate()
            proc.send_signal(signal.SIGSTOP)
            stopped = {n: v.now() for n, v in f.vehicles.items()}
            time.sleep(STALL)
            proc.send_signal(signal.SIGCONT)
            out, err = proc.communicate(timeout=90)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        text = out + err
        assert not re.search(r"'\w+' lost|link lost|no heartbeat|nothing heard|Traceback", text), text
        assert "covplan stalled for 3." in text and "no vehicle was counted lost" in text
        for n, v in f.vehicles.items():  # no setpoint while covplan stood still
            rx = np.array(list(v.sp_rx))
            during = rx[(rx > stopped[n] + 0.1) & (rx < stopped[n] + STALL - 0.1)]
            assert len(during) == 0, (n, during)
            modes = [text for _, text in v.log if text.startswith("mode ")]
            if loss_t > STALL:
                assert modes == ["mode OFFBOARD", "mode LAND"], modes  # on_finish: land
            else:  # its own failsafe first, then covplan's on_abort (hold)
                # (PX4 returns to Offboard whenever the setpoints come back, and takes its
                # failsafe again on a later gap of a loaded machine; then covplan aborts)
                i = modes.index("mode RTL")
                assert modes[:i] == ["mode OFFBOARD"] and modes[-1] == "mode LOITER", modes
                assert set(modes[i + 1:-1]) <= {"mode OFFBOARD", "mode RTL"}, v.log[-25:]
    doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
    (stall,) = [s for s in doc["stalls"] if s["duration"] > 1.0]
    assert stall["what"] == "the process did not run", stall
    assert STALL - 0.1 < stall["duration"] < STALL + 1.5 and stall["t"] > 0, stall
    if loss_t > STALL:
        assert proc.returncode == 0, text
        assert doc["outcome"] == "completed"
        for v in doc["vehicles"]:
            assert v["status"] == "completed" and v["final_error"] < 0.1, v
        with open(tmp_path / "flight" / "flight.csv") as fh:
            rows = list(csv.DictReader(fh))
        for n in starts:  # the mission clock stood still: no jump in the references' time
            t = np.array([float(r["t"]) for r in rows if r["agent"] == n])
            assert np.all(np.diff(t) > 0) and np.diff(t).max() < 0.5, n
    else:
        assert proc.returncode == 4, text
        assert doc["outcome"] == "aborted"
        assert "its autopilot took over (its failsafe after covplan's stall of 3." in \
            doc["reason"], doc["reason"]
        assert all(v["status"] == "aborted" for v in doc["vehicles"])


def _vehicle(autopilot: str, **params: float):
    from covplan.fly.sim_vehicle import SimOptions, SimVehicle

    port = free_udp_ports(1)[0]  # nobody listens: what it sends goes nowhere
    v = SimVehicle("v", 1, f"127.0.0.1:{port}", SimOptions(autopilot=autopilot,
                                                           params=tuple(params.items())))
    v.armed, v.ready = True, True
    v.p = np.array([0.0, 0.0, -2.0])
    return v


@pytest.mark.parametrize("params,action", [
    ({}, "RTL"),  # COM_OBL_RC_ACT 0 (position mode) without RC: NAV_RCL_ACT 2, Return
    ({"NAV_RCL_ACT": 3.0}, "LAND"), ({"NAV_RCL_ACT": 1.0}, "LOITER"),
    ({"COM_OBL_RC_ACT": 4.0}, "LAND"), ({"COM_OBL_RC_ACT": 5.0}, "LOITER"),
    ({"COM_OBL_RC_ACT": 3.0, "NAV_RCL_ACT": 3.0}, "RTL")])
def test_the_px4_flavour_takes_its_offboard_loss_action_and_returns_to_offboard(params, action):
    """As PX4's commander does (failsafe.cpp, framework.cpp): after COM_OF_LOSS_T without a
    setpoint, COM_OBL_RC_ACT's action at once (no COM_FAIL_ACT_T hold: the mode fallback
    allows a takeover at any time), NAV_RCL_ACT's instead for the modes that need RC, and
    Offboard again once the setpoints come back; a mode taken meanwhile stays."""
    v = _vehicle("px4", COM_OF_LOSS_T=1.0, **params)
    try:
        v.enter("OFFBOARD")
        v.sp_pos, v.sp_time = v.p.copy(), v.now() - 0.9
        v.goal()
        assert v.mode == "OFFBOARD"  # within COM_OF_LOSS_T
        v.sp_time = v.now() - 1.1
        v.goal()
        assert v.mode == action and v.failsafe == action
        assert ("offboard lost: " + action) in [t for _, t in v.log]
        v.goal()
        assert v.mode == action  # stays while the stream is silent
        v.sp_time = v.now()  # the stream is back: the user's intended mode, Offboard
        v.goal()
        assert v.mode == "OFFBOARD" and v.failsafe is None
        v.sp_time = v.now() - 1.1
        v.goal()
        v.set_mode_number(mv.px4_custom_mode("LOITER"), MAV.MAV_CMD_DO_SET_MODE, ack=False)
        v.sp_time = v.now()
        v.goal()
        assert v.mode == "LOITER"  # a mode commanded during the failsafe is kept
    finally:
        v.conn.close()


def test_the_ardupilot_flavour_flies_its_target_on_then_stops_after_guid_timeout():
    """ArduCopter's GUIDED (mode_guided.cpp, AC_PosControl.cpp): the position target moves on
    with its velocity and acceleration; after GUID_TIMEOUT without an update the velocity and
    acceleration are zeroed and it holds where the target got; no mode change."""
    v = _vehicle("ardupilot", GUID_TIMEOUT=3.0)
    try:
        v.enter("GUIDED")
        v.sp_pos, v.sp_vel, v.sp_acc = np.zeros(3), np.array([1.0, 0.0, 0.0]), np.zeros(3)
        v.sp_time = v.now() - 1.0
        goal, vel, _, _, _ = v.goal()
        assert goal[0] == pytest.approx(1.0, abs=0.02) and vel[0] == 1.0
        v.sp_time = v.now() - 5.0
        goal, vel, acc, _, _ = v.goal()
        assert goal[0] == pytest.approx(3.0) and not vel.any() and not acc.any()
        assert v.mode == "GUIDED" and "no target for 3 s: holding" in [t for _, t in v.log]
    finally:
        v.conn.close()
