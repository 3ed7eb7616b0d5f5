"""``covplan extract``: a mesh or a point cloud -> landmarks with outward unit normals.

Inputs are told apart by content: LAS/LAZ ("LASF") and E57 ("ASTM-E57") survey clouds, PLY
meshes or clouds (faces present or not), and the formats open3d reads. Coordinates are float64
until the local origin (``ExtractOptions.offset``) is subtracted.

Clouds: voxel-grid centroids (Section VI), PCA normals over the k nearest neighbours
(eq. 13-14) refit where the neighbourhood straddles an edge
(:func:`covplan.extract.geometry.edge_aware_normals`), outward orientation
(:func:`covplan.extract.geometry.orient_outward`).
Meshes: landmarks are voxel centroids of a dense, deterministic sampling of the surface;
normals come from the faces, each face's sign checked by ray parity (so a mesh wound
inwards or a triangle soup still gives outward normals) when the mesh is watertight; an
open mesh, or a face parity cannot settle, goes to the cloud path's orientation.

Then the ground face goes (``drop_underside``): landmarks that face more than 60 deg below the
horizon within one voxel of the structure's lowest point; no drone sees them.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from covplan import __version__
from covplan.errors import InputError
from covplan.extract.geometry import (
    OrientationStats,
    build_grid,
    crop_mask,
    edge_aware_normals_with_pca,
    orient_outward,
    orientation_cell,
    voxel_centroids,
    voxel_keys,
)
from covplan.io import _o3d, survey
from covplan.io.files import LIMITS, check_input_file
from covplan.io.geo import Geo
from covplan.io.landmarks import Landmarks
from covplan.io.ply import check_integrity, read_header, read_vertices
from covplan.mission import ExtractOptions, Mission

MESH_EXT = {".obj", ".stl", ".off", ".gltf", ".glb"}
CLOUD_EXT = {".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts"}
FORMATS = "PLY, OBJ, STL, OFF, glTF/GLB meshes or PLY, LAS, LAZ, E57, PCD, XYZ, PTS clouds"
UNDERSIDE_SIN = float(np.sin(np.radians(60.0)))  # a normal this far below the horizon faces down
SAMPLES_PER_VOXEL_FACE = 6.0
MAX_SAMPLES = 4_000_000

Progress = Callable[[str], None]


@dataclass(frozen=True)
class RawStructure:
    """What was read: ``points`` (N, 3) float64 m in the file's frame (no offset yet) and, for a
    mesh, ``triangles`` (F, 3) indices; for a survey cloud its ``crs`` (WKT or ``AUTH:CODE``,
    None when unknown) and ``classes`` (N,) ASPRS class per point (LAS/LAZ only)."""

    kind: str  # "mesh" or "cloud"
    points: np.ndarray
    triangles: np.ndarray | None = None
    crs: str | None = None
    classes: np.ndarray | None = None
    units: survey.Units | None = None  # as read: what the file says; after local_structure:
    # the units the points were converted from (they are metres then)


@dataclass(frozen=True)
class ExtractResult:
    landmarks: Landmarks
    kind: str
    input_count: int  # points of a cloud, triangles of a mesh
    orientation: OrientationStats
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    seconds: dict[str, float]
    warnings: list[str] = field(default_factory=list)
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) m subtracted
    crs: str | None = None
    dropped_class: int = 0  # input points left out by ``classes``
    dropped_underside: int = 0  # landmarks of the ground face (``drop_underside``)
    edge_refits: int = 0  # cloud landmarks whose normal the edge-aware refit set
    units: survey.Units = field(default_factory=survey.Units)  # converted from, to metres


def read_structure(path: Path) -> RawStructure:
    """Read a mesh or a cloud; tell them apart by content (faces present), not extension."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    check_input_file(path, "mesh or point cloud file", LIMITS.structure)
    ext = path.suffix.lower()
    try:
        with open(path, "rb") as fh:
            magic = fh.read(5)
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    kind = survey.sniff(path)
    if kind is not None:
        sc = survey.read_las(path) if kind == "las" else survey.read_e57(path)
        return RawStructure("cloud", sc.points, crs=sc.crs, classes=sc.classes, units=sc.units)
    if ext in (".las", ".laz", ".e57"):
        raise InputError(f"{path}: not {'an' if ext == '.e57' else 'a'} {ext[1:].upper()} file (no "
                         f"{'ASTM-E57' if ext == '.e57' else 'LASF'} signature)")
    if ext == ".ply" or magic.startswith(b"ply"):
        header = read_header(path)
        check_integrity(path, header)
        face = header.element("face")
        if face is not None and face.count > 0:
            v, t = _o3d.read_mesh(str(path))
            if len(t) == 0 or len(v) == 0:
                raise InputError(f"{path}: corrupt PLY mesh (no triangles could be read)")
            return RawStructure("mesh", v, t)
        cols, _ = read_vertices(path, header)
        if not {"x", "y", "z"} <= set(cols):
            raise InputError(f"{path}: PLY vertices have no x y z properties")
        return RawStructure("cloud", np.column_stack([cols["x"], cols["y"], cols["z"]]))
    if ext in MESH_EXT:
        v, t = _o3d.read_mesh(str(path))
        if len(v) == 0 and ext == ".obj":
            v, t = _read_obj_vertices(path), np.zeros((0, 3), dtype=np.int64)
        if len(v) == 0:
            raise InputError(f"{path}: unreadable or empty {ext[1:].upper()} file")
        if len(t) == 0:
            return RawStructure("cloud", v)
        return RawStructure("mesh", v, t)
    if ext in CLOUD_EXT:
        pts = _o3d.read_cloud(str(path))
        if len(pts) == 0 and ext in (".xyz", ".pts"):
            pts = _read_text_cloud(path)
        if len(pts) == 0:
            raise InputError(f"{path}: empty or unreadable point cloud")
        return RawStructure("cloud", pts)
    raise InputError(f"{path}: unknown format '{ext or magic!r}'; expected {FORMATS}")


