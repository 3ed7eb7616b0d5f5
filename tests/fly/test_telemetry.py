"""Telemetry that cannot steer: the rest pose and position jumps (covplan.fly.telemetry).

The rogue peers of the UDP tests send from the simulated vehicle's own socket (the worst
case without signing: a sender that can spoof the vehicle's address, which the link's pinning
cannot tell from the vehicle). Every fleet, socket and link is closed at the end of its test.
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from test_fly import check_completed, fleet, setup
from typer.testing import CliRunner

from covplan.cli import app
from covplan.fly import _mavlink as mv
from covplan.fly.telemetry import PositionGate, rest_pose

MAV = mv.MAV


# ---------------------------------------------------------------------------------- the gate
@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.005, 0.2), st.floats(-1, 1), st.floats(-1, 1),
                          st.floats(-1, 1)), min_size=1, max_size=40))
def test_a_vehicle_that_moves_within_max_speed_is_always_kept(steps):
    """Positions that move at most max_speed between them are all poses; one 30 m off
    in between is a fault and changes nothing."""
    gate = PositionGate("v")
    gate.configure(max_speed=5.0, slack=0.0, lost_after=2.0)
    t, p = 0.0, np.zeros(3)
    assert gate.admit(p, t) is not None
    for dt, *d in steps:
        d = np.array(d)
        n = float(np.linalg.norm(d))
        step = d / n * 5.0 * dt * 0.999 if n > 0 else d
        assert gate.admit(p + np.array([30.0, 0, 0]), t + dt / 2) is None
        t, p = t + dt, p + step
        kept = gate.admit(p, t)
        assert kept is not None and np.allclose(kept, p)
    assert gate.faults == len(steps) and not gate.lost


def test_a_jump_is_a_fault_and_a_lasting_one_loses_the_position():
    gate = PositionGate("v")
    assert gate.admit(np.zeros(3), 0.0) is not None
    assert gate.admit(np.array([50.0, 0, 0]), 0.02) is not None  # open until configured
    gate.configure(max_speed=10.0, slack=0.25, lost_after=2.0)
    assert gate.admit(np.array([50.0, 0, 1.0]), 0.04) is None  # 1 m in 20 ms
    assert gate.admit(np.array([50.2, 0, 0]), 0.06) is not None  # 0.2 m: within the slack
    nan = gate.admit(np.array([np.nan, 0, 0]), 0.08)
    assert nan is not None and np.isnan(nan[0])  # passed on, never a reference
    assert gate.admit(np.array([50.3, 0, 0]), 0.1) is not None
    # 5 m away: a fault until the vehicle can have got there (10 m/s: 0.475 s with the slack)
    got = [gate.admit(np.array([55.3, 0, 0]), 0.1 + 0.1 * k) for k in range(1, 8)]
    assert [g is None for g in got] == [True] * 4 + [False] * 3
    kept, faults = gate.since(0.05)
    assert len(kept) == 2 + 3 and faults == 4 and gate.faults == 5 and not gate.lost
    # 100 m away for longer than lost_after: the position is lost, for good
    got = [gate.admit(np.array([155.3, 0, 0]), 0.8 + 0.1 * k) for k in range(1, 30)]
    assert all(g is None for g in got[:20]) and all(np.isnan(g).all() for g in got[21:])
    assert gate.lost
    assert np.isnan(gate.admit(np.array([55.3, 0, 0]), 4.0)).all()


def test_rest_pose_refusals():
    still = np.array([[1.0, 2.0, -0.4]] * 20) + np.linspace(-0.01, 0.01, 20)[:, None]
    ok = rest_pose("v", still, 0, 2.0, -0.41, 0.25, 1.0)
    assert ok.refused == "" and ok.samples == 20 and np.allclose(ok.ned, [1, 2, -0.4], atol=1e-3)
    mixed = still.copy()
    mixed[::3, 2] -= 1.0  # a third of them 1 m up
    cases = {
        "disagree with each other by up to": (mixed, 0, -0.4),
        "jumped faster than it can move (fly.max_speed)": (still, 3, -0.4),
        "+1.00 m above its home position": (still, 0, 0.6),
        "-0.70 m above its home position": (still, 0, -1.1),
        "too few": (still[:3], 0, -0.4),
        "no position while it rests": (np.zeros((0, 3)), 0, None)}
    for says, (s, faults, home) in cases.items():
        r = rest_pose("v", s, faults, 2.0, home, 0.25, 1.0 if "home" not in says else 0.5)
        assert r.refused.startswith("vehicle 'v': rest pose refused: ") and says in r.refused, \
            (says, r.refused)
        assert "\n" not in r.refused
    assert rest_pose("v", still, 0, 2.0, None, 0.25, 1.0).refused == ""  # no home: unchecked


# ------------------------------------------------------------------ rogues on the real link
@contextmanager
def rogue(vehicle, send: Callable[[object, float], None], rate: float = 60.0
          ) -> Iterator[dict[str, int]]:
    """A thread sending ``send(mav, t)`` messages (t: s since it started) from the simulated
    vehicle's own socket, as its system and component, at ``rate`` Hz."""
    sock, dest = vehicle.conn.port, vehicle.conn.destination_addr
    mav = MAV.MAVLink(None, srcSystem=vehicle.sysid, srcComponent=1)

    class Out:
        def write(self, buf: bytes) -> None:
            try:
                sock.sendto(buf, dest)
                count["sent"] += 1
            except OSError:
                pass

    mav.file = Out()
    count = {"sent": 0}
    stop = threading.Event()

    def run() -> None:
        t0 = time.monotonic()
        while not stop.wait(1.0 / rate):
            send(mav, time.monotonic() - t0)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        yield count
    finally:
        stop.set()
        th.join(timeout=5)


