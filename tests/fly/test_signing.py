"""MAVLink 2 signing on a vehicle link: rogue peers over real UDP on loopback.

The vehicle is a UDP socket signing with the key; the rogues send unsigned, wrongly signed,
forged far-future and replayed packets from the vehicle's own address (the worst case: an
attacker who can spoof it). Every link and socket is closed at the end of its test.
"""

from __future__ import annotations

import contextlib
import struct
import time

import numpy as np
import pytest
from test_link import MAV, Peer, _until

from covplan.cli.sim import free_udp_ports
from covplan.fly import signing
from covplan.fly.link import VehicleLink
from covplan.fly.options import FlightError

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def signed_peer(port: int, key: bytes = KEY, stamp: int | None = None) -> Peer:
    p = Peer(port)
    sg = p.mav.signing
    sg.secret_key, sg.sign_outgoing, sg.link_id = key, True, 1
    sg.timestamp = signing.now_stamp() if stamp is None else stamp
    return p


def packet(peer: Peer, x: float) -> bytes:
    """A LOCAL_POSITION_NED as the peer would send it (its signing state moves on)."""
    return MAV.MAVLink_local_position_ned_message(0, x, 0, 0, 0, 0, 0).pack(peer.mav)


def positions(link: VehicleLink) -> list[float]:
    got: list[float] = []
    link.listeners.append(lambda m: got.append(m.x) if m.get_type() ==
                          "LOCAL_POSITION_NED" else None)
    return got


def make_link(port: int, tmp_path, key: bytes = KEY) -> VehicleLink:
    return VehicleLink("v0", f"udpin:127.0.0.1:{port}", 255, 190, signing_key=key,
                       signing_state=tmp_path / "signing.json")


