"""What `covplan watch` writes of agents that fly (covplan.agent.record), from flight messages
made here: fly's flight folder with the plan and references beside it, read back by report's
loader; gaps, a silent agent and the team's clock."""

from __future__ import annotations

import numpy as np
import yaml

from covplan.agent.flight import fly_options
from covplan.agent.record import ROW, Heard, flight_folders, sibling_names, vehicle_run
from covplan.io.folders import write_folder
from covplan.plan.folder import plan_files
from covplan.report.report import find_folders, load_inputs


def rows(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Flight log rows at times t (s) holding reference p, measured 1 cm off, no gimbal."""
    a = np.zeros((len(t), ROW))
    a[:, 0] = t
    a[:, 1:4] = p
    a[:, 6:9] = p + [0.01, 0, 0]
    a[:, 10] = np.nan
    return a


def test_the_watch_writes_flys_folder_with_gaps_and_silent_agents_and_report_loads_it(
        paper, tmp_path):
    m, lm, lm_path, res = paper
    start = {a.name: np.array(a.position, float) for a in m.agents}
    vehicle = {"role": "member", "connection": "udpin:127.0.0.1:1", "autopilot": "px4",
               "battery": 80.0, "frame": {"source": "origin", "origin": [0, 0, 0], "yaw": 0.0,
                                          "ground_offset": 0.0},
               "statustexts": ["ok"], "warnings": []}
    # uav1: its own clock 5 s ahead of the team's; two messages out of order, one row twice,
    # one message lost (0.5 to 1.0 s of the team's clock); its last state heard (completed)
    h1 = Heard()
    p1 = start["uav1"]
    h1.add({"i": 0, "t0": 5.0, "status": "flying", "vehicle": vehicle},
           rows(5.0 + np.array([0.5]), p1))
    h1.add({"i": 0, "t0": 5.0, "status": "flying"}, rows(5.0 + np.array([0.0, 0.25, 0.5]), p1),
           np.array([0.01, 0.03, 0.02]))  # fly's tracking errors of these rows
    h1.add({"i": 0, "t0": 5.0, "status": "completed", "final": True, "vehicle": vehicle},
           rows(5.0 + np.array([1.0, 1.5]), p1))
    h1.add({"i": 0, "t0": 5.0, "status": "flying"}, rows(np.array([9.0]), p1))  # after final
    # uav2: went silent (no final state, token gone without its goodbye)
    h2 = Heard()
    h2.add({"i": 1, "t0": 0.0, "status": "flying", "vehicle": vehicle},
           rows(np.array([-1.0, 0.0, 0.7]), start["uav2"]))
    runs = [vehicle_run("uav1", h1, False, True, "test"),
            vehicle_run("uav2", h2, False, False, "test")]
    assert [r[0] for r in runs[0].rows] == [0.0, 0.25, 0.5, 1.0, 1.5]  # the gap: no rows
    assert runs[0].status == "completed" and runs[1].status == "left"
    assert runs[1].left_at == 0.7 and "went silent" in runs[1].reason
    fo = fly_options(m)
    out = tmp_path / "watch"
    files = plan_files(res, lm, m.name, m.source, str(lm_path))
    starts = {a.name: (np.array(a.position, float), np.array([1.0, 0, 0])) for a in m.agents}
    folders = flight_folders(runs, starts, out, files, fo.fly, fo.follow.speed,
                             fo.follow.accel, fo.follow.yaw_rate, "test")
    assert [f[0] for f in folders] == [*sibling_names(out), out]
    for path, content, kind in folders:
        write_folder(path, content, kind)
    doc = yaml.safe_load((out / "flight.yaml").read_text())
    assert doc["outcome"] == "aborted" and "1 of 2 vehicles completed" in doc["reason"]
    assert [v["status"] for v in doc["vehicles"]] == ["completed", "left"]
    assert doc["vehicles"][0]["max_error"] == 0.03 and doc["vehicles"][0]["mean_error"] == 0.02
    assert doc["vehicles"][1]["max_error"] is None  # no error heard
    assert doc["vehicles"][0]["autopilot"] == "px4"
    lines = (out / "flight.csv").read_text().splitlines()
    assert lines[0] == "agent,t,x_ref,y_ref,z_ref,yaw_ref,pitch_ref,x,y,z,yaw,pitch"
    assert [ln.split(",")[1] for ln in lines[1:6]] == ["0.0000", "0.2500", "0.5000", "1.0000",
                                                     "1.5000"]
    assert lines[1].endswith(",")  # the gimbal pitch unknown: empty, as fly writes it
    assert find_folders(out) == (sibling_names(out)[0], sibling_names(out)[1], out)
    inp = load_inputs(out)
    assert sorted(inp.flight) == ["uav1", "uav2"] and inp.traj is not None
    assert np.allclose(inp.traj.agents["uav2"]["pos"][0], start["uav2"])
    assert np.allclose(inp.flight["uav1"]["pos"][-1], p1 + [0.01, 0, 0])
