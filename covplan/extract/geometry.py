"""Pure geometry for landmark extraction: numpy arrays in, numpy arrays out.

- :func:`voxel_centroids`: the voxel-grid filter of Section VI (centroid per voxel).
- :func:`pca_normals`: eq. (13)-(14), the eigenvector of the smallest eigenvalue of the
  covariance of the k nearest neighbours.
- :func:`orient_outward`: gives PCA's sign-less normals their outward sign, on non-convex
  structures too (courtyards, inner corners) and on noisy scans. See its docstring.

All arrays are float64, metres, ENU world frame unless stated otherwise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from covplan.plan._numba import njit, prange

Progress = Callable[[str], None]


def voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """(N,) int64 key of the voxel each point falls in; keys sort like (ix, iy, iz)."""
    idx = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    dims = idx.max(axis=0) + 1
    return (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]


def voxel_centroids(points: np.ndarray, voxel: float,
                    values: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Voxel-grid filter: the centroid of the points in each occupied voxel.

    points: (N, 3) m. voxel: edge, m. values: optional (N, C) averaged the same way.
    Returns centroids (V, 3), ordered by voxel index (deterministic), and the mean values
    (V, C) or None.
    """
    keys = voxel_keys(points, voxel)
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    out = np.empty((len(counts), 3))
    for c in range(3):
        out[:, c] = np.bincount(inverse, weights=points[:, c], minlength=len(counts)) / counts
    mean_vals = None
    if values is not None:
        mean_vals = np.empty((len(counts), values.shape[1]))
        for c in range(values.shape[1]):
            mean_vals[:, c] = np.bincount(inverse, weights=values[:, c],
                                          minlength=len(counts)) / counts
    return out, mean_vals


@njit(parallel=True, cache=True)
def _pca_kernel(points, idx):  # pragma: no cover - compiled
    n, k = idx.shape
    normals = np.empty((n, 3))
    variation = np.empty(n)
    for i in prange(n):
        mx = 0.0
        my = 0.0
        mz = 0.0
        for j in range(k):
            q = idx[i, j]
            mx += points[q, 0]
            my += points[q, 1]
            mz += points[q, 2]
        mx /= k
        my /= k
        mz /= k
        a00 = a01 = a02 = a11 = a12 = a22 = 0.0
        for j in range(k):
            q = idx[i, j]
            dx = points[q, 0] - mx
            dy = points[q, 1] - my
            dz = points[q, 2] - mz
            a00 += dx * dx
            a01 += dx * dy
            a02 += dx * dz
            a11 += dy * dy
            a12 += dy * dz
            a22 += dz * dz
        # Eigenvalues of the symmetric 3x3 (trigonometric method), smallest first.
        tr = a00 + a11 + a22
        q3 = tr / 3.0
        p1 = a01 * a01 + a02 * a02 + a12 * a12
        b00, b11, b22 = a00 - q3, a11 - q3, a22 - q3
        p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
        if p2 <= 1e-300:
            normals[i, 0], normals[i, 1], normals[i, 2] = 0.0, 0.0, 1.0
            variation[i] = 1.0 / 3.0
            continue
        pp = np.sqrt(p2 / 6.0)
        det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
               + a02 * (a01 * a12 - b11 * a02))
        r = det / (2.0 * pp * pp * pp)
        r = min(1.0, max(-1.0, r))
        phi = np.arccos(r) / 3.0
        lam = q3 + 2.0 * pp * np.cos(phi + 2.0 * np.pi / 3.0)  # the smallest
        # Eigenvector: the longest cross product of two rows of (A - lam I).
        r0x, r0y, r0z = a00 - lam, a01, a02
        r1x, r1y, r1z = a01, a11 - lam, a12
        r2x, r2y, r2z = a02, a12, a22 - lam
        c0x, c0y, c0z = r0y * r1z - r0z * r1y, r0z * r1x - r0x * r1z, r0x * r1y - r0y * r1x
        c1x, c1y, c1z = r0y * r2z - r0z * r2y, r0z * r2x - r0x * r2z, r0x * r2y - r0y * r2x
        c2x, c2y, c2z = r1y * r2z - r1z * r2y, r1z * r2x - r1x * r2z, r1x * r2y - r1y * r2x
        d0 = c0x * c0x + c0y * c0y + c0z * c0z
        d1 = c1x * c1x + c1y * c1y + c1z * c1z
        d2 = c2x * c2x + c2y * c2y + c2z * c2z
        if d0 >= d1 and d0 >= d2:
            vx, vy, vz, dd = c0x, c0y, c0z, d0
        elif d1 >= d2:
            vx, vy, vz, dd = c1x, c1y, c1z, d1
        else:
            vx, vy, vz, dd = c2x, c2y, c2z, d2
        if dd <= 1e-300:  # two smallest eigenvalues equal: no preferred normal
            normals[i, 0], normals[i, 1], normals[i, 2] = 0.0, 0.0, 1.0
        else:
            inv = 1.0 / np.sqrt(dd)
            normals[i, 0], normals[i, 1], normals[i, 2] = vx * inv, vy * inv, vz * inv
        variation[i] = max(lam, 0.0) / tr
    return normals, variation