def test_only_what_is_signed_with_the_key_is_admitted(tmp_path):
    port = free_udp_ports(1)[0]
    link = make_link(port, tmp_path)
    vehicle = signed_peer(port)
    try:
        got = positions(link)
        vehicle.heartbeat()
        link.wait_heartbeat(3.0)
        vehicle.position(1.0)
        # from the vehicle's own address: unsigned, signed with another key
        vehicle.raw(MAV.MAVLink_local_position_ned_message(0, 30, 0, 0, 0, 0, 0).pack(
            MAV.MAVLink(None, srcSystem=1, srcComponent=1)))
        wrong = signed_peer(port, OTHER)
        vehicle.raw(packet(wrong, 30.0))
        vehicle.raw(MAV.MAVLink_radio_status_message(200, 190, 50, 40, 30, 0, 0).pack(
            MAV.MAVLink(None, srcSystem=51, srcComponent=68)))  # a radio's, unsigned: kept
        vehicle.position(2.0)
        assert _until(lambda: got == [1.0, 2.0]), got
        time.sleep(0.1)
        assert got == [1.0, 2.0]
        assert link.signing_refused == {"unsigned": 1, "bad signature": 1}
        assert MAV.MAVLINK_MSG_ID_RADIO_STATUS in link.seen or link.others  # admitted by signing
        # what the link sends is signed with the key
        link.setpoint(np.zeros(3), np.zeros(3), 0.0)
        link.command_nowait(MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
        check = signing.Verifier(KEY)
        check.timestamp = 0
        raw = []
        end = time.monotonic() + 1.0
        while len(raw) < 2 and time.monotonic() < end:
            with contextlib.suppress(TimeoutError):
                raw.append(vehicle.sock.recvfrom(65535)[0])
        assert len(raw) == 2 and all(check.check(r) == "" for r in raw)
        wrong.close()
    finally:
        link.close()
        vehicle.close()


def test_a_forged_far_future_timestamp_does_not_lock_the_vehicle_out(tmp_path):
    """A packet with a timestamp a year ahead and a bad signature: the vehicle's next packets
    are still admitted (pymavlink's own check records the timestamp first and refuses them)."""
    port = free_udp_ports(1)[0]
    link = make_link(port, tmp_path)
    vehicle = signed_peer(port)
    try:
        got = positions(link)
        vehicle.heartbeat()
        link.wait_heartbeat(3.0)
        forger = signed_peer(port, OTHER, stamp=signing.now_stamp() + 365 * 86400 * 100_000)
        forger.mav.signing.link_id = 1  # the vehicle's stream
        forged = bytearray(packet(forger, 30.0))
        vehicle.raw(bytes(forged))
        vehicle.position(1.0)
        vehicle.position(2.0)
        assert _until(lambda: got == [1.0, 2.0]), got
        assert link.signing_refused == {"bad signature": 1}
        forger.close()
    finally:
        link.close()
        vehicle.close()
    # the same three packets through pymavlink's check
    mav = MAV.MAVLink(None)
    mav.signing.secret_key = KEY
    forger = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    forger.signing.secret_key, forger.signing.sign_outgoing = OTHER, True
    forger.signing.link_id = 1
    forger.signing.timestamp = signing.now_stamp() + 365 * 86400 * 100_000
    real = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    real.signing.secret_key, real.signing.sign_outgoing, real.signing.link_id = KEY, True, 1
    real.signing.timestamp = signing.now_stamp()
    bufs = [MAV.MAVLink_local_position_ned_message(0, x, 0, 0, 0, 0, 0).pack(m)
            for m, x in ((real, 0.5), (forger, 30.0), (real, 1.0))]
    kept = []
    for b in bufs:
        with contextlib.suppress(MAV.MAVError):  # pymavlink raises on a refused signature
            kept += [m.x for m in mav.parse_buffer(b) or []]
    assert kept == [0.5]  # locked out after the forged packet


def test_replays_are_refused_within_and_across_runs(tmp_path):
    port = free_udp_ports(1)[0]
    vehicle = signed_peer(port)
    link = make_link(port, tmp_path)
    try:
        got = positions(link)
        vehicle.heartbeat()
        link.wait_heartbeat(3.0)
        recorded = packet(vehicle, 1.0)
        vehicle.raw(recorded)
        vehicle.raw(recorded)  # replayed at once
        assert _until(lambda: got == [1.0])
        time.sleep(0.1)
        assert link.signing_refused == {"replayed (timestamp not newer than its stream's)": 1}
    finally:
        link.close()
    state = (tmp_path / "signing.json").read_text()
    assert KEY.hex() not in state and signing.fingerprint(KEY) in state
    link = make_link(port, tmp_path)  # the next run
    try:
        got = positions(link)
        vehicle.heartbeat()
        link.wait_heartbeat(3.0)
        vehicle.raw(recorded)
        vehicle.position(3.0)
        assert _until(lambda: got == [3.0]), got
        assert sum(link.signing_refused.values()) == 1
    finally:
        link.close()
        vehicle.close()


def test_an_unsigned_vehicle_is_refused_saying_how_to_key_it(tmp_path):
    port = free_udp_ports(1)[0]
    link = make_link(port, tmp_path)
    vehicle = Peer(port)
    try:
        for _ in range(3):
            vehicle.heartbeat()
        with pytest.raises(FlightError) as err:
            link.wait_heartbeat(0.5)
        msg = str(err.value)
        assert "\n" not in msg and "no signed heartbeat" in msg and "SETUP_SIGNING" in msg
        assert "MAV_SIGN_CFG" in msg and link.pin is None
    finally:
        link.close()
        vehicle.close()


def test_key_files(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexed = tmp_path / "hex.key"
    hexed.write_text(KEY.hex() + "\n")
    assert signing.read_key(raw, "fly.signing_key") == KEY
    assert signing.read_key(hexed, "fly.signing_key") == KEY
    short = tmp_path / "short.key"
    short.write_bytes(b"secret")
    for path, says in ((short, "holds 6 bytes"), (tmp_path / "none.key", "cannot read")):
        with pytest.raises(signing.SigningKeyError) as err:
            signing.read_key(path, "fly.vehicles.v0.signing_key")
        msg = str(err.value)
        assert says in msg and "fly.vehicles.v0.signing_key" in msg and str(path) in msg
        assert "\n" not in msg


def test_the_signature_block_is_what_the_spec_says():
    """Independent of pymavlink: sha256(key + packet up to the timestamp)[:6]."""
    enc = MAV.MAVLink(None, srcSystem=3, srcComponent=1)
    enc.signing.secret_key, enc.signing.sign_outgoing = KEY, True
    enc.signing.link_id, enc.signing.timestamp = 7, 123456789
    buf = MAV.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(enc)
    assert buf[2] & 1 and buf[-13] == 7
    low, high = struct.unpack("<IH", buf[-12:-6])
    assert low + (high << 32) == 123456789
    assert signing.signature(KEY, buf[:-6]) == buf[-6:]
    v = signing.Verifier(KEY)
    v.timestamp = 0
    assert v.check(buf) == ""
    tampered = bytearray(buf)
    tampered[12] ^= 1
    assert v.check(bytes(tampered)) == "bad signature"


def test_fly_with_a_key_refuses_a_fleet_that_does_not_sign(tmp_path):
    """`covplan fly --dry-run` with fly.signing_key against the built-in fleet unsigned: the
    vehicle is refused before anything is armed, saying how to key it; a key file that holds
    no key is one line naming it. The key never appears in the output."""
    import yaml
    from test_fly import fleet, make_mission, make_traj
    from typer.testing import CliRunner

    from covplan.cli import app

    starts = make_traj(tmp_path / "traj", 1)
    port = free_udp_ports(1)[0]
    mission = make_mission(tmp_path / "mission.yaml", starts, {"v0": port})
    raw = yaml.safe_load(mission.read_text())
    raw["fly"]["signing_key"] = "fleet.key"  # relative to the mission file
    mission.write_text(yaml.safe_dump(raw))
    (tmp_path / "fleet.key").write_text("ab" * 31 + "\n")  # 31 bytes
    args = ["fly", str(tmp_path / "traj"), "-m", str(mission), "-o", str(tmp_path / "flight"),
            "--dry-run"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2, r.output
    assert "fleet.key" in r.output and "holds 63 bytes" in r.output
    assert len(r.output.strip().splitlines()) == 1
    (tmp_path / "fleet.key").write_bytes(KEY)
    with fleet(starts, {"v0": port}) as f:
        r = CliRunner().invoke(app, args)
        assert not any(v.armed for v in f.vehicles.values())
    assert r.exit_code != 0, r.output
    assert "no signed heartbeat" in r.output and "SETUP_SIGNING" in r.output, r.output
    assert KEY.hex() not in r.output and "Traceback" not in r.output


def test_mission_keys_resolve_per_vehicle(tmp_path):
    """fly.vehicles.<name>.signing_key wins over fly.signing_key; both are relative to the
    mission file; the key's content is not read by the mission."""
    import yaml

    from covplan.mission import load_mission

    starts = {"a": (0.0, 0.0, 1.0), "b": (3.0, 0.0, 1.0)}
    raw = {"name": "t", "agents": [{"name": n, "position": list(p)} for n, p in starts.items()],
           "fly": {"signing_key": "keys/fleet.key",
                   "vehicles": {"a": {"connection": "udpin:127.0.0.1:14540",
                                      "signing_key": "/abs/a.key"},
                                "b": {"connection": "udpin:127.0.0.1:14541"}},
                   "spares": {"s": {"connection": "udpin:127.0.0.1:14542"}}}}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(raw))
    fly = load_mission(tmp_path / "m.yaml").fly
    assert str(fly.vehicles["a"].signing_key) == "/abs/a.key"
    assert fly.vehicles["b"].signing_key == tmp_path / "keys" / "fleet.key"
    assert fly.spares["s"].signing_key == tmp_path / "keys" / "fleet.key"
    assert fly.signing_key == tmp_path / "keys" / "fleet.key"
    del raw["fly"]["signing_key"]
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(raw))
    assert load_mission(tmp_path / "m.yaml").fly.vehicles["b"].signing_key is None


def test_a_signed_flight_on_the_built_in_fleet_completes_under_attack(tmp_path):
    """Two PX4 vehicles keyed as `covplan sim --signing-key` keys them; a rogue floods the
    ground station's ports with unsigned, wrongly signed, forged far-future and replayed
    (old, correctly signed) heartbeats and positions with the vehicles' system ids: all are
    refused, the flight completes, and the key is in neither the flight folder nor the
    output."""
    import threading

    from test_fly import check_completed, fleet, setup
    from typer.testing import CliRunner

    from covplan.cli import app

    starts, ports, mission = setup(tmp_path, 2, signing_key=str(tmp_path / "fleet.key"))
    (tmp_path / "fleet.key").write_bytes(KEY)
    stop = threading.Event()
    counts = {"sent": 0}

    def rogue() -> None:
        year = 365 * 86400 * 100_000
        peers = []
        for k, port in enumerate(ports.values()):
            kinds = [Peer(port, k + 1), signed_peer(port, OTHER),
                     signed_peer(port, OTHER, stamp=signing.now_stamp() + year),
                     signed_peer(port, KEY, stamp=signing.now_stamp() - 3600 * 100_000)]
            for p in kinds:
                p.mav.srcSystem = k + 1
            peers += kinds
        try:
            while not stop.is_set():
                for p in peers:
                    p.heartbeat(custom_mode=mv.px4_custom_mode("POSCTL"),
                                base_mode=MAV.MAV_MODE_FLAG_SAFETY_ARMED)
                    p.position(30.0)
                    p.raw(b"\xfd")
                    counts["sent"] += 3
                    if p.mav.signing.sign_outgoing and p.mav.signing.secret_key == KEY:
                        p.mav.signing.timestamp -= 2  # stays an old recording
                time.sleep(0.05)
        finally:
            for p in peers:
                p.close()

    from covplan.fly import _mavlink as mv

    with fleet(starts, ports) as f:
        for v in f.vehicles.values():
            v.enable_signing(KEY)
        t = threading.Thread(target=rogue, daemon=True)
        t.start()
        try:
            r = CliRunner().invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(mission),
                                         "-o", str(tmp_path / "flight")])
        finally:
            stop.set()
            t.join(timeout=5)
        assert r.exit_code == 0, r.output
        assert all(v.signing_refused == 0 for v in f.vehicles.values())
    check_completed(tmp_path, 2)
    assert counts["sent"] > 100
    for path in (tmp_path / "flight").rglob("*"):
        if path.is_file():
            assert KEY not in path.read_bytes() and KEY.hex().encode() not in path.read_bytes()
    assert KEY.hex() not in r.output


