"""`covplan extract` through typer's CliRunner: success, the summary, every bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cp_helpers import ROOT
from cp_helpers import make_examples as mx
from typer.testing import CliRunner

from covplan.cli import app
from covplan.io.landmarks import read_landmarks

runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, list(args))


def test_extract_writes_landmarks_and_summary(tmp_path):
    out = tmp_path / "lm.ply"
    r = run("extract", str(ROOT / "examples/u_scan.ply"), "-o", str(out), "--voxel", "0.5")
    assert r.exit_code == 0, r.output
    assert "landmarks" in r.output and "ambiguous normals" in r.output
    lm = read_landmarks(out)
    assert len(lm) > 1000
    text = out.read_bytes()[:400].decode("ascii", "replace")
    assert "comment source u_scan.ply" in text and "voxel 0.5" in text
    assert "format binary_little_endian" in text
    # the open3d reader agrees on the count and the normals
    from covplan.io import _o3d

    pc = _o3d.o3d().io.read_point_cloud(str(out))
    assert len(pc.points) == len(lm) and pc.has_normals()
    np.testing.assert_allclose(np.asarray(pc.normals), lm.normals, atol=1e-6)


def test_extract_ascii_and_mission_settings(tmp_path):
    out = tmp_path / "lm.ply"
    r = run("extract", "--mission", str(ROOT / "missions/frost_lab.yaml"), "-o", str(out), "--ascii")
    assert r.exit_code == 0, r.output
    assert out.read_bytes().startswith(b"ply\nformat ascii 1.0")
    z = read_landmarks(out).positions[:, 2]
    assert z.min() >= 0.5 and z.max() <= 1.1  # the mission's crop
    r = run("extract", "--mission", str(ROOT / "missions/frost_lab.yaml"), "-o", str(out),
            "--z-min", "0.8")
    assert r.exit_code == 0, r.output
    assert read_landmarks(out).positions[:, 2].min() >= 0.8


def _write(tmp: Path, name: str, data: bytes | str) -> Path:
    p = tmp / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


def _cloud(tmp: Path, name: str, pts: np.ndarray) -> Path:
    p = tmp / name
    mx.write_ply_cloud(p, pts, "test")
    return p


def _truncated(tmp: Path) -> Path:
    src = ROOT / "examples/u_scan.ply"
    return _write(tmp, "trunc.ply", src.read_bytes()[:50_000])


BAD = [
    ("missing file", lambda t: t / "nope.ply", [], "no such file"),
    ("unknown format", lambda t: _write(t, "a.dat", "hello"), [], "unknown format"),
    ("corrupt header", lambda t: _write(t, "c.ply", "ply\nformat binary_little_endian 1.0\n"
                                        "element vertex x\nend_header\n"), [], "corrupt PLY header"),
    ("not a ply", lambda t: _write(t, "n.ply", "solid x\n"), [], "not a PLY file"),
    ("truncated ply", _truncated, [], "truncated PLY"),
    ("empty cloud", lambda t: _cloud(t, "e.ply", np.zeros((0, 3))), [], "empty cloud"),
    ("nan coordinates", lambda t: _cloud(t, "nan.ply", np.array([[0, 0, 0], [np.nan, 1, 1],
                                                                 [1, 2, 3.0]])), [], "NaN or infinite"),
    ("coincident", lambda t: _cloud(t, "co.ply", np.ones((50, 3))), [], "coincide"),
    ("collinear", lambda t: _cloud(t, "li.ply", np.outer(np.linspace(0, 1, 50), [1, 2, 3])), [],
     "collinear"),
    ("fewer than k", lambda t: _cloud(t, "few.ply", np.random.default_rng(0).random((6, 3))),
     ["--voxel", "0.01", "--k", "10"], "fewer than k=10"),
    ("voxel <= 0", lambda t: ROOT / "examples/u_scan.ply", ["--voxel", "0"], "voxel"),
    ("crop leaves nothing", lambda t: ROOT / "examples/cylinder.ply", ["--z-min", "50"],
     "crop leaves no landmarks"),
    ("truncated laz", lambda t: _write(t, "cut.laz", (ROOT / "examples/pier_scan.laz")
                                       .read_bytes()[:60_000]), [], "corrupt or unreadable LAS"),
    ("garbage las", lambda t: _write(t, "g.las", b"LASF" + bytes(range(256)) * 8), [],
     "corrupt LAS file"),
    ("not an e57", lambda t: _write(t, "x.e57", "hello"), [], "not an E57 file"),
]


@pytest.mark.parametrize("name,make,extra,message", BAD, ids=[b[0] for b in BAD])
def test_bad_input(tmp_path, name, make, extra, message):
    src = make(tmp_path)
    out = tmp_path / "out" / "lm.ply"
    out.parent.mkdir()
    r = run("extract", str(src), "-o", str(out), *extra)
    assert r.exit_code == 2, r.output
    assert message in r.output
    assert "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1, r.output
    assert not out.exists() and list(out.parent.iterdir()) == []


@pytest.mark.parametrize("target,message", [
    ("missing/lm.ply", "does not exist"),
    ("/proc/lm.ply", "not writable"),
])
def test_bad_output(tmp_path, target, message):
    out = Path(target) if target.startswith("/") else tmp_path / target
    r = run("extract", str(ROOT / "examples/cylinder.ply"), "-o", str(out))
    assert r.exit_code == 2 and message in r.output, r.output
    assert not out.exists()


def test_help_has_example():
    for args in (["-h"], ["extract", "-h"], ["extract", "--help"]):
        r = run(*args)
        assert r.exit_code == 0
    assert "Example" in run("extract", "-h").output


def test_survey_scan_with_mission_keys_and_stats(tmp_path):
    """The pier's LAZ scan (UTM 32N) with the building class, the auto offset and --stats."""
    mission = tmp_path / "m.yaml"
    mission.write_text(f"structure: {{path: {ROOT / 'examples/pier_scan.laz'}, voxel: 0.4, "
                       "classes: [6]}\nagents: [{name: a, position: [0, -10, 4]}]\n")
    out = tmp_path / "lm.ply"
    r = run("extract", "--mission", str(mission), "-o", str(out), "--stats")
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    assert "[500200.000, 5400100.000, 0.000] m subtracted" in text and "EPSG:25832" in text
    assert "points of other classes left out" in text
    for row in ("landmark statistics", "median spacing", "settled by ray escape",
                "settled by neighbours", "edge refits", "dropped: ground face",
                "dropped: other classes"):
        assert row in text, row
    head = out.read_bytes()[:600].decode("ascii", "replace")
    assert "comment offset 500200 5400100 0" in head and "comment crs EPSG:25832" in head
    p = read_landmarks(out).positions
    assert 94 < p[:, 0].min() < 100 and 90 < p[:, 1].min() < 100  # local metres, not UTM


