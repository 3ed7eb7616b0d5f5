"""Verdicts that act and bounds that hold: an uncertified plan warns (or, --strict, stops a
run before smoothing); smooth's rate and sync are bounded; one line each (CliRunner)."""

from __future__ import annotations

import re

import pytest
import yaml
from cp_helpers import ROOT
from typer.testing import CliRunner

from covplan.cli import app

runner = CliRunner()
PROGRESS = re.compile(r".* \[\d+ s\]$")
GEO = {"lat": 47.397742, "lon": 8.545594, "alt": 488.0, "heading": 90.0}


def _mission(folder, duration: float = 0.3, **smooth) -> str:
    """Two agents round the paper's cylinder, planned for ``duration`` s: not converged."""
    doc = {
        "name": "verdicts",
        "structure": {"path": str(ROOT / "examples" / "sim_cylinder.ply"), "voxel": 0.2, "k": 10},
        "collision": {"rho": 0.5, "structure": False},
        "agents": [{"name": "uav1", "position": [-1.5, -1.5, 0.5], "direction": [1, 0, 0]},
                   {"name": "uav2", "position": [-1.5, 1.5, 1.0], "direction": [1, 0, 0]}],
        "planner": {"duration": duration, "dt": 0.02,
                    "bounds": {"min": [-10, -10, 0.5], "max": [10, 10, 10]}},
        "smooth": {"rate": 20, **smooth},
        "geo": GEO,
        "fly": {"hold": 0.5},
    }
    p = folder / "m.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return str(p)


def _lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip() and not PROGRESS.fullmatch(ln)]


def _error_line(r, code: int = 2) -> str:
    assert r.exit_code == code, r.output
    assert "Traceback" not in r.output
    lines = _lines(r.stderr)
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    return lines[0]


@pytest.fixture(scope="module")
def unconverged(tmp_path_factory):
    d = tmp_path_factory.mktemp("unconverged")
    m = _mission(d)
    r = runner.invoke(app, ["plan", m, "-o", str(d / "plan")])
    assert r.exit_code == 0, r.output
    assert yaml.safe_load((d / "plan" / "plan.yaml").read_text())["converged"] is False
    return d, m


def test_run_strict_stops_an_uncertified_plan_before_smoothing(unconverged, tmp_path):
    _, m = unconverged
    out = tmp_path / "out"
    r = runner.invoke(app, ["run", m, "-o", str(out), "--strict"])
    line = _error_line(r, 3)
    assert "not certified" in line and "--strict" in line and "before smoothing" in line
    assert "max vis gap" in line or "gradient" in line  # names the failed check
    assert not out.exists()
    failed = tmp_path / "out.failed-1"
    assert (failed / "plan" / "plan.yaml").is_file() and not (failed / "traj").exists()


def test_smooth_and_export_warn_on_an_uncertified_plan_and_record_it(unconverged, tmp_path):
    d, m = unconverged
    r = runner.invoke(app, ["smooth", str(d / "plan"), "-o", str(tmp_path / "traj"), "-m", m])
    assert r.exit_code == 0, r.output
    warn = [ln for ln in _lines(r.stderr) if ln.startswith("warning:")]
    assert len(warn) == 1 and "not certified" in warn[0], r.stderr
    doc = yaml.safe_load((tmp_path / "traj" / "smooth.yaml").read_text())
    cert = doc["plan_certificate"]
    assert cert["passed"] is False and cert["failed"]
    assert any(f in warn[0] for f in cert["failed"])
    r = runner.invoke(app, ["export", str(tmp_path / "traj"), "-m", m, "-o",
                            str(tmp_path / "export")])
    assert r.exit_code == 0, r.output
    warn = [ln for ln in _lines(r.stderr) if "not certified" in ln]
    assert len(warn) == 1 and warn[0].startswith("warning:"), r.stderr
    man = yaml.safe_load((tmp_path / "export" / "export.yaml").read_text())
    assert man["plan_certificate"] == cert


def test_a_certified_plan_smooths_without_a_warning(tmp_path):
    m = str(ROOT / "missions" / "paper_sim.yaml")
    r = runner.invoke(app, ["plan", m, "-o", str(tmp_path / "plan")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["smooth", str(tmp_path / "plan"), "-o", str(tmp_path / "traj"),
                            "-m", m])
    assert r.exit_code == 0, r.output
    assert "not certified" not in r.output
    doc = yaml.safe_load((tmp_path / "traj" / "smooth.yaml").read_text())
    assert doc["plan_certificate"] == {"passed": True, "failed": []}
    assert doc["sync"] == {"setting": "auto", "agents": []}  # never needed


@pytest.mark.parametrize("rate", ["0.001", "9.99", "1000.5", "1e9"])
def test_smooth_rate_is_bounded(tmp_path, rate):
    r = runner.invoke(app, ["smooth", str(tmp_path), "-o", str(tmp_path / "t"), "--rate", rate])
    line = _error_line(r)
    assert "--rate" in line and "10 to 1000 Hz" in line and not (tmp_path / "t").exists()


@pytest.mark.parametrize("key,value,needle", [
    ("rate", 0.001, "smooth.rate: expected a number >= 10"),
    ("rate", 5000, "smooth.rate: expected a number <= 1000"),
    ("sync", "sometimes", "smooth.sync: expected one of auto, always, never"),
])
def test_mission_smooth_keys_are_bounded(tmp_path, key, value, needle):
    m = _mission(tmp_path, **{key: value})
    r = runner.invoke(app, ["smooth", str(tmp_path), "-o", str(tmp_path / "t"), "-m", m])
    line = _error_line(r)
    assert needle in line and "m.yaml" in line, line


def test_smooth_sync_option_is_checked(tmp_path):
    r = runner.invoke(app, ["smooth", str(tmp_path), "-o", str(tmp_path / "t"), "--sync", "x"])
    assert "--sync: expected one of auto, always, never" in _error_line(r)