def test_covplan_sim_signing_key(tmp_path):
    """`covplan sim --signing-key`: the fleet signs (a link with the key hears it, one with
    another key is refused saying how to key it) and a bad key file is one line."""
    import signal
    import subprocess
    import sys

    from cp_helpers import ROOT

    (tmp_path / "k").write_bytes(KEY)
    (tmp_path / "bad").write_bytes(b"123")
    port = free_udp_ports(1)[0]
    cmd = [sys.executable, "-m", "covplan.cli", "sim", "--vehicles", "1", "--base-port",
           str(port)]
    bad = subprocess.run(cmd + ["--signing-key", str(tmp_path / "bad")], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--signing-key" in bad.stderr + bad.stdout
    assert "Traceback" not in bad.stderr
    link = make_link(port, tmp_path)
    proc = subprocess.Popen(cmd + ["--signing-key", str(tmp_path / "k")], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        link.wait_heartbeat(20.0)
        assert link.autopilot == "px4" and link.signing_refused == {}
        link.close()
        other = make_link(port, tmp_path, OTHER)
        try:
            with pytest.raises(FlightError, match="no signed heartbeat"):
                other.wait_heartbeat(2.0)
            assert other.signing_refused.get("bad signature", 0) >= 1
        finally:
            other.close()
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=20)
    finally:
        link.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_vehicle_named_on_the_command_line_gets_the_fleets_key(tmp_path):
    """fly.signing_key and no fly.vehicles: `--vehicle v0=udpin:...` is keyed too (it was
    flown unsigned), so the unsigned built-in fleet is refused before anything is armed;
    signing.vehicle_keys gives upload the same keys."""
    import yaml
    from test_fly import fleet, make_traj
    from typer.testing import CliRunner

    from covplan.cli import app
    from covplan.mission import load_mission

    starts = make_traj(tmp_path / "traj", 1)
    port = free_udp_ports(1)[0]
    raw = {"name": "t", "agents": [{"name": "v0", "position": list(starts["v0"])}],
           "fly": {"hold": 1.0, "signing_key": "fleet.key"}}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(raw))
    (tmp_path / "fleet.key").write_bytes(KEY)
    with fleet(starts, {"v0": port}) as f:
        r = CliRunner().invoke(app, ["fly", str(tmp_path / "traj"), "-m", str(tmp_path / "m.yaml"),
                                     "--vehicle", f"v0=udpin:127.0.0.1:{port}", "--dry-run"],
                               env={"XDG_STATE_HOME": str(tmp_path / "state")})
        assert not f.vehicles["v0"].armed
    assert r.exit_code != 0 and "no signed heartbeat" in r.output, r.output
    fly = load_mission(tmp_path / "m.yaml").fly
    assert signing.vehicle_keys(fly, ["v0"]) == {"v0": tmp_path / "fleet.key"}
    raw["fly"]["vehicles"] = {"v0": {"connection": "udpin:127.0.0.1:1", "signing_key": "own.key"}}
    raw["fly"]["spares"] = {"s": {"connection": "udpin:127.0.0.1:2"}}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(raw))
    fly = load_mission(tmp_path / "m.yaml").fly
    assert signing.vehicle_keys(fly, ["v0", "s", "x"]) == {
        "v0": tmp_path / "own.key", "s": tmp_path / "fleet.key", "x": tmp_path / "fleet.key"}
    del raw["fly"]["signing_key"]
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(raw))
    assert signing.vehicle_keys(load_mission(tmp_path / "m.yaml").fly, ["s", "x"]) == \
        {"s": None, "x": None}
