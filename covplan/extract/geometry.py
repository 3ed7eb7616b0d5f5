"""Pure geometry for landmark extraction: numpy arrays in, numpy arrays out.

- :func:`voxel_centroids`: the voxel-grid filter of Section VI (centroid per voxel).
- :func:`pca_normals`: eq. (13)-(14), the eigenvector of the smallest eigenvalue of the
  covariance of the k nearest neighbours.
- :func:`edge_aware_normals`: PCA, refit where a neighbourhood straddles an edge so that a
  point next to an edge gets its own face's normal, not a blend of two faces.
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


@dataclass(frozen=True)
class EdgeRefit:
    """Settings of the edge-aware normal refit (:func:`edge_aware_normals`).

    variation: surface variation (dimensionless, lambda_min / trace) above which a
      neighbourhood may straddle an edge; a plane with survey-grade noise stays below it.
    noise_factor: the threshold is at least this x the cloud's median variation, so a cloud
      whose noise is comparable to its spacing (where no plane fit can tell an edge from
      noise) is left to PCA.
    tau: half-width of a plane's inlier band, x the mean distance to the nearest
      ``candidates`` neighbours (dimensionless).
    neighbours: neighbours the candidate planes are scored on (2k when that is more).
    candidates: candidate planes are spanned by triples of this many nearest neighbours.
    """

    variation: float = 0.01
    noise_factor: float = 3.0
    tau: float = 0.15
    neighbours: int = 24
    candidates: int = 10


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
        nx, ny, nz, lam = _smallest_eigvec(a00, a01, a02, a11, a12, a22)
        normals[i, 0], normals[i, 1], normals[i, 2] = nx, ny, nz
        tr = a00 + a11 + a22
        variation[i] = lam / tr if tr > 0.0 else 1.0 / 3.0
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


@njit(cache=True)
def _smallest_eigvec(a00, a01, a02, a11, a12, a22):  # pragma: no cover - compiled
    """Unit eigenvector of the smallest eigenvalue of a symmetric 3x3, and that eigenvalue
    (the trigonometric method, then the longest cross product of two rows of A - lam I).
    Where no direction is preferred (all three, or the two smallest, eigenvalues equal) the
    vector is +z."""
    tr = a00 + a11 + a22
    q3 = tr / 3.0
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    b00, b11, b22 = a00 - q3, a11 - q3, a22 - q3
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    if p2 <= 1e-300:  # isotropic (or empty): every eigenvalue is tr / 3
        return 0.0, 0.0, 1.0, max(q3, 0.0)
    pp = np.sqrt(p2 / 6.0)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
           + a02 * (a01 * a12 - b11 * a02))
    r = min(1.0, max(-1.0, det / (2.0 * pp * pp * pp)))
    lam = q3 + 2.0 * pp * np.cos(np.arccos(r) / 3.0 + 2.0 * np.pi / 3.0)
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
    if dd <= 1e-300:
        return 0.0, 0.0, 1.0, max(lam, 0.0)
    inv = 1.0 / np.sqrt(dd)
    return vx * inv, vy * inv, vz * inv, max(lam, 0.0)


@njit(cache=True)
def _best_plane(points, nb, use, m, tau2):  # pragma: no cover - compiled
    """The plane through three of the first ``m`` used neighbours ``nb[use]`` with the least
    truncated squared residual (MSAC) over all used ones, refined by PCA over its inliers.
    Returns (nx, ny, nz, cx, cy, cz, ok): unit normal, a point on it, found."""
    k = nb.shape[0]
    best = np.inf
    bx = by = bz = 0.0
    for a in range(m):
        if not use[a]:
            continue
        pa = nb[a]
        for b in range(a + 1, m):
            if not use[b]:
                continue
            ux, uy, uz = points[nb[b], 0] - points[pa, 0], points[nb[b], 1] - points[pa, 1], \
                points[nb[b], 2] - points[pa, 2]
            for c in range(b + 1, m):
                if not use[c]:
                    continue
                vx, vy, vz = points[nb[c], 0] - points[pa, 0], points[nb[c], 1] - points[pa, 1], \
                    points[nb[c], 2] - points[pa, 2]
                cx, cy, cz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
                cn2 = cx * cx + cy * cy + cz * cz
                lu = ux * ux + uy * uy + uz * uz
                lv = vx * vx + vy * vy + vz * vz
                if cn2 < 0.04 * lu * lv:  # sides closer than ~11 deg: no stable plane
                    continue
                inv = 1.0 / np.sqrt(cn2)
                cx, cy, cz = cx * inv, cy * inv, cz * inv
                cost = 0.0
                for j in range(k):
                    if not use[j]:
                        continue
                    q = nb[j]
                    r = ((points[q, 0] - points[pa, 0]) * cx + (points[q, 1] - points[pa, 1]) * cy
                         + (points[q, 2] - points[pa, 2]) * cz)
                    cost += min(r * r, tau2)
                    if cost >= best:
                        break
                if cost < best:
                    best = cost
                    bx, by, bz = cx, cy, cz
                    ox, oy, oz = points[pa, 0], points[pa, 1], points[pa, 2]
    if best == np.inf:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False
    mx = my = mz = 0.0
    cnt = 0
    for j in range(k):
        q = nb[j]
        r = (points[q, 0] - ox) * bx + (points[q, 1] - oy) * by + (points[q, 2] - oz) * bz
        if use[j] and r * r < tau2:
            mx += points[q, 0]
            my += points[q, 1]
            mz += points[q, 2]
            cnt += 1
    mx, my, mz = mx / cnt, my / cnt, mz / cnt
    if cnt < 4:
        return bx, by, bz, mx, my, mz, True
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    for j in range(k):
        q = nb[j]
        r = (points[q, 0] - ox) * bx + (points[q, 1] - oy) * by + (points[q, 2] - oz) * bz
        if use[j] and r * r < tau2:
            dx, dy, dz = points[q, 0] - mx, points[q, 1] - my, points[q, 2] - mz
            a00 += dx * dx
            a01 += dx * dy
            a02 += dx * dz
            a11 += dy * dy
            a12 += dy * dz
            a22 += dz * dz
    ex, ey, ez, _ = _smallest_eigvec(a00, a01, a02, a11, a12, a22)
    if abs(ex * bx + ey * by + ez * bz) > 0.9:  # the refit stays on the chosen face
        bx, by, bz = ex, ey, ez
    return bx, by, bz, mx, my, mz, True


@njit(parallel=True, cache=True)
def _edge_kernel(points, which, idx, normals, tau_frac, m):  # pragma: no cover - compiled
    n, k = idx.shape
    out = normals.copy()
    refit = np.zeros(n, dtype=np.bool_)
    for i in prange(n):
        nb = idx[i]
        w = which[i]
        px, py, pz = points[w, 0], points[w, 1], points[w, 2]
        scale = 0.0
        for j in range(1, m):
            q = nb[j]
            scale += np.sqrt((points[q, 0] - px) ** 2 + (points[q, 1] - py) ** 2
                             + (points[q, 2] - pz) ** 2)
        tau2 = (tau_frac * scale / (m - 1)) ** 2
        use = np.ones(k, dtype=np.bool_)
        # The face that explains most of the neighbourhood ...
        ax, ay, az, acx, acy, acz, ok = _best_plane(points, nb, use, m, tau2)
        if not ok:
            continue
        rest = 0
        for j in range(k):
            q = nb[j]
            r = (points[q, 0] - acx) * ax + (points[q, 1] - acy) * ay + (points[q, 2] - acz) * az
            use[j] = r * r >= tau2
            rest += use[j]
        bx, by, bz = ax, ay, az
        if rest >= 3:
            # ... and the one that explains most of the rest: the other side of the edge. The
            # landmark belongs to the face it lies nearer to.
            cx, cy, cz, ccx, ccy, ccz, ok2 = _best_plane(points, nb, use, k, tau2)
            if ok2:
                da = abs((px - acx) * ax + (py - acy) * ay + (pz - acz) * az)
                db = abs((px - ccx) * cx + (py - ccy) * cy + (pz - ccz) * cz)
                if db < da:
                    bx, by, bz = cx, cy, cz
        if bx * normals[i, 0] + by * normals[i, 1] + bz * normals[i, 2] < 0:
            bx, by, bz = -bx, -by, -bz
        out[i, 0], out[i, 1], out[i, 2] = bx, by, bz
        refit[i] = True
    return out, refit


def edge_aware_normals(points: np.ndarray, k: int, params: EdgeRefit | None = None,
                       tree: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (N, 3), sign arbitrary, from the part of each neighbourhood that lies on
    one plane with the point, and (N,) bool: which were refit.

    PCA over k neighbours (eq. 13-14) blends two faces where the neighbourhood straddles an
    edge. Where PCA's surface variation exceeds ``max_variation`` (a plane with noise stays
    below it), the neighbourhood is split into faces instead: the plane through three
    neighbours that leaves the least truncated squared residual over a wider neighbourhood
    (MSAC; every triple tried, so deterministic without a seed) is one face, refined by PCA
    over its inliers; the best plane of what it leaves out is the other side of the edge;
    the point takes the normal of the face it lies nearer to. Scoring on more neighbours
    than k keeps a chamfer plane (two rows of points, one from each face) from winning over
    a face.
    """
    normals, refit, _ = edge_aware_normals_with_pca(points, k, params, tree)
    return normals, refit


