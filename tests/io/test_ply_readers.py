"""Landmark PLY files other tools open (issue 26): every header line under 1,000 characters
(RPly, inside Open3D, aborts the process on longer ones), the CRS as its authority code in the
header or, when it has none, its whole WKT in a sidecar beside the PLY; each kind of landmark
file covplan writes is read back by Open3D (in a subprocess: an abort kills only that), by
plyfile and by covplan's own reader."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import plyfile
import pyproj
import pytest
from cp_helpers import make_examples as mx
from cp_helpers import write_las
from pyproj.crs import CompoundCRS
from typer.testing import CliRunner

from covplan.cli import app
from covplan.errors import InputError
from covplan.extract.extract import resolve_geo
from covplan.io.folders import write_folder
from covplan.io.landmarks import Landmarks, read_landmarks, sidecar_path, write_landmarks
from covplan.io.ply import HEADER_LINE_MAX
from covplan.io.survey import crs_text, georef_from_comments
from covplan.mission import parse_mission

runner = CliRunner()
#: a transverse Mercator of its own with NAVD88 heights: a CRS with no authority code, so only
#: its WKT (1,774 characters on one line) says what it is
CUSTOM = CompoundCRS("site grid + NAVD88 height", [pyproj.CRS.from_proj4(
    "+proj=tmerc +lat_0=0 +lon_0=9.25 +k=0.9996 +x_0=500000 +y_0=0 +ellps=GRS80 +units=m "
    "+no_defs"), pyproj.CRS("EPSG:5703")])
SITE = np.array([512345.0, 5412345.0, 231.0])  # m


def _las(path: Path, crs: pyproj.CRS | str | None) -> None:
    v, f = mx.prism(np.array([[0, 0], [6, 0], [6, 4], [0, 4]], float), 0.0, 3.0)
    pts = mx.scan(v, f, 6000, 0.003, 0) + SITE
    write_las(path, pts, crs, scale=0.001)


_O3D = """
import json, sys
from covplan.io import _o3d
pc = _o3d.o3d().io.read_point_cloud(sys.argv[1])
import numpy as np
print(json.dumps({"points": np.asarray(pc.points).tolist(), "normals": np.asarray(pc.normals).tolist()}))
"""


def _open3d_read(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", _O3D, str(path)], capture_output=True,
                          text=True, timeout=120)


def _check_readers(path: Path, want: Landmarks) -> Landmarks:
    """Open3D, plyfile and covplan read ``path`` as ``want`` (float32 on disk)."""
    head = path.read_bytes().split(b"end_header\n")[0].decode("ascii").splitlines()
    assert max(len(line) + 1 for line in head) <= HEADER_LINE_MAX
    r = _open3d_read(path)
    assert r.returncode == 0, r.stderr[-500:]
    o3 = json.loads(r.stdout.strip().splitlines()[-1])
    np.testing.assert_allclose(np.array(o3["points"]).reshape(-1, 3), want.positions, atol=1e-4)
    if len(want):
        np.testing.assert_allclose(np.array(o3["normals"]).reshape(-1, 3), want.normals,
                                   atol=1e-5)
    ply = plyfile.PlyData.read(str(path))
    vert = ply["vertex"]
    got = np.column_stack([vert[c] for c in ("x", "y", "z")]).astype(np.float64)
    np.testing.assert_allclose(got.reshape(-1, 3), want.positions, atol=1e-4)
    if len(want) == 0:
        return want
    back = read_landmarks(path)
    np.testing.assert_allclose(back.positions, want.positions, atol=1e-4)
    np.testing.assert_allclose(back.normals, want.normals, atol=1e-5)
    return back


@pytest.mark.parametrize("crs", [CUSTOM, "EPSG:25832", None], ids=["custom", "epsg", "none"])
@pytest.mark.parametrize("ascii", [False, True], ids=["binary", "ascii"])
def test_extract_landmark_files_open_in_open3d_plyfile_and_covplan(tmp_path, crs, ascii):
    src = tmp_path / "scan.las"
    _las(src, crs)
    out = tmp_path / "lm.ply"
    args = ["extract", str(src), "-o", str(out), "--voxel", "0.3", "--k", "10"]
    r = runner.invoke(app, args + (["--ascii"] if ascii else []))
    assert r.exit_code == 0, r.output
    written = read_landmarks(out)
    back = _check_readers(out, written)
    ref = georef_from_comments(back.comments)
    assert ref is not None
    side = sidecar_path(out)
    if crs is None:
        assert ref.crs is None and not side.exists()
    elif crs == "EPSG:25832":
        assert ref.crs == "EPSG:25832" and not side.exists()
        assert b"comment crs EPSG:25832\n" in out.read_bytes()
    else:
        # the WKT whole, in the sidecar, back as the CRS covplan read from the LAS
        assert side.exists() and b"comment crs_wkt lm.crs.wkt sha256:" in out.read_bytes()
        assert ref.crs == crs_text(CUSTOM) and len(ref.crs) > HEADER_LINE_MAX
        assert pyproj.CRS.from_user_input(ref.crs).equals(CUSTOM)


def _long_crs_landmarks(n: int = 50) -> Landmarks:
    rng = np.random.default_rng(1)
    pos = rng.uniform(-5, 5, (n, 3))
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    wkt = crs_text(CUSTOM)
    return Landmarks(pos, nrm, ("source Zürich_scan.las", "offset 512300 5412300 200",
                                f"crs {wkt}", "classes " + " ".join(map(str, range(256)))))


def test_every_landmark_file_kind_opens(tmp_path):
    """The other writers of landmark files: a plan (or run, or sweep) folder's landmarks.ply
    (write_folder), report's unseen.ply (some, or no landmarks at all), all with a CRS that
    has no code, a non-ASCII source name and a 1,000-character comment."""
    lm = _long_crs_landmarks()
    write_folder(tmp_path / "plan", {"plan.yaml": "x: 1\n", "landmarks.ply": lm})
    f = tmp_path / "plan" / "landmarks.ply"
    back = _check_readers(f, lm)
    assert (tmp_path / "plan" / "landmarks.crs.wkt").exists()
    assert georef_from_comments(back.comments).crs == crs_text(CUSTOM)
    assert "source Z\\u00fcrich_scan.las" in back.comments
    # report's unseen.ply: its own comment; some landmarks, and none
    for k, name in ((7, "unseen.ply"), (0, "none.ply")):
        sub = Landmarks(lm.positions[:k], lm.normals[:k])
        write_landmarks(tmp_path / name, sub, comments=["landmarks no agent sees"])
        _check_readers(tmp_path / name, sub)
    left = [p.name for p in tmp_path.rglob(".*") if p.name != ".covplan.yaml"]
    assert not left  # no temporaries


def test_sidecar_missing_or_replaced_is_named_when_the_crs_is_needed(tmp_path):
    lm = _long_crs_landmarks()
    f = tmp_path / "lm.ply"
    write_landmarks(f, lm)
    mission = parse_mission({"agents": [{"name": "a", "position": [20, 0, 2]}], "geo":
                             "from-structure", "landmarks": str(f)}, tmp_path / "m.yaml")
    geo = resolve_geo(mission, read_landmarks(f), str(f)).geo
    assert geo is not None and 40 < geo.lat < 60
    side = sidecar_path(f)
    side.write_text(side.read_text().replace("9.25", "9.5"))
    with pytest.raises(InputError, match=r"sidecar lm\.crs\.wkt .*does not match"):
        resolve_geo(mission, read_landmarks(f), str(f))
    side.unlink()
    with pytest.raises(InputError, match=r"sidecar lm\.crs\.wkt .*no such CRS sidecar"):
        resolve_geo(mission, read_landmarks(f), str(f))
    # the positions stay readable without it
    np.testing.assert_allclose(read_landmarks(f).positions, lm.positions, atol=1e-4)


def test_open3d_does_abort_on_a_long_header_line(tmp_path):
    """Why the limit: the PLY covplan wrote before (the WKT on one comment line) kills the
    reading process."""
    lm = _long_crs_landmarks(5)
    head = ("ply\nformat ascii 1.0\ncomment crs " + crs_text(CUSTOM) + " " + "x" * 1200 +
            "\nelement vertex 5\n" + "".join(f"property float {c}\n" for c in
                                             ("x", "y", "z", "nx", "ny", "nz")) + "end_header\n")
    body = "".join(" ".join(f"{v:.6f}" for v in row) + "\n"
                   for row in np.hstack([lm.positions, lm.normals]))
    p = tmp_path / "old.ply"
    p.write_text(head + body)
    r = _open3d_read(p)
    assert r.returncode != 0 and "Line too long" in r.stderr
