"""covplan sweep's command line: bad values are one line naming the option, before any
cluster starts and before anything is written."""

from __future__ import annotations

import pytest
import yaml
from cp_helpers import ROOT
from typer.testing import CliRunner

from covplan.cli import app
from covplan.cli.sweep import parse_counts

runner = CliRunner()


def test_fleet_sizes_parse():
    assert parse_counts("2:5") == (2, 3, 4, 5)
    assert parse_counts("4:16:4") == (4, 8, 12, 16)
    assert parse_counts("8,4,8") == (4, 8)


MISSION = {
    "structure": {"path": str(ROOT / "examples" / "sim_cylinder.ply"), "voxel": 0.25},
    "footprint": {"D": 2.5}, "collision": {"rho": 0.5},
    "agents": {"count": 3},
    "planner": {"duration": 5.0, "dt": 0.02},
}


@pytest.mark.parametrize("args, events, message", [
    (["--agents", "5:2"], False, "--agents: expected a range like 2:12"),
    (["--agents", "0,3"], False, "--agents: expected fleet sizes >= 1"),
    (["--standoff", "3,far"], False, "--standoff: expected numbers separated by commas"),
    (["--standoff", "0"], False, "--standoff: expected stand-offs > 0 m"),
    (["--D", "0"], False, "--standoff: expected stand-offs > 0 m"),  # the old spelling
    (["--target-seen", "1.5"], False, "--target-seen: expected a share in (0, 1]"),
    ([], True, "events: a sweep sizes a fixed team"),
])
def test_bad_values_are_one_line_and_write_nothing(tmp_path, args, events, message):
    raw = dict(MISSION)
    if events:
        raw["events"] = [{"t": 1.0, "leave": "uav2"}]
    f = tmp_path / "m.yaml"
    f.write_text(yaml.safe_dump(raw))
    out = tmp_path / "sweep"
    r = runner.invoke(app, ["sweep", str(f), "-o", str(out), *args])
    assert r.exit_code == 2, r.output
    assert message in r.output, r.output
    assert "Traceback" not in r.output
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["m.yaml"]


def test_sweep_keeps_the_output_folder_rule(tmp_path):
    """A folder of someone else's files is refused without --force, and an output inside an
    input always; both before any cluster starts."""
    m = tmp_path / "m.yaml"
    m.write_text(yaml.safe_dump(MISSION))
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    r = runner.invoke(app, ["sweep", str(m), "-o", str(foreign), "--agents", "2"])
    assert r.exit_code == 2 and "--force" in r.output, r.output
    assert (foreign / "notes.txt").read_text() == "keep me"
    lm = tmp_path / "lm"
    lm.mkdir()
    r = runner.invoke(app, ["sweep", str(m), "-o", str(lm / "s"), "--landmarks", str(lm),
                            "--force"])
    assert r.exit_code == 2 and "input" in r.output, r.output
