"""Shared test helpers: ground truth for orientation tests, small structure builders."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from covplan.io import _o3d

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("make_examples", ROOT / "examples" / "make_examples.py")
assert _spec is not None and _spec.loader is not None
make_examples = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_examples)


def true_normals(verts: np.ndarray, tris: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Outward normal of the face closest to each point (meshes are wound outwards)."""
    o = _o3d.o3d()
    scene = o.t.geometry.RaycastingScene()
    scene.add_triangles(o.core.Tensor(verts.astype(np.float32)),
                        o.core.Tensor(tris.astype(np.uint32)))
    ans = scene.compute_closest_points(o.core.Tensor(pts.astype(np.float32)))
    return ans["primitive_normals"].numpy().astype(np.float64)


def crease_distance(verts: np.ndarray, tris: np.ndarray, pts: np.ndarray,
                    angle_deg: float = 30.0) -> np.ndarray:
    """Distance from each point to the nearest sharp edge of the mesh."""
    from scipy.spatial import cKDTree

    fn = np.cross(verts[tris[:, 1]] - verts[tris[:, 0]], verts[tris[:, 2]] - verts[tris[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    edges: dict[tuple[int, int], list[int]] = {}
    for f, t in enumerate(tris):
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            edges.setdefault((min(a, b), max(a, b)), []).append(f)
    samples = []
    cos = np.cos(np.radians(angle_deg))
    for (a, b), faces in edges.items():
        if len(faces) == 2 and fn[faces[0]] @ fn[faces[1]] > cos:
            continue
        s = np.linspace(0, 1, max(2, int(np.linalg.norm(verts[b] - verts[a]) / 0.02)))
        samples.append(verts[a] + s[:, None] * (verts[b] - verts[a]))
    d, _ = cKDTree(np.vstack(samples)).query(pts)
    return d


def angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


GOLDEN = ROOT / "tests" / "golden"


def golden_table(name: str, header: list[str], rows: np.ndarray, update: bool,
                 atol: float, decimals: int = 5) -> None:
    """Compare a numeric table against tests/golden/<name> (CSV, rounded); rewrite it only
    when ``update`` (pytest --update-golden)."""
    path = GOLDEN / name
    text = ",".join(header) + "\n" + "".join(
        ",".join(f"{v:.{decimals}f}" for v in row) + "\n" for row in np.round(rows, decimals))
    if update:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        return
    assert path.exists(), f"{path} missing: run pytest --update-golden and review the diff"
    lines = path.read_text().splitlines()
    assert lines[0].split(",") == header, f"{name}: columns changed"
    want = np.loadtxt(lines[1:], delimiter=",", ndmin=2) if len(lines) > 1 else np.zeros((0, len(header)))
    assert want.shape == rows.shape, f"{name}: shape {rows.shape} != golden {want.shape}"
    np.testing.assert_allclose(rows, want, atol=atol, err_msg=name)


def golden_text(name: str, text: str, update: bool) -> str:
    """Golden file of text; returns the golden content (for tolerant comparisons)."""
    path = GOLDEN / name
    if update:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    assert path.exists(), f"{path} missing: run pytest --update-golden and review the diff"
    return path.read_text()


def sigint_default() -> None:
    """preexec_fn for a child that a test interrupts: restore SIGINT's default action.

    A shell without job control starts background jobs with SIGINT ignored, and Python then
    installs no KeyboardInterrupt handler; a test run started that way (nohup, `&` in a
    script) would otherwise see its SIGINT tests fail for a reason that is not covplan's."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def write_las(path: Path, pts: np.ndarray, crs: object = None, scale: float = 0.01) -> None:
    """A LAS 1.4 file (point format 6, class 6 "building") of pts (N, 3), on a fixed creation
    date so that it is byte-identical on a rerun; crs anything pyproj takes, or None."""
    import datetime

    import laspy
    import pyproj

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([scale] * 3)
    header.offsets = np.floor(pts.min(axis=0))
    header.creation_date = datetime.date(2026, 1, 1)
    if crs is not None:
        header.add_crs(pyproj.CRS.from_user_input(crs))
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    las.classification = np.full(len(pts), 6, dtype=np.uint8)
    las.write(str(path))


def help_examples() -> dict[str, list[str]]:
    """Each command's ``Example:`` line from its help, as the words after ``covplan NAME``."""
    import shlex

    import typer

    from covplan.cli import app

    found = {}
    for name, command in typer.main.get_command(app).commands.items():
        for line in (command.help or "").splitlines():
            if line.strip().startswith("Example:"):
                words = shlex.split(line.split("Example:", 1)[1].split(">")[0])
                assert words[:2] == ["covplan", name], line
                found[name] = words[2:]
    return found
