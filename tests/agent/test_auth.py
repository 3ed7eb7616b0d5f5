"""Zenoh user/password authentication: a peer without the team's credentials is refused."""

from __future__ import annotations

import subprocess
import time

from agent_helpers import agent_args, endpoint, env, free_tcp_ports

from covplan.agent._zenoh import Bus, BusOptions


def test_a_peer_without_credentials_is_refused(paper, tmp_path):
    _m, _lm, lm_path, _r = paper
    cred = tmp_path / "team.txt"
    cred.write_text("ground:g-secret\nuav1:u1-secret\n")
    port, p2, p3, p4 = free_tcp_ports(4)
    ground = Bus(BusOptions(listen=(endpoint(port),), user="ground", password="g-secret",
                            dictionary=cred))
    heard: list[bytes] = []
    try:
        ground.subscribe("covplan/auth/**", lambda k, d: heard.append(d))
        ground.serve("covplan/auth/ping", lambda k, d: b"pong")
        good = Bus(BusOptions(listen=(endpoint(p2),), connect=(endpoint(port),), user="uav1",
                              password="u1-secret", dictionary=cred))
        bad = Bus(BusOptions(listen=(endpoint(p3),), connect=(endpoint(port),), user="uav1",
                             password="guess", dictionary=cred))
        try:
            reply = None
            for _ in range(20):  # the authorised peer gets in (once its link is up)
                reply = good.request("covplan/auth/ping", b"", 0.5)
                if reply:
                    break
            assert reply == b"pong"
            good.put("covplan/auth/x", b"member")
            bad.put("covplan/auth/x", b"intruder")
            assert bad.request("covplan/auth/ping", b"", 1.0) is None
            time.sleep(0.5)
            assert b"member" in heard and b"intruder" not in heard
        finally:
            good.close()
            bad.close()
        # and `covplan agent` with the wrong password reaches nobody: one line, non-zero exit
        cmd = agent_args("uav1", lm_path, p4, [port], "--user", "uav1", "--password", "guess",
                         "--credentials", str(cred), "--start-timeout", "2")
        r = subprocess.run(cmd, capture_output=True, text=True, env=env(), timeout=180)
        assert r.returncode != 0
        assert "no peer reached" in r.stderr and "credentials" in r.stderr, r.stderr
        assert "Traceback" not in r.stderr
        assert heard.count(b"intruder") == 0
    finally:
        ground.close()
