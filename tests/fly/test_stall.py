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
        assert not re.search(r"'\w+' lost|link lost|no heartbeat|Traceback", text), text
        assert "covplan stalled for 3." in text and "no vehicle was counted lost" in text
        for n, v in f.vehicles.items():  # no setpoint while covplan stood still
            rx = np.array(list(v.sp_rx))
            during = rx[(rx > stopped[n] + 0.1) & (rx < stopped[n] + STALL - 0.1)]
            assert len(during) == 0, (n, during)
            modes = [text for _, text in v.log if text.startswith("mode ")]
            if loss_t > STALL:
                assert modes == ["mode OFFBOARD", "mode LAND"], modes  # on_finish: land
            else:  # its own failsafe first, then covplan's on_abort (hold)
                assert modes[-2:] == ["mode RTL", "mode LOITER"], modes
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