def pca_normals(points: np.ndarray, k: int, tree: cKDTree | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals by PCA over each point's k nearest neighbours (itself included), eq. (13).

    Returns normals (N, 3) with an arbitrary sign (the eigenvector of the smallest eigenvalue
    of the neighbourhood covariance, eq. 14), and the surface variation
    lambda_min / (lambda_1 + lambda_2 + lambda_3), (N,), which is 0 on a perfect plane.
    """
    tree = tree or cKDTree(points)
    _, idx = tree.query(points, k=k, workers=-1)
    return _pca_kernel(np.ascontiguousarray(points, dtype=np.float64), idx.astype(np.int64))


@dataclass(frozen=True)
class OrientationStats:
    """How the signs were decided. ``ambiguous`` = normals the exterior test could not
    settle; of those, ``by_rays`` were settled by ray escape and ``by_neighbours`` by
    agreement with their neighbours (``undecided`` had neither and kept a default sign)."""

    total: int
    ambiguous: int
    by_rays: int
    by_neighbours: int
    undecided: int
    cell: float


@dataclass(frozen=True)
class OccupancyGrid:
    """A dilated occupancy grid of the structure and the exterior region.

    occupied, outside: (nx, ny, nz) bool. origin: (3,) m, corner of cell (0, 0, 0).
    cell: m. The grid is padded on the sides and the top, not below: the ground closes
    structures that a scan leaves open at the bottom.
    """

    origin: np.ndarray
    cell: float
    occupied: np.ndarray
    outside: np.ndarray


def build_grid(points: np.ndarray, cell: float, pad: int = 3) -> OccupancyGrid:
    lo = points.min(axis=0) - cell * np.array([pad, pad, 0.5])
    hi = points.max(axis=0) + cell * pad
    dims = np.maximum(np.ceil((hi - lo) / cell).astype(np.int64) + 1, 1)
    idx = np.floor((points - lo) / cell).astype(np.int64)
    occ = np.zeros(tuple(dims), dtype=bool)
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    occ = ndimage.binary_dilation(occ, structure=ndimage.generate_binary_structure(3, 3))
    labels, _ = ndimage.label(~occ)  # 6-connected empty regions
    border = np.concatenate([
        labels[0].ravel(), labels[-1].ravel(), labels[:, 0].ravel(), labels[:, -1].ravel(),
        labels[:, :, -1].ravel(),  # the top; not the bottom (ground)
    ])
    ext = np.unique(border[border > 0])
    outside = np.isin(labels, ext)
    return OccupancyGrid(lo, cell, occ, outside)


OCCUPIED, EXTERIOR, ENCLOSED = 0, 1, 2


def _grid_state(grid: OccupancyGrid, pts: np.ndarray) -> np.ndarray:
    """(N,) OCCUPIED, EXTERIOR or ENCLOSED (free space not connected to the exterior) for
    each probe point; off the grid is exterior."""
    idx = np.floor((pts - grid.origin) / grid.cell).astype(np.int64)
    dims = np.array(grid.outside.shape)
    on = ((idx >= 0) & (idx < dims)).all(axis=1)
    out = np.full(len(pts), EXTERIOR, dtype=np.int64)
    ii = idx[on]
    occ = grid.occupied[ii[:, 0], ii[:, 1], ii[:, 2]]
    ext = grid.outside[ii[:, 0], ii[:, 1], ii[:, 2]]
    out[on] = np.where(occ, OCCUPIED, np.where(ext, EXTERIOR, ENCLOSED))
    return out


def exterior_score(grid: OccupancyGrid, points: np.ndarray, normals: np.ndarray,
                   steps: tuple[float, ...] = (2.0, 3.0, 4.0, 6.0)) -> np.ndarray:
    """(N,) int evidence that +normal points outwards: at each probe distance, +1 when the
    +n probe is exterior and the -n probe enclosed, -1 for the reverse, 0 otherwise (an
    occupied probe, or free space on both sides, tells nothing)."""
    score = np.zeros(len(points), dtype=np.int64)
    for s in steps:
        off = normals * (s * grid.cell)
        plus, minus = _grid_state(grid, points + off), _grid_state(grid, points - off)
        score += ((plus == EXTERIOR) & (minus == ENCLOSED)).astype(np.int64)
        score -= ((plus == ENCLOSED) & (minus == EXTERIOR)).astype(np.int64)
    return score


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (deterministic)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    th = np.pi * (1 + 5**0.5) * i
    return np.column_stack([r * np.cos(th), r * np.sin(th), z])


@njit(parallel=True, cache=True)
def _ray_escape(points, normals, dirs, occupied, origin, cell, max_steps):  # pragma: no cover
    n = points.shape[0]
    nx, ny, nz = occupied.shape
    out = np.zeros(n)
    h = 0.5 * cell  # march in half cells
    for i in prange(n):
        esc_pos = 0.0
        cnt_pos = 0.0
        esc_neg = 0.0
        cnt_neg = 0.0
        for d in range(dirs.shape[0]):
            c = (dirs[d, 0] * normals[i, 0] + dirs[d, 1] * normals[i, 1]
                 + dirs[d, 2] * normals[i, 2])
            if abs(c) < 0.25:
                continue
            escaped = 1.0
            in_shell = True  # the ray starts in the point's own occupied shell
            for s in range(1, max_steps):
                x = (points[i, 0] + dirs[d, 0] * s * h - origin[0]) / cell
                y = (points[i, 1] + dirs[d, 1] * s * h - origin[1]) / cell
                z = (points[i, 2] + dirs[d, 2] * s * h - origin[2]) / cell
                if z < 0:
                    escaped = 0.0  # into the ground
                    break
                if x < 0 or y < 0 or x >= nx or y >= ny or z >= nz:
                    break
                occ = occupied[int(x), int(y), int(z)]
                if in_shell:
                    if not occ:
                        in_shell = False
                    elif s * h > 3.0 * cell:
                        escaped = 0.0  # never left the shell: buried in structure
                        break
                elif occ:
                    escaped = 0.0
                    break
            if c > 0:
                esc_pos += escaped
                cnt_pos += 1.0
            else:
                esc_neg += escaped
                cnt_neg += 1.0
        out[i] = esc_pos / max(cnt_pos, 1.0) - esc_neg / max(cnt_neg, 1.0)
    return out


def ray_escape_score(grid: OccupancyGrid, points: np.ndarray, normals: np.ndarray,
                     n_dirs: int = 64) -> np.ndarray:
    """(N,) in [-1, 1]: share of rays that escape the structure on the +normal side minus
    the share on the -normal side (rays marched through the occupancy grid)."""
    if len(points) == 0:
        return np.zeros(0)
    max_steps = 2 * int(np.ceil(np.linalg.norm(grid.occupied.shape))) + 4
    return _ray_escape(np.ascontiguousarray(points), np.ascontiguousarray(normals),
                       fibonacci_sphere(n_dirs), grid.occupied, grid.origin, grid.cell, max_steps)


def propagate_signs(points: np.ndarray, normals: np.ndarray, decided: np.ndarray,
                    k: int = 12, max_iter: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Flip undecided normals to agree with their decided neighbours, growing outwards.

    Returns the normals and the final decided mask.
    """
    normals = normals.copy()
    decided = decided.copy()
    if decided.all() or not decided.any():
        return normals, decided
    tree = cKDTree(points)
    todo = np.flatnonzero(~decided)
    _, nbrs = tree.query(points[todo], k=min(k + 1, len(points)), workers=-1)
    for _ in range(max_iter):
        if len(todo) == 0:
            break
        nd = decided[nbrs]
        agree = np.einsum("nkj,nj->nk", normals[nbrs], normals[todo]) * nd
        vote = agree.sum(axis=1)
        ready = nd.any(axis=1) & (np.abs(vote) > 1e-9)
        if not ready.any():
            break
        sel = todo[ready]
        flip = vote[ready] < 0
        normals[sel[flip]] *= -1
        decided[sel] = True
        todo, nbrs = todo[~ready], nbrs[~ready]
    return normals, decided


def orientation_cell(points: np.ndarray, voxel: float, max_cells: float = 3.2e7) -> float:
    """Cell of the orientation grid: twice the level of detail, coarser for huge extents."""
    ext = np.maximum(points.max(axis=0) - points.min(axis=0), voxel)
    return float(max(2.0 * voxel, (np.prod(ext + 12 * voxel) / max_cells) ** (1 / 3)))


def orient_outward(points: np.ndarray, normals: np.ndarray, grid: OccupancyGrid,
                   progress: Progress | None = None) -> tuple[np.ndarray, OrientationStats]:
    """Give each unsigned normal its outward sign.

    1. Exterior test: the free space connected to the grid's sides and top is the exterior
       (flood fill over a dilated occupancy grid, so small holes in a scan do not leak).
       A normal points outwards if probes along +n land in the exterior and along -n do not.
       This holds on non-convex shapes: a courtyard is exterior, a closed interior is not.
    2. Ray escape, for normals the exterior test cannot settle (a scan open at the top, a
       thin wall): the side from which more rays escape the structure is outside.
    3. Neighbour agreement for what is still open (rays tie: a flat sheet seen from both sides).
    """
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    score = exterior_score(grid, points, normals)
    flip = score < 0
    normals[flip] *= -1
    decided = score != 0
    amb = np.flatnonzero(~decided)
    by_rays = 0
    if len(amb):
        if progress:
            progress(f"ray escape for {len(amb)} ambiguous normals")
        rs = ray_escape_score(grid, points[amb], normals[amb])
        settled = np.abs(rs) >= 0.1
        normals[amb[settled & (rs < 0)]] *= -1
        decided[amb[settled]] = True
        by_rays = int(settled.sum())
    before = int(decided.sum())
    normals, decided = propagate_signs(points, normals, decided)
    by_nb = int(decided.sum()) - before
    undecided = int((~decided).sum())
    return normals, OrientationStats(len(points), len(amb), by_rays, by_nb, undecided, grid.cell)


def crop_mask(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) bool: points inside the closed box [lo, hi] (use +-inf for open sides)."""
    return ((points >= lo) & (points <= hi)).all(axis=1)
