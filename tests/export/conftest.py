"""The session fixture of the export tests: geo-anchored copies of the bundled missions,
planned and smoothed once."""

from __future__ import annotations

import pytest
from export_helpers import geo_copy
from typer.testing import CliRunner

from covplan.cli import app

runner = CliRunner()


@pytest.fixture(scope="session", params=["paper_sim", "frost_lab"])
def smoothed(request, tmp_path_factory):
    """(name, folder, geo mission, trajectory folder) of a bundled mission."""
    d = tmp_path_factory.mktemp(f"{request.param}_export")
    mission = geo_copy(request.param, d)
    r = runner.invoke(app, ["plan", str(mission), "-o", str(d / "plan")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["smooth", str(d / "plan"), "-o", str(d / "traj"), "-m", str(mission)])
    assert r.exit_code == 0, r.output
    return request.param, d, mission, d / "traj"