def test_mesh_summary_says_how_many_ground_landmarks_went(tmp_path):
    r = run("extract", str(ROOT / "examples/tower.stl"), "-o", str(tmp_path / "lm.ply"),
            "--voxel", "1.0", "--stats")
    assert r.exit_code == 0, r.output
    assert "16 landmarks dropped" in " ".join(r.output.split())


def test_geo_from_structure_in_a_plan(tmp_path):
    """A mission anchored by its structure: plan resolves the anchor from the scan's CRS;
    a structure without a CRS is one line naming what is missing."""
    base = ("planner: {duration: 0.2, dt: 0.1}\ngeo: from-structure\n"
            "agents: [{name: a, position: [95, 90, 4]}]\n")
    good = tmp_path / "good.yaml"
    good.write_text(f"structure: {{path: {ROOT / 'examples/pier_scan.laz'}, voxel: 0.8, "
                    f"classes: [6]}}\n{base}")
    r = run("plan", str(good), "-o", str(tmp_path / "p1"))
    assert r.exit_code == 0, r.output
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"structure: {{path: {ROOT / 'examples/tower.stl'}, voxel: 2.0}}\n{base}")
    r = run("plan", str(bad), "-o", str(tmp_path / "p2"))
    assert r.exit_code == 2, r.output
    assert "from-structure" in r.output and "records none" in r.output
    assert len(r.output.strip().splitlines()) == 1, r.output
