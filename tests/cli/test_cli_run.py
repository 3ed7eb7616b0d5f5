"""`covplan run MISSION --sim`: the README's first command, end to end."""

from __future__ import annotations

import yaml
from cp_helpers import ROOT
from typer.testing import CliRunner

from covplan.cli import app
from covplan.io.landmarks import read_landmarks


def test_run_paper_sim_end_to_end(tmp_path):
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["run", str(ROOT / "missions/paper_sim.yaml"), "-o", str(out),
                                 "--sim"])
    assert r.exit_code == 0, r.output
    assert len(read_landmarks(out / "landmarks.ply")) > 500
    plan = yaml.safe_load((out / "plan" / "plan.yaml").read_text())
    assert plan["converged"] and plan["voronoi"]["passed"]
    assert (out / "traj" / "trajectories.csv").exists()
    flight = yaml.safe_load((out / "flight" / "flight.yaml").read_text())
    assert flight["outcome"] == "completed"
    assert [v["name"] for v in flight["vehicles"]] == ["uav1", "uav2", "uav3", "uav4"]
    for v in flight["vehicles"]:
        assert v["status"] == "completed" and v["final_error"] < 0.1, v
