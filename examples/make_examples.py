"""Build the bundled example structures (deterministic; numpy, and laspy for the LAZ scans).

    python examples/make_examples.py            # writes into examples/

- cylinder.ply      the paper's experiment cylinder (Sec. VIII): r 0.165 m, h 1 m, on a
                    0.15 m stand (so the 0.5-1.1 m band of the paper lies on it); PLY mesh.
- sim_cylinder.ply  the simulation's cylinder (Sec. VII): r 0.5 m, h 2 m; PLY mesh.
- l_building.ply    an L-shaped building, 20 x 16 m, 9 m tall (an inner corner); PLY mesh.
- u_building.obj    a U-shaped building round a courtyard, 24 x 18 m, 10 m tall; OBJ mesh.
- tower.stl         a tapering square tower, 6 m base, 30 m tall; binary STL (triangle soup).
- u_scan.ply        a noisy scan of the U building (no normals, no floor, 2 cm noise).
Four non-convex structures as a survey delivers them, each a PLY mesh NAME.ply and a noisy
scan NAME_scan.laz (LAS 1.4, point format 6, 1 mm scale, 5 mm noise, about 80 points per
m^2, no floor, class 6 = building):
- l_block           the L building's footprint, 9 m tall (an inner corner).
- courtyard         24 x 24 m round a 10 x 10 m courtyard, 10 m tall.
- turbine           a tapering tower, 4 m -> 2 m over 24 m, with a 3 x 7 x 3 m nacelle.
- pier              a bridge pier: a 2.5 x 4 m column, 8 m, under a 3 x 12 x 1.6 m
                    hammerhead. Its scan is geo-referenced: ETRS89 / UTM zone 32N (EPSG:25832),
                    the pier's foot at easting 500300 m, northing 5400200 m, with a ground
                    ring round it (class 2) for structure.classes: [6] to leave out.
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


def ring_prism(outer: np.ndarray, inner: np.ndarray, z0: float, z1: float):
    """A watertight block round a courtyard: ``outer`` and ``inner`` CCW polygons (K, 2) with
    corresponding vertices (vertex i of one faces vertex i of the other), z0..z1 m."""
    k = len(outer)
    verts = np.vstack([np.column_stack([outer, np.full(k, z0)]),
                       np.column_stack([outer, np.full(k, z1)]),
                       np.column_stack([inner, np.full(k, z0)]),
                       np.column_stack([inner, np.full(k, z1)])])
    ob, ot, ib, it = 0, k, 2 * k, 3 * k
    faces = []
    for i in range(k):
        j = (i + 1) % k
        faces += [(ob + i, ob + j, ot + j), (ob + i, ot + j, ot + i)]  # outer walls, out
        faces += [(ib + j, ib + i, it + i), (ib + j, it + i, it + j)]  # courtyard walls, in
        faces += [(ot + i, ot + j, it + j), (ot + i, it + j, it + i)]  # roof, up
        faces += [(ob + j, ob + i, ib + i), (ob + j, ib + i, ib + j)]  # floor, down
    return verts, np.array(faces, dtype=np.int64)


def capped_loft(rings: list[tuple[np.ndarray, float]], cap: np.ndarray, cap_height: float):
    """A watertight solid: a loft through ``rings`` (quadrilaterals, CCW, z rising) carrying a
    box whose footprint ``cap`` (a CCW quadrilateral, vertex i beside the top ring's vertex i)
    overhangs the top ring; the overhang's underside faces down. (A wind-turbine-like tower
    with its nacelle, a bridge pier with its hammerhead.)"""
    k = len(rings[0][0])
    lv = np.vstack([np.column_stack([poly, np.full(k, z)]) for poly, z in rings])
    faces = []
    for r in range(len(rings) - 1):
        lo, hi = r * k, (r + 1) * k
        for i in range(k):
            j = (i + 1) % k
            faces += [(lo + i, lo + j, hi + j), (lo + i, hi + j, hi + i)]
    faces += [(c, b, a) for a, b, c in ear_clip(rings[0][0])]  # the ground face
    top, ztop = (len(rings) - 1) * k, rings[-1][1]
    cb = len(lv)
    ct = cb + k
    verts = np.vstack([lv, np.column_stack([cap, np.full(k, ztop)]),
                       np.column_stack([cap, np.full(k, ztop + cap_height)])])
    for i in range(k):
        j = (i + 1) % k
        faces += [(cb + j, cb + i, top + i), (cb + j, top + i, top + j)]  # overhang, down
        faces += [(cb + i, cb + j, ct + j), (cb + i, ct + j, ct + i)]  # cap walls
    faces += [(ct + a, ct + b, ct + c) for a, b, c in ear_clip(cap)]  # cap top
    return verts, np.array(faces, dtype=np.int64)


def _rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def courtyard():
    """A courtyard building: 24 x 24 m, a 10 x 10 m courtyard, 10 m tall."""
    return ring_prism(_rect(-12, -12, 12, 12), _rect(-5, -5, 5, 5), 0.0, 10.0)


def turbine():
    """A tapering tower (4 m base, 2 m top, 24 m tall) with a 3 x 7 x 3 m nacelle on top."""
    return capped_loft([(_rect(-2, -2, 2, 2), 0.0), (_rect(-1, -1, 1, 1), 24.0)],
                       _rect(-1.5, -2.5, 1.5, 4.5), 3.0)


def pier():
    """A bridge pier: a 2.5 x 4 m column, 8 m tall, under a 3 x 12 x 1.6 m hammerhead."""
    return capped_loft([(_rect(-1.25, -2, 1.25, 2), 0.0), (_rect(-1.25, -2, 1.25, 2), 8.0)],
                       _rect(-1.5, -6, 1.5, 6), 1.6)


def l_block():
    return prism(l_shape(), 0.0, 9.0)


# name -> mesh builder of the four survey examples (mesh + noisy LAZ scan of each)
SURVEY = {"l_block": l_block, "courtyard": courtyard, "turbine": turbine, "pier": pier}
SURVEY_NOISE = 0.005  # m
SURVEY_DENSITY = 80.0  # points per square metre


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


def surface_area(v: np.ndarray, f: np.ndarray, floor: bool = True) -> float:
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(nrm, axis=1)
    if not floor:
        area[_floor_faces(tri, nrm, area)] = 0
    return float(area.sum())


def _floor_faces(tri: np.ndarray, nrm: np.ndarray, area: np.ndarray) -> np.ndarray:
    return (nrm[:, 2] / np.maximum(2 * area, 1e-12) < -0.99) & (tri[:, :, 2].max(axis=1) < 1e-6)


def scan(v: np.ndarray, f: np.ndarray, n: int, noise: float, seed: int) -> np.ndarray:
    """Noisy samples of a mesh surface without its floor (what an aerial scan sees)."""
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(nrm, axis=1)
    area[_floor_faces(tri, nrm, area)] = 0
    rng = np.random.default_rng(seed)
    face = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    t = tri[face]
    pts = (t[:, 0] * (1 - r1)[:, None] + t[:, 1] * (r1 * (1 - r2))[:, None]
           + t[:, 2] * (r1 * r2)[:, None])
    return pts + rng.normal(0, noise, size=pts.shape)


PIER_UTM = (500300.0, 5400200.0, 0.0)  # m, where the pier scan's local origin is (EPSG:25832)
PIER_CRS = "EPSG:25832"


def write_las(path: Path, pts: np.ndarray, classes: np.ndarray, crs: str | None = None,
              scale: float = 0.001) -> None:
    """A LAS 1.4 (LAZ when the name ends in .laz) cloud, point format 6, ``scale`` m steps;
    the header carries nothing time-dependent (fixed creation date), so output is
    reproducible."""
    import datetime

    import laspy

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([scale, scale, scale])
    header.offsets = np.floor(pts.min(axis=0))
    header.generating_software = "covplan make_examples"
    header.system_identifier = "covplan"
    header.creation_date = datetime.date(2026, 1, 1)
    if crs is not None:
        import pyproj

        header.add_crs(pyproj.CRS.from_user_input(crs))
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    las.classification = classes.astype(np.uint8)
    las.write(str(path))


def survey_scan(name: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The noisy scan of survey structure ``name``: points (N, 3) m local, classes (N,)."""
    v, f = SURVEY[name]()
    n = int(round(surface_area(v, f, floor=False) * SURVEY_DENSITY))
    pts = scan(v, f, n, SURVEY_NOISE, seed)
    cls = np.full(len(pts), 6)
    if name == "pier":  # the terrain round the pier's foot, 1.5 m wide
        rng = np.random.default_rng(seed + 1)
        lo, hi = v[:, :2].min(axis=0) - 1.5, v[:, :2].max(axis=0) + 1.5
        g = rng.uniform(lo, hi, size=(int((hi - lo).prod() * SURVEY_DENSITY), 2))
        col_lo, col_hi = np.array([-1.25, -2.0]), np.array([1.25, 2.0])
        g = g[~((g > col_lo) & (g < col_hi)).all(axis=1)]  # not under the column
        ground = np.column_stack([g, rng.normal(-0.02, SURVEY_NOISE, len(g))])
        pts = np.vstack([pts, ground])
        cls = np.concatenate([cls, np.full(len(ground), 2)])
    return pts, cls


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
    for seed, (name, mesh) in enumerate(SURVEY.items(), start=21):
        write_ply_mesh(out / f"{name}.ply", *mesh())
        pts, cls = survey_scan(name, seed)
        if name == "pier":
            write_las(out / f"{name}_scan.laz", pts + np.array(PIER_UTM), cls, PIER_CRS)
        else:
            write_las(out / f"{name}_scan.laz", pts, cls)


if __name__ == "__main__":
    build(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)