def fake_height(vehicle, up: float) -> Callable[[object, float], None]:
    """LOCAL_POSITION_NED where the vehicle is, ``up`` m higher."""
    def send(mav, t: float) -> None:
        p = vehicle.local
        mav.local_position_ned_send(0, float(p[0]), float(p[1]), float(p[2]) - up, 0.0, 0.0,
                                    0.0)
    return send


@pytest.mark.parametrize("up", [1.0, -0.7])
def test_without_signing_a_rogue_cannot_shift_the_frame(tmp_path, up):
    """The issue's attack: fake positions 1 m up (or 0.7 m down) from the vehicle's address
    while it rests. The rest pose is refused (the dry run says so, a flight arms nothing);
    the frame is not shifted."""
    starts, ports, mission = setup(tmp_path, 1)
    args = ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o", str(tmp_path / "flight")]
    with fleet(starts, ports, autopilot="px4") as f:
        v = f.vehicles["v0"]
        with rogue(v, fake_height(v, up)) as sent:
            r = CliRunner().invoke(app, args + (["--dry-run"] if up > 0 else []))
            armed = v.armed
        assert not armed and not v.armed
    assert sent["sent"] > 50
    assert r.exit_code != 0, r.output
    out = " ".join(r.output.split())
    assert "vehicle 'v0': rest pose refused" in out, r.output
    assert "Traceback" not in r.output
    if up < 0:  # the flight: refused before arming, nothing commanded to arm
        assert "refused before arming" in out
        doc = yaml.safe_load((tmp_path / "flight" / "flight.yaml").read_text())
        assert "rest pose refused" in doc["vehicles"][0]["reason"]
        assert doc["vehicles"][0]["position_faults"] > 0


def test_a_flight_completes_through_jumps_and_non_numbers(tmp_path):
    """Without signing, from the vehicle's address: positions 30 m off once it flies (a fault
    each: logged, not a pose; no abort), NaN and infinite attitudes and gimbal quaternions.
    The flight completes within its usual error; nothing non-finite is written as a number.
    (link_timeout 5 s: a loaded test machine starves the simulated fleet's thread.)"""
    starts, ports, mission = setup(tmp_path, 1, link_timeout=5.0)
    with fleet(starts, ports, autopilot="px4") as f:
        v = f.vehicles["v0"]

        def send(mav, t: float) -> None:
            if not v.armed:
                return  # the rest pose stays clean: this is about the flight
            p = v.local
            mav.local_position_ned_send(0, float(p[0]) + 30.0, float(p[1]), float(p[2]),
                                        0, 0, 0)
            mav.attitude_send(0, 0.0, 0.0, math.nan, 0.0, 0.0, math.inf)
            mav.gimbal_device_attitude_status_send(0, 0, 0, 0, [math.nan, 0, math.inf, 0],
                                                   0, 0, 0, 0)

        with rogue(v, send, rate=20.0) as sent:
            r = CliRunner().invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission),
                                         "-o", str(tmp_path / "flight")])
        assert r.exit_code == 0, r.output
    assert sent["sent"] > 30
    doc = check_completed(tmp_path, 1)
    veh = doc["vehicles"][0]
    assert veh["position_faults"] > 10  # completed: within fly.max_error, final error < 0.1 m
    text = (tmp_path / "flight" / "flight.yaml").read_text().lower()
    assert not re.search(r"\.(nan|inf)\b", text)
    fields = {x for row in (tmp_path / "flight" / "flight.csv").read_text().lower().split()
              for x in row.split(",")}
    assert not fields & {"nan", "inf", "-inf", "+inf"}