def _read_obj_vertices(path: Path) -> np.ndarray:
    """The ``v`` lines of an OBJ without faces (a point cloud saved as OBJ)."""
    rows = []
    with open(path, errors="replace") as fh:
        for line in fh:
            if line.startswith("v "):
                try:
                    rows.append([float(x) for x in line.split()[1:4]])
                except ValueError:
                    raise InputError(f"{path}: corrupt OBJ vertex line {line.strip()!r}") from None
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def _read_text_cloud(path: Path) -> np.ndarray:
    try:
        return np.loadtxt(path, ndmin=2, usecols=(0, 1, 2), comments="#")
    except (ValueError, IndexError):
        return np.zeros((0, 3))


def _validate_points(path: Path, pts: np.ndarray, what: str) -> None:
    if len(pts) == 0:
        raise InputError(f"{path}: empty {what} (no points)")
    if not np.isfinite(pts).all():
        bad = int(np.argmax(~np.isfinite(pts).all(axis=1)))
        raise InputError(f"{path}: {what} has NaN or infinite coordinates (point {bad})")
    centred = pts - pts.mean(axis=0)
    sv = np.linalg.svd(centred[:: max(1, len(pts) // 200_000)], compute_uv=False)
    if sv[0] < 1e-9:
        raise InputError(f"{path}: all {len(pts)} points coincide; no surface normal exists")
    if len(sv) < 2 or sv[1] < 1e-6 * sv[0]:  # float32 files carry ~1e-7 noise
        raise InputError(f"{path}: all points are collinear; no surface normal exists")


def extract(path: Path, options: ExtractOptions, progress: Progress | None = None) -> ExtractResult:
    """Run the whole extraction of ``path`` with ``options``; raises InputError on bad input."""
    path = Path(path)
    if not options.voxel > 0:
        raise InputError(f"voxel: expected a size > 0 m, got {options.voxel}")
    if options.k < 3:
        raise InputError(f"k: expected at least 3 neighbours, got {options.k}")
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    if progress:
        progress(f"reading {path.name}")
    raw, offset, dropped_class = local_structure(path, options)
    seconds["read"] = time.perf_counter() - t0
    if raw.kind == "mesh":
        assert raw.triangles is not None
        lm_pos, lm_nrm, stats, sec = _extract_mesh(path, raw.points, raw.triangles, options,
                                                    progress)
        count = len(raw.triangles)
        refits = 0
    else:
        lm_pos, lm_nrm, stats, sec, refits = _extract_cloud(path, raw.points, options, progress)
        count = len(raw.points)
    seconds.update(sec)

    dropped_under = 0
    if options.drop_underside:
        under = underside_mask(lm_pos, lm_nrm, float(raw.points[:, 2].min()), options.voxel)
        if under.all():
            raise InputError(f"{path}: every landmark faces the ground; is the structure upside "
                             "down (z should point up)? (or set structure.drop_underside: false)")
        dropped_under = int(under.sum())
        lm_pos, lm_nrm = lm_pos[~under], lm_nrm[~under]

    crop = options.crop
    if not crop.is_empty():
        lo = np.array([-np.inf if v is None else v for v in (crop.x_min, crop.y_min, crop.z_min)])
        hi = np.array([np.inf if v is None else v for v in (crop.x_max, crop.y_max, crop.z_max)])
        keep = crop_mask(lm_pos, lo, hi)
        if not keep.any():
            raise InputError(f"{path}: the crop leaves no landmarks (box {lo.tolist()} to "
                             f"{hi.tolist()}, landmarks span {lm_pos.min(0).round(3).tolist()} to "
                             f"{lm_pos.max(0).round(3).tolist()})")
        lm_pos, lm_nrm = lm_pos[keep], lm_nrm[keep]
    if options.max_landmarks is not None and len(lm_pos) > options.max_landmarks:
        raise InputError(f"{path}: {len(lm_pos)} landmarks exceed max_landmarks="
                         f"{options.max_landmarks}; use a coarser voxel")

    warnings = []
    extent = raw.points.max(axis=0) - raw.points.min(axis=0)
    if extent.max() > 1000:
        warnings.append(f"the structure spans {extent.max():.0f} units: are the coordinates in "
                        "millimetres? covplan expects metres")
    if len(lm_pos) < 10:
        warnings.append(f"only {len(lm_pos)} landmarks: the voxel ({options.voxel} m) may be too "
                        "coarse for this structure")
    if len(lm_pos) > 1_000_000:
        warnings.append(f"{len(lm_pos)} landmarks: planning will be slow; consider a coarser voxel")
    if stats.undecided:
        warnings.append(f"{stats.undecided} normals could not be oriented by any test")

    comments = [
        f"source {path.name}",
        f"kind {raw.kind}",
        f"voxel {options.voxel:g}",
        f"k {options.k}",
        f"covplan {__version__}",
        *survey.georef_comments(offset, raw.crs, raw.units),
    ]
    if options.classes is not None:
        comments.append("classes " + " ".join(str(c) for c in options.classes))
    if dropped_under:
        comments.append(f"dropped_underside {dropped_under}")
    if not crop.is_empty():
        comments.append("crop " + " ".join(
            f"{k}={getattr(crop, k):g}" for k in ("x_min", "x_max", "y_min", "y_max", "z_min",
                                                   "z_max") if getattr(crop, k) is not None))
    lm = Landmarks(lm_pos, lm_nrm, tuple(comments))
    seconds["total"] = time.perf_counter() - t0
    return ExtractResult(lm, raw.kind, count, stats, raw.points.min(axis=0),
                         raw.points.max(axis=0), seconds, warnings, offset, raw.crs,
                         dropped_class, dropped_under, refits,
                         raw.units if raw.units is not None else survey.Units())


def landmark_spacing(positions: np.ndarray) -> float:
    """m: the median distance from a landmark (positions (M, 3) m) to its nearest neighbour."""
    if len(positions) < 2:
        return 0.0
    d, _ = cKDTree(positions).query(positions, k=2, workers=-1)
    return float(np.median(d[:, 1]))


def local_structure(path: Path, options: ExtractOptions
                    ) -> tuple[RawStructure, np.ndarray, int]:
    """Read ``path`` as extract sees it: in metres (see structure_units), only
    ``options.classes``, validated, and shifted by the local origin (``options.offset`` or
    auto), in float64. Returns the structure (its ``units`` the ones converted from), the
    (3,) m offset subtracted, and how many points the class filter left out."""
    raw = read_structure(path)
    units = structure_units(raw, options)
    if not units.is_metres():  # first of all, in float64
        raw = dataclasses.replace(raw, points=raw.points * units.factors)
    raw = dataclasses.replace(raw, units=units)
    raw, dropped_class = _keep_classes(path, raw, options.classes)
    _validate_points(path, raw.points, raw.kind)
    offset = (np.array(options.offset, dtype=np.float64) if options.offset is not None
              else survey.auto_offset(raw.points))
    if offset.any():  # in float64, before anything is cast to float32
        raw = dataclasses.replace(raw, points=raw.points - offset)
    return raw, offset, dropped_class


def structure_units(raw: RawStructure, options: ExtractOptions) -> survey.Units:
    """The units of a structure as read: ``structure.units`` when it names one (over what
    the file says), else the file's CRS (or GeoTIFF keys), else metres."""
    if options.units != "auto":
        return survey.units_named(options.units, "structure.units")
    return raw.units if raw.units is not None else survey.Units()


def _keep_classes(path: Path, raw: RawStructure, classes: tuple[int, ...] | None
                  ) -> tuple[RawStructure, int]:
    """Only the points of the given ASPRS classes; and how many were left out."""
    if classes is None:
        return raw, 0
    if raw.classes is None:
        raise InputError(f"{path}: structure.classes: this file has no per-point classification "
                         "(only LAS/LAZ files have one); remove the key")
    keep = np.isin(raw.classes, np.array(classes, dtype=np.int64))
    if not keep.any():
        found = np.unique(raw.classes)
        raise InputError(f"{path}: structure.classes: no point of class "
                         f"{', '.join(str(c) for c in classes)}; the file has classes "
                         f"{', '.join(str(int(c)) for c in found[:20])}")
    dropped = int((~keep).sum())
    return dataclasses.replace(raw, points=raw.points[keep], classes=raw.classes[keep]), dropped


def underside_mask(positions: np.ndarray, normals: np.ndarray, z_lowest: float,
                   voxel: float) -> np.ndarray:
    """(M,) bool: landmarks of the ground face. Their outward normal points more than 60 deg
    below the horizon and they lie within one ``voxel`` (m) of ``z_lowest``, the structure's
    lowest point (m). Undersides higher up (overhangs, a bridge deck) are kept."""
    return (normals[:, 2] < -UNDERSIDE_SIN) & (positions[:, 2] <= z_lowest + voxel)


def resolve_geo(mission: Mission, landmarks: Landmarks, where: str) -> Mission:
    """The mission with ``geo: from-structure`` resolved from the landmarks' recorded offset
    and CRS (``where`` names the landmark source in errors); other missions unchanged."""
    if not mission.geo_from_structure:
        return mission
    ref = survey.georef_from_comments(landmarks.comments)
    if ref is None:
        raise InputError(f"{where}: geo: from-structure: the landmark file records no offset; "
                         "extract it again with this covplan")
    geo: Geo = survey.geo_from_georef(ref, where)
    return dataclasses.replace(mission, geo=geo)


def _extract_cloud(path: Path, pts: np.ndarray, options: ExtractOptions,
                   progress: Progress | None):
    sec: dict[str, float] = {}
    t = time.perf_counter()
    if progress:
        progress(f"voxel grid ({options.voxel:g} m) over {len(pts)} points")
    centroids, _ = voxel_centroids(pts, options.voxel)
    sec["voxel"] = time.perf_counter() - t
    if len(centroids) < options.k:
        raise InputError(f"{path}: {len(centroids)} points after the voxel grid "
                         f"({options.voxel:g} m) are fewer than k={options.k}")
    t = time.perf_counter()
    if progress:
        progress(f"PCA normals over {options.k} neighbours of {len(centroids)} landmarks")
    normals, refit, pca = edge_aware_normals_with_pca(centroids, options.k)
    sec["normals"] = time.perf_counter() - t
    t = time.perf_counter()
    if progress:
        progress("orienting normals outwards")
    grid = build_grid(pts, orientation_cell(pts, options.voxel))
    normals, stats = orient_outward(centroids, normals, grid, progress, edge=refit, hint=pca)
    sec["orient"] = time.perf_counter() - t
    return centroids, normals, stats, sec, int(refit.sum())


def sample_mesh(vertices: np.ndarray, triangles: np.ndarray, n: int,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Stratified, area-weighted samples of a mesh surface: (n, 3) points and their face ids."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    cum = np.cumsum(area)
    rng = np.random.default_rng(seed)
    u = (np.arange(n) + rng.random(n)) / n * cum[-1]
    face = np.minimum(np.searchsorted(cum, u, side="right"), len(area) - 1)
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    w0, w1, w2 = 1 - r1, r1 * (1 - r2), r1 * r2
    pts = a[face] * w0[:, None] + b[face] * w1[:, None] + c[face] * w2[:, None]
    return pts, face


def is_watertight(vertices: np.ndarray, triangles: np.ndarray) -> bool:
    """Every edge shared by exactly two triangles, vertices merged by position (so an STL
    triangle soup of a closed solid counts as closed)."""
    scale = max(float(np.ptp(vertices, axis=0).max()), 1e-12)
    key = np.round(vertices / (1e-7 * scale)).astype(np.int64)
    _, vid = np.unique(key, axis=0, return_inverse=True)
    t = vid.ravel()[triangles]
    edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool((counts == 2).all())


def _extract_mesh(path: Path, verts: np.ndarray, tris: np.ndarray, options: ExtractOptions,
                  progress: Progress | None):
    sec: dict[str, float] = {}
    t = time.perf_counter()
    if tris.min() < 0 or tris.max() >= len(verts):
        raise InputError(f"{path}: corrupt mesh (triangle refers to a missing vertex)")
    a, b, c = (verts[tris[:, i]] for i in range(3))
    cross = np.cross(b - a, c - a)
    area2 = np.linalg.norm(cross, axis=1)
    good = area2 > 1e-12 * max(1.0, float(area2.max()))
    if not good.any():
        raise InputError(f"{path}: every triangle is degenerate (zero area)")
    tris, cross, area2 = tris[good], cross[good], area2[good]
    fn = cross / area2[:, None]
    centres = verts[tris].mean(axis=1)
    total_area = 0.5 * float(area2.sum())
    n = int(min(MAX_SAMPLES, max(20_000, SAMPLES_PER_VOXEL_FACE * total_area / options.voxel**2)))
    if progress:
        progress(f"sampling {n} points on {len(tris)} triangles")
    samples, face = sample_mesh(verts, tris, n)
    sec["sample"] = time.perf_counter() - t

    t = time.perf_counter()
    cell = orientation_cell(samples, options.voxel)
    if not is_watertight(verts, tris):
        # Ray parity presumes a closed surface: on an open mesh it answers, and wrongly. The
        # faces then only give sign-less normals, like PCA: voxel landmarks whose normals are
        # aligned within each voxel, oriented by the cloud path's tests.
        if progress:
            progress("open mesh: orienting landmarks by the exterior tests")
        keys = voxel_keys(samples, options.voxel)
        _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        sn = fn[face]
        ref = sn[first][inverse.ravel()]
        sn = sn * np.where(np.einsum("ij,ij->i", sn, ref) < 0, -1.0, 1.0)[:, None]
        centroids, mean_n = voxel_centroids(samples, options.voxel, sn)
        assert mean_n is not None
        mean_n /= np.maximum(np.linalg.norm(mean_n, axis=1), 1e-12)[:, None]
        normals, stats = orient_outward(centroids, mean_n, build_grid(samples, cell), progress)
        sec["orient"] = time.perf_counter() - t
        return centroids, normals, stats, sec
    if progress:
        progress("orienting face normals (ray parity)")
    diag = float(np.linalg.norm(verts.max(0) - verts.min(0)))
    eps = min(0.25 * options.voxel, 1e-2 * diag)
    occ = _o3d.mesh_occupancy(verts, tris, np.concatenate([centres + eps * fn, centres - eps * fn]))
    score = occ[len(tris):] - occ[: len(tris)]  # inside behind, outside in front: +1
    fn[score < 0] *= -1
    amb = np.flatnonzero(np.abs(score) < 0.5)
    by_rays = by_nb = undecided = 0
    if len(amb):
        # faces parity cannot settle: the cloud path's orientation, on their centres
        fn[amb], sub = orient_outward(centres[amb], fn[amb], build_grid(samples, cell), progress)
        by_rays, by_nb, undecided = sub.by_rays, sub.by_neighbours, sub.undecided
    stats = OrientationStats(len(tris), len(amb), by_rays, by_nb, undecided, cell)
    sec["orient"] = time.perf_counter() - t

    t = time.perf_counter()
    if progress:
        progress(f"voxel grid ({options.voxel:g} m) over {n} samples")
    centroids, mean_n = voxel_centroids(samples, options.voxel, fn[face])
    assert mean_n is not None
    norm = np.linalg.norm(mean_n, axis=1)
    thin = norm < 0.05  # both sides of a sheet thinner than a voxel: keep one face's normal
    if thin.any():
        keys = voxel_keys(samples, options.voxel)
        _, first = np.unique(keys, return_index=True)
        mean_n[thin] = fn[face[first[thin]]]
        norm[thin] = 1.0
    sec["voxel"] = time.perf_counter() - t
    return centroids, mean_n / norm[:, None], stats, sec

