"""Every bundled example through `covplan extract`, pinned by golden files.

Regenerate with ``pytest --update-golden`` and review the diff.
"""

from __future__ import annotations

import numpy as np
import pytest
from cp_helpers import ROOT, golden_table
from typer.testing import CliRunner

from covplan.cli import app
from covplan.io.landmarks import read_landmarks

EXAMPLES = {
    "cylinder.ply": ["--voxel", "0.03"],
    "sim_cylinder.ply": ["--voxel", "0.1"],
    "l_building.ply": ["--voxel", "1.0"],
    "u_building.obj": ["--voxel", "1.0"],
    "tower.stl": ["--voxel", "1.0"],
    "u_scan.ply": ["--voxel", "0.6", "--k", "12"],
}


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_example_golden(tmp_path, update_golden, name):
    out = tmp_path / "lm.ply"
    r = CliRunner().invoke(app, ["extract", str(ROOT / "examples" / name), "-o", str(out),
                                 *EXAMPLES[name]])
    assert r.exit_code == 0, r.output
    lm = read_landmarks(out)
    rows = np.column_stack([lm.positions, lm.normals])
    golden_table(f"extract/{name}.csv", ["x", "y", "z", "nx", "ny", "nz"], rows,
                 update_golden, atol=2e-4)
