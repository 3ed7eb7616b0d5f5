"""Build the bundled example structures (deterministic; numpy only).

    python examples/make_examples.py            # writes into examples/

- cylinder.ply      the paper's experiment cylinder (Sec. VIII): r 0.165 m, h 1 m, on a
                    0.15 m stand (so the 0.5-1.1 m band of the paper lies on it); PLY mesh.
- sim_cylinder.ply  the simulation's cylinder (Sec. VII): r 0.5 m, h 2 m; PLY mesh.
- l_building.ply    an L-shaped building, 20 x 16 m, 9 m tall (an inner corner); PLY mesh.
- u_building.obj    a U-shaped building round a courtyard, 24 x 18 m, 10 m tall; OBJ mesh.
- tower.stl         a tapering square tower, 6 m base, 30 m tall; binary STL (triangle soup).
- u_scan.ply        a noisy scan of the U building (no normals, no floor, 2 cm noise).
All meshes are watertight and wound outwards (counter-clockwise seen from outside).
"""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def _area2(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _cross2(u: np.ndarray, v: np.ndarray) -> float:
    return float(u[0] * v[1] - u[1] * v[0])


def ear_clip(poly: np.ndarray) -> list[tuple[int, int, int]]:
    """Triangulate a simple counter-clockwise polygon (K, 2); returns index triples (CCW)."""
    idx = list(range(len(poly)))
    tris: list[tuple[int, int, int]] = []

    def inside(p, a, b, c):
        d1 = _cross2(b - a, p - a)
        d2 = _cross2(c - b, p - b)
        d3 = _cross2(a - c, p - c)
        return d1 >= -1e-12 and d2 >= -1e-12 and d3 >= -1e-12

    guard = 0
    while len(idx) > 3 and guard < 10000:
        guard += 1
        for k in range(len(idx)):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            a, b, c = poly[i0], poly[i1], poly[i2]
            if _cross2(b - a, c - b) <= 1e-12:
                continue  # reflex or flat
            if any(inside(poly[j], a, b, c) for j in idx if j not in (i0, i1, i2)):
                continue
            tris.append((i0, i1, i2))
            idx.pop(k)
            break
    tris.append((idx[0], idx[1], idx[2]))
    return tris


def loft(rings: list[tuple[np.ndarray, float]]) -> tuple[np.ndarray, np.ndarray]:
    """A watertight solid through horizontal rings [(polygon (K, 2) CCW, z), ...]."""
    k = len(rings[0][0])
    verts = np.vstack([np.column_stack([poly, np.full(k, z)]) for poly, z in rings])
    faces = []
    for r in range(len(rings) - 1):
        lo, hi = r * k, (r + 1) * k
        for i in range(k):
            j = (i + 1) % k
            faces.append((lo + i, lo + j, hi + j))
            faces.append((lo + i, hi + j, hi + i))
    cap = ear_clip(rings[0][0])
    faces += [(c, b, a) for a, b, c in cap]  # bottom faces down
    top = (len(rings) - 1) * k
    faces += [(top + a, top + b, top + c) for a, b, c in cap]
    return verts, np.array(faces, dtype=np.int64)


def prism(poly: np.ndarray, z0: float, z1: float, levels: int = 1):
    if _area2(poly) < 0:
        poly = poly[::-1]
    zs = np.linspace(z0, z1, levels + 1)
    return loft([(poly, float(z)) for z in zs])


def circle(r: float, n: int = 64) -> np.ndarray:
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([r * np.cos(th), r * np.sin(th)])


def l_shape() -> np.ndarray:
    return np.array([[0, 0], [20, 0], [20, 7], [9, 7], [9, 16], [0, 16]], float) - [10, 8]


def u_shape() -> np.ndarray:
    return np.array([[0, 0], [24, 0], [24, 18], [18, 18], [18, 8], [6, 8], [6, 18], [0, 18]],
                    float) - [12, 9]


def tower():
    rings = []
    for z, half in ((0.0, 3.0), (12.0, 2.4), (12.0, 2.0), (30.0, 1.5)):
        sq = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
        rings.append((sq, z))
    return loft(rings)


def write_ply_mesh(path: Path, v: np.ndarray, f: np.ndarray) -> None:
    head = (f"ply\nformat binary_little_endian 1.0\ncomment covplan example {path.stem}\n"
            f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
            f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    body = v.astype("<f4").tobytes()
    rec = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", 3)])
    rec["n"] = 3
    rec["i"] = f
    path.write_bytes(head.encode() + body + rec.tobytes())


def write_obj(path: Path, v: np.ndarray, f: np.ndarray) -> None:
    lines = [f"# covplan example {path.stem}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def write_stl(path: Path, v: np.ndarray, f: np.ndarray) -> None:
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    out = bytearray(b"covplan example tower".ljust(80, b" "))
    out += struct.pack("<I", len(f))
    for k in range(len(f)):
        out += struct.pack("<12fH", *n[k], *tri[k].ravel(), 0)
    path.write_bytes(bytes(out))


def write_ply_cloud(path: Path, pts: np.ndarray, comment: str) -> None:
    head = (f"ply\nformat binary_little_endian 1.0\ncomment {comment}\n"
            f"element vertex {len(pts)}\nproperty float x\nproperty float y\nproperty float z\n"
            "end_header\n")
    path.write_bytes(head.encode() + pts.astype("<f4").tobytes())


def scan(v: np.ndarray, f: np.ndarray, n: int, noise: float, seed: int) -> np.ndarray:
    """Noisy samples of a mesh surface without its floor (what an aerial scan sees)."""
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(nrm, axis=1)
    floor = (nrm[:, 2] / np.maximum(2 * area, 1e-12) < -0.99) & (tri[:, :, 2].max(axis=1) < 1e-6)
    area[floor] = 0
    rng = np.random.default_rng(seed)
    face = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    t = tri[face]
    pts = (t[:, 0] * (1 - r1)[:, None] + t[:, 1] * (r1 * (1 - r2))[:, None]
           + t[:, 2] * (r1 * r2)[:, None])
    return pts + rng.normal(0, noise, size=pts.shape)


def build(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_ply_mesh(out / "cylinder.ply", *prism(circle(0.165), 0.15, 1.15, levels=4))
    write_ply_mesh(out / "sim_cylinder.ply", *prism(circle(0.5), 0.0, 2.0, levels=4))
    write_ply_mesh(out / "l_building.ply", *prism(l_shape(), 0.0, 9.0))
    uv, uf = prism(u_shape(), 0.0, 10.0)
    write_obj(out / "u_building.obj", uv, uf)
    write_stl(out / "tower.stl", *tower())
    write_ply_cloud(out / "u_scan.ply", scan(uv, uf, 120_000, 0.02, seed=7),
                    "covplan example: noisy scan of u_building.obj, 2 cm noise, no floor")


if __name__ == "__main__":
    build(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)
