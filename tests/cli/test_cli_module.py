"""`python -m covplan` and `python -m covplan.cli` are the `covplan` command."""

import subprocess
import sys

import pytest


@pytest.mark.parametrize("module", ["covplan", "covplan.cli"])
def test_python_dash_m_runs_the_command(module: str) -> None:
    r = subprocess.run([sys.executable, "-m", module, "schema", "--help"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "Usage: covplan schema" in r.stdout