def edge_aware_normals_with_pca(points: np.ndarray, k: int, params: EdgeRefit | None = None,
                                tree: cKDTree | None = None
                                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`edge_aware_normals` and the plain PCA normals (N, 3) it started from (the
    orientation uses both: see :func:`orient_outward`'s ``edge``)."""
    prm = params or EdgeRefit()
    tree = tree or cKDTree(points)
    _, idx = tree.query(points, k=k, workers=-1)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    idx = idx.astype(np.int64)
    normals, variation = _pca_kernel(pts, idx)
    pca = normals.copy()
    threshold = max(prm.variation, prm.noise_factor * float(np.median(variation)))
    cand = np.flatnonzero(variation > threshold)
    refit = np.zeros(len(points), dtype=bool)
    if len(cand) == 0:
        return normals, refit, pca
    ke = min(max(2 * k, prm.neighbours), len(points))
    _, idx_e = tree.query(pts[cand], k=ke, workers=-1)
    sub, ok = _edge_kernel(pts, cand, idx_e.astype(np.int64), normals[cand], prm.tau,
                           min(ke, prm.candidates))
    normals[cand] = sub
    refit[cand] = ok
    return normals, refit, pca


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


#: Neighbours of an edge landmark whose exterior-test signs it takes (:func:`edge_signs`).
EDGE_SIGN_NEIGHBOURS = 12
#: |cos| between an edge landmark's normal and a neighbour's above which they lie on one face.
EDGE_SAME_FACE_COS = 0.8


def edge_signs(points: np.ndarray, normals: np.ndarray, decided: np.ndarray,
               edge: np.ndarray, hint: np.ndarray | None, hint_score: np.ndarray | None,
               reach: float) -> np.ndarray:
    """(N,) float: +1 / -1, the sign the exterior test gives each ambiguous ``edge`` landmark
    (0 where it gives none, or the landmark is no ambiguous edge landmark).

    Next to an edge the exterior test often cannot decide (a probe lands in the dilated shell
    of the other face) and ray escape splits nearly evenly, so a refit normal's sign would be a
    toss-up. Two pieces of exterior-test evidence decide it instead: (1) the plain PCA normal
    ``hint`` (N, 3), which blends the two faces and leans out of a convex edge, where its own
    exterior score ``hint_score`` (N,) is decided; (2) else the landmarks of the same face
    (normals within EDGE_SAME_FACE_COS, within ``reach`` m and within reach / 4 of the
    landmark's plane, so not the far side of a thin part) among the EDGE_SIGN_NEIGHBOURS
    nearest whose sign the exterior test decided, by their vote."""
    out = np.zeros(len(points))
    todo = np.flatnonzero(edge & ~decided)
    if len(todo) == 0:
        return out
    if hint is not None and hint_score is not None:
        d = np.einsum("ij,ij->i", normals[todo], hint[todo])
        by_hint = (hint_score[todo] != 0) & (np.abs(d) > 1e-9)
        out[todo[by_hint]] = np.sign(d[by_hint] * hint_score[todo[by_hint]])
        todo = todo[~by_hint]
    if len(todo) == 0 or not decided.any():
        return out
    src = np.flatnonzero(decided)
    tree = cKDTree(points[src])
    kk = min(EDGE_SIGN_NEIGHBOURS, len(src))
    dist, nb = tree.query(points[todo], k=kk, workers=-1)
    dist = np.asarray(dist).reshape(len(todo), kk)
    nb = src[np.asarray(nb).reshape(len(todo), kk)]
    cos = np.einsum("nkj,nj->nk", normals[nb], normals[todo])
    off = np.abs(np.einsum("nkj,nj->nk", points[nb] - points[todo][:, None], normals[todo]))
    same = (np.abs(cos) >= EDGE_SAME_FACE_COS) & (dist <= reach) & (off <= 0.25 * reach)
    vote = (np.sign(cos) * same).sum(axis=1)
    out[todo] = np.sign(vote)
    return out


def orient_outward(points: np.ndarray, normals: np.ndarray, grid: OccupancyGrid,
                   progress: Progress | None = None, edge: np.ndarray | None = None,
                   hint: np.ndarray | None = None) -> tuple[np.ndarray, OrientationStats]:
    """Give each unsigned normal its outward sign.

    1. Exterior test: the free space connected to the grid's sides and top is the exterior
       (flood fill over a dilated occupancy grid, so small holes in a scan do not leak).
       A normal points outwards if probes along +n land in the exterior and along -n do not.
       This holds on non-convex shapes: a courtyard is exterior, a closed interior is not.
    2. Ray escape, for normals the exterior test cannot settle (a scan open at the top, a
       thin wall): the side from which more rays escape the structure is outside.
    3. Neighbour agreement for what is still open (rays tie: a flat sheet seen from both sides).

    ``edge`` (N,) bool marks normals the edge-aware refit set and ``hint`` (N, 3) the plain
    PCA normals they were refit from: an edge normal the exterior test leaves open takes the
    sign the exterior test gives its PCA normal or its face (:func:`edge_signs`) before ray
    escape is asked, so no refit normal takes a sign the exterior test contradicts (counted
    in ``by_neighbours``).
    """
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    score = exterior_score(grid, points, normals)
    flip = score < 0
    normals[flip] *= -1
    decided = score != 0
    amb = np.flatnonzero(~decided)
    by_edge = 0
    if edge is not None and len(amb):
        hint_score = None
        if hint is not None:
            hint = hint / np.maximum(np.linalg.norm(hint, axis=1, keepdims=True), 1e-12)
            hint_score = np.zeros(len(points), dtype=np.int64)
            sel = np.flatnonzero(edge & ~decided)
            hint_score[sel] = exterior_score(grid, points[sel], hint[sel])
        sign = edge_signs(points, normals, decided, edge, hint, hint_score, 2.0 * grid.cell)
        normals[sign < 0] *= -1
        by_edge = int((sign != 0).sum())
        decided = decided | (sign != 0)
        amb_rays = np.flatnonzero(~decided)
    else:
        amb_rays = amb
    by_rays = 0
    if len(amb_rays):
        if progress:
            progress(f"ray escape for {len(amb_rays)} ambiguous normals")
        rs = ray_escape_score(grid, points[amb_rays], normals[amb_rays])
        settled = np.abs(rs) >= 0.1
        normals[amb_rays[settled & (rs < 0)]] *= -1
        decided[amb_rays[settled]] = True
        by_rays = int(settled.sum())
    before = int(decided.sum())
    normals, decided = propagate_signs(points, normals, decided)
    by_nb = int(decided.sum()) - before + by_edge
    undecided = int((~decided).sum())
    return normals, OrientationStats(len(points), len(amb), by_rays, by_nb, undecided, grid.cell)


def crop_mask(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) bool: points inside the closed box [lo, hi] (use +-inf for open sides)."""
    return ((points >= lo) & (points <= hi)).all(axis=1)
