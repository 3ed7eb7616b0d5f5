"""Compiled kernels of the planner (numba). Pure numerics; tested against covplan.plan.model.

Landmarks are held grouped by owner and cut into fixed blocks (agent, start, end) of at
most BLOCK landmarks. Every sum is taken block by block in a fixed order, so results do not
depend on the number of threads.

Agent state arrays: P (N, 3) m ENU, U (N, 3) unit, FP (N, 4) = D, alpha, beta, gamma (the
paper's footprint (15)), or (N, NFP) rows of covplan.plan.model.FootprintParams.as_array,
where column 4 = 1 selects the camera footprint for that agent (its numbers in 5..14).
Landmarks: LP (M, 3) m, LV (M, 3) view directions (-normals), both stored in owner order
(contiguous per agent, so that the block loops vectorise).
"""

from __future__ import annotations

import sys

import numpy as np

from covplan.plan import _numba
from covplan.plan._numba import InlineInto, njit, prange

BLOCK = 1024
PARALLEL_MIN_LANDMARKS = 4096  # below this, starting threads costs more than it saves
# Reassociation lets the compiler vectorise the block sums; results stay deterministic
# for a given machine and thread count does not enter (blocks are fixed).
FASTMATH = {"reassoc", "contract", "nsz", "arcp"}
STOP_DONE, STOP_TRIGGER, STOP_BUFFER = 0, 1, 2


@njit(cache=True, inline="always")
def _bracket(zx, zy, zz, ux, uy, uz, a, b):  # pragma: no cover - compiled
    nz = np.sqrt(zx * zx + zy * zy + zz * zz)
    d = ux * zx + uy * zy + uz * zz
    val = a * nz * nz + b * nz * d
    if nz > 0.0:
        c = d / nz
        gx = 2.0 * a * zx + b * (c * zx + nz * ux)
        gy = 2.0 * a * zy + b * (c * zy + nz * uy)
        gz = 2.0 * a * zz + b * (c * zz + nz * uz)
    else:
        gx = 0.0
        gy = 0.0
        gz = 0.0
    return val, gx, gy, gz, nz


@njit(cache=True, fastmath=FASTMATH)
def _eval_block_paper(k, P, U, FP, LP, LV, blk_agent, blk_start, blk_end, out):  # pragma: no cover
    """_eval_block for an agent with the paper's footprint (15)."""
    if True:
        i = blk_agent[k]
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        ux, uy, uz = U[i, 0], U[i, 1], U[i, 2]
        D, a, b, g = FP[i, 0], FP[i, 1], FP[i, 2], FP[i, 3]
        f = 0.0
        g0 = g1 = g2 = 0.0
        h0 = h1 = h2 = 0.0
        for j in range(blk_start[k], blk_end[k]):
            lx, ly, lz = LP[j, 0], LP[j, 1], LP[j, 2]
            vx, vy, vz = LV[j, 0], LV[j, 1], LV[j, 2]
            zx = px + D * ux - lx
            zy = py + D * uy - ly
            zz = pz + D * uz - lz
            v1, a0, a1, a2, nz = _bracket(zx, zy, zz, ux, uy, uz, a, b)
            wx = px + D * vx - lx
            wy = py + D * vy - ly
            wz = pz + D * vz - lz
            v2, b0, b1, b2, _ = _bracket(wx, wy, wz, vx, vy, vz, a, b)
            f -= v1 + g * v2
            g0 -= a0 + g * b0
            g1 -= a1 + g * b1
            g2 -= a2 + g * b2
            h0 -= D * a0 + b * nz * zx
            h1 -= D * a1 + b * nz * zy
            h2 -= D * a2 + b * nz * zz
        out[k, 0] = f
        out[k, 1] = g0
        out[k, 2] = g1
        out[k, 3] = g2
        out[k, 4] = h0
        out[k, 5] = h1
        out[k, 6] = h2


PI0 = 1.0 / 16.0  # as covplan.plan.model.PI0
# Halvings of a camera-footprint agent's step before it turns alone, then holds: its footprint
# is flat where it sees well, so it rests against a collision radius or the keep-in box more
# often than (15) does; 24 halvings of a 4 cm step reach 2.4 nm, below the certificate's
# smallest probe (PROBES), so it comes to rest on the kink instead of short of it.
CAMERA_HALVINGS = 24
# advance's cache (N, CACHE_COLS): the landmark sums at the current pose (columns 0..6: f,
# df/dp, df/du), then a camera agent's turn-step memory (TURN_COLS, all 0 = none): the
# halvings k of its turn scale 2^-k (7), its last turn rate (8..10, rad/s; 0 after a step
# that failed at every halving) and the halvings of the turn it last took (11, k plus that
# step's halvings).
CACHE_COLS = 12
# The most halvings of a camera agent's turn scale (1/1024 of the full turn): it doubles back
# within 10 steps that continue their turn.
CAMERA_TURN_HALVINGS = 10.0
TURN_COLS = slice(7, 12)


@njit(cache=True, inline="always")
def _is_camera(FP, i):  # pragma: no cover - compiled
    return FP.shape[1] > 4 and FP[i, 4] != 0.0


@njit(cache=True, inline="always")
def _smooth(t):  # pragma: no cover - compiled
    """S(t) = 3t^2 - 2t^3 of t clamped to [0, 1], and t - t^2 (= dS/dt / 6)."""
    t = t if t > 0.0 else 0.0
    t = t if t < 1.0 else 1.0
    t2 = t * t
    return 3.0 * t2 - 2.0 * t2 * t, t - t2


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _cam_tail(Fc, dFc, c, e, d, idist, D, iD, mid, bhi, binv, ioff, iinv,
              kap):  # pragma: no cover - compiled
    """What the circular and the rectangular camera footprints share, given the view factor
    F_c and dFc = dF_c/dc at one landmark (c, e, d, 1/d as in _cam_one): f / A, b_c, b_e, the
    radial k_r of df/dp / A, and kk = s F_b F_i (the weight of F_c's other derivatives).
    README, model notes: s = 1 - kappa g dG/dPi; the 6 of S' = 6 (t - t^2) is in dFc and
    here."""
    dm = d - mid
    Fb, Sb = _smooth(bhi - abs(dm) * binv)
    Fi, Si = _smooth(e * iinv + ioff)
    Pci = Fc * Fi
    Pi = Pci * Fb
    x = (d - D) * iD
    ax = abs(x)
    am = min(ax, 1.0)
    g = 2.0 - c - e + am * (ax - 0.5 * am)  # (1 - c) + (1 - e) + Huber((d - D) / D)
    q = max(0.0, 1.0 - Pi * (1.0 / PI0))
    kG = kap * q * q
    s = 1.0 + (2.0 / PI0) * kap * g * q
    sb = s * Fb
    kk = sb * Fi
    bc = kk * dFc + kG
    be = sb * Fc * (6.0 * Si * iinv) + kG
    bd = -(6.0 * s * Pci * Sb * binv) * np.sign(dm) - kG * max(-1.0, min(1.0, x)) * iD
    k_r = (bc * c + be * e) * idist - bd
    return Pi - kG * g, bc, be, k_r, kk


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _cam_one(px, py, pz, ux, uy, uz, D, iD, mid, bhi, binv, coff, cinv, ioff, iinv, kap,
             lx, ly, lz, vx, vy, vz):  # pragma: no cover - compiled
    """The camera footprint of one landmark (covplan.plan.model._camera) divided by its scale
    A: f / A, df/dp / A, and the scalar k_u with df/du / A = bc r^ (returned as bc) and
    df/dp / A = k_u u + (the rest, returned): the caller sums k_u and multiplies u once.
    Ramps as in camera_row: band t = bhi - |d - mid| binv, view t = c cinv + coff,
    incidence t = e iinv + ioff."""
    rx, ry, rz = lx - px, ly - py, lz - pz
    d = max(np.sqrt(rx * rx + ry * ry + rz * rz), 1e-12)
    idist = 1.0 / d
    hx, hy, hz = rx * idist, ry * idist, rz * idist
    c = ux * hx + uy * hy + uz * hz
    e = vx * hx + vy * hy + vz * hz
    Fc, Sc = _smooth(c * cinv + coff)
    f, bc, be, k_r, _ = _cam_tail(Fc, 6.0 * Sc * cinv, c, e, d, idist, D, iD, mid, bhi, binv,
                                  ioff, iinv, kap)
    k_v = -be * idist
    return f, -bc * idist, k_v * vx + k_r * hx, k_v * vy + k_r * hy, k_v * vz + k_r * hz, \
        bc * hx, bc * hy, bc * hz


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _eval_block_cam(k, P, U, FP, LP, LV, blk_agent, blk_start, blk_end, out):  # pragma: no cover
    """_eval_block for an agent with the camera footprint. (error_model numpy: its divisor
    is never 0 (d >= 1e-12), and without Python's zero-division check the loop
    vectorises.)"""
    i = blk_agent[k]
    px, py, pz = P[i, 0], P[i, 1], P[i, 2]
    ux, uy, uz = U[i, 0], U[i, 1], U[i, 2]
    D, A = FP[i, 0], FP[i, 5]
    iD = 1.0 / D
    mid, bhi, binv = FP[i, 6], FP[i, 7], FP[i, 8]
    coff, cinv, ioff, iinv, kap = FP[i, 10], FP[i, 11], FP[i, 12], FP[i, 13], FP[i, 14]
    f = 0.0
    ku = 0.0
    g0 = g1 = g2 = 0.0
    h0 = h1 = h2 = 0.0
    for j in range(blk_start[k], blk_end[k]):
        v, a, a0, a1, a2, b0, b1, b2 = _cam_one(px, py, pz, ux, uy, uz, D, iD, mid, bhi, binv,
                                                coff, cinv, ioff, iinv, kap, LP[j, 0],
                                                LP[j, 1], LP[j, 2], LV[j, 0], LV[j, 1],
                                                LV[j, 2])
        f += v
        ku += a
        g0 += a0
        g1 += a1
        g2 += a2
        h0 += b0
        h1 += b1
        h2 += b2
    out[k, 0] = A * f
    out[k, 1] = A * (g0 + ku * ux)
    out[k, 2] = A * (g1 + ku * uy)
    out[k, 3] = A * (g2 + ku * uz)
    out[k, 4] = A * h0
    out[k, 5] = A * h1
    out[k, 6] = A * h2


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _rect_one(px, py, pz, ux, uy, uz, erx, ery, eux, euy, euz, h, FP, i, lx, ly, lz, vx, vy,
              vz):  # pragma: no cover - compiled
    """The camera footprint with a rectangular field of view (covplan.plan.model._rect) of one
    landmark, divided by A: f / A, df/dp / A (3), df/du / A (3). Camera axes e_r (erz = 0),
    e_up and h = |(u_x, u_y)| per agent (covplan.plan.model.camera_axes); the rest from row i
    of FP (fewer than 31 arguments: CPython passes more as a tuple, which numba cannot
    inline)."""
    D = FP[i, 0]
    iD = 1.0 / D
    mid, bhi, binv = FP[i, 6], FP[i, 7], FP[i, 8]
    ioff, iinv, kap = FP[i, 12], FP[i, 13], FP[i, 14]
    sh, ch, sv, cv, rinv = FP[i, 17], FP[i, 18], FP[i, 19], FP[i, 20], FP[i, 21]
    rx, ry, rz = lx - px, ly - py, lz - pz
    d = max(np.sqrt(rx * rx + ry * ry + rz * rz), 1e-12)
    idist = 1.0 / d
    hx, hy, hz = rx * idist, ry * idist, rz * idist
    c = ux * hx + uy * hy + uz * hz
    e = vx * hx + vy * hy + vz * hz
    x = erx * hx + ery * hy
    y = eux * hx + euy * hy + euz * hz
    f1, s1 = _smooth((sh * c - ch * x) * rinv + 0.5)
    f2, s2 = _smooth((sh * c + ch * x) * rinv + 0.5)
    f3, s3 = _smooth((sv * c - cv * y) * rinv + 0.5)
    f4, s4 = _smooth((sv * c + cv * y) * rinv + 0.5)
    f12 = f1 * f2
    f34 = f3 * f4
    Fc = f12 * f34
    r6 = 6.0 * rinv
    o1 = f2 * f34 * s1 * r6
    o2 = f1 * f34 * s2 * r6
    o3 = f12 * f4 * s3 * r6
    o4 = f12 * f3 * s4 * r6
    Sc = (o1 + o2) * sh + (o3 + o4) * sv  # dF/dc
    dFx = (o2 - o1) * ch
    dFy = (o4 - o3) * cv
    f, bc, be, k_r, kk = _cam_tail(Fc, Sc, c, e, d, idist, D, iD, mid, bhi, binv, ioff, iinv,
                                   kap)
    k_u = -bc * idist
    k_v = -be * idist
    grx = kk * (dFx * erx + dFy * eux)
    gry = kk * (dFx * ery + dFy * euy)
    grz = kk * dFy * euz
    gdot = grx * hx + gry * hy + grz * hz
    gx = k_u * ux + k_v * vx + k_r * hx - (grx - gdot * hx) * idist
    gy = k_u * uy + k_v * vy + k_r * hy - (gry - gdot * hy) * idist
    gz = k_u * uz + k_v * vz + k_r * hz - (grz - gdot * hz) * idist
    ih = 1.0 / h
    qq = hx * ux + hy * uy
    ax_ = kk * dFx
    ay_ = kk * dFy
    bux = bc * hx + ax_ * (-hy * ih - x * ux * ih * ih) + ay_ * (
        -hx * uz * ih + qq * uz * ux * ih * ih * ih + hz * ux * ih)
    buy = bc * hy + ax_ * (hx * ih - x * uy * ih * ih) + ay_ * (
        -hy * uz * ih + qq * uz * uy * ih * ih * ih + hz * uy * ih)
    buz = bc * hz - ay_ * qq * ih
    return f, gx, gy, gz, bux, buy, buz


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _eval_block_rect(k, P, U, FP, LP, LV, blk_agent, blk_start, blk_end, out):  # pragma: no cover
    """_eval_block for an agent with a rectangular camera footprint."""
    i = blk_agent[k]
    px, py, pz = P[i, 0], P[i, 1], P[i, 2]
    ux, uy, uz = U[i, 0], U[i, 1], U[i, 2]
    h = max(np.sqrt(ux * ux + uy * uy), 1e-9)
    erx, ery = uy / h, -ux / h
    eux, euy, euz = -ux * uz / h, -uy * uz / h, h
    A = FP[i, 5]
    f = 0.0
    g0 = g1 = g2 = 0.0
    h0 = h1 = h2 = 0.0
    for j in range(blk_start[k], blk_end[k]):
        v, a0, a1, a2, b0, b1, b2 = _rect_one(
            px, py, pz, ux, uy, uz, erx, ery, eux, euy, euz, h, FP, i, LP[j, 0], LP[j, 1],
            LP[j, 2], LV[j, 0], LV[j, 1], LV[j, 2])
        f += v
        g0 += a0
        g1 += a1
        g2 += a2
        h0 += b0
        h1 += b1
        h2 += b2
    out[k, 0] = A * f
    out[k, 1] = A * g0
    out[k, 2] = A * g1
    out[k, 3] = A * g2
    out[k, 4] = A * h0
    out[k, 5] = A * h1
    out[k, 6] = A * h2


@njit(cache=True, inline="always")
def _is_rect(FP, i):  # pragma: no cover - compiled
    return FP.shape[1] > 16 and FP[i, 16] != 0.0


@njit(cache=True, fastmath=FASTMATH)
def _eval_block(k, P, U, FP, LP, LV, blk_agent, blk_start, blk_end, out):  # pragma: no cover
    """Block k: sum of f, df/dp (3), df/du (3) over its landmarks, into out[k]."""
    if _is_rect(FP, blk_agent[k]):
        _eval_block_rect(k, P, U, FP, LP, LV, blk_agent, blk_start, blk_end, out)
    elif _is_camera(FP, blk_agent[k]):
        _eval_block_cam(k, P, U, FP, LP, LV, blk_agent, blk_start, blk_end, out)
    else:
        _eval_block_paper(k, P, U, FP, LP, LV, blk_agent, blk_start, blk_end, out)


_PINNED: list[bool] = []


def pin_footprints() -> None:
    """Load (or compile) the three footprint block kernels on their own before any kernel
    that calls them, once per process; planner._State calls it.

    Why: every kernel that calls _eval_block carries its own copy of _eval_block_paper,
    _eval_block_cam and _eval_block_rect (numba links callees into the caller), and a copy
    optimised inside a caller is not bitwise the copy compiled on its own (fastmath lets
    LLVM's second pass over it reassociate and contract differently). The copies share one
    symbol, and the JIT linker binds every call to the first definition loaded into the
    process. So without this, a process that compiles the kernels (a cold cache: the
    callees are compiled, on their own, first) got other numbers than one that loads them
    from the cache (only the callers' copies): on u_building's 32-agent camera plan 90.5 %
    seen against 92.3 %. Loaded first, the stand-alone copies win in every process,
    compiled or cached, whatever kernel runs first. (At import too when they are cached,
    which costs a load, not a compile: see the end of this module.)"""
    if _PINNED:
        return
    from numba import types as nt

    a2 = nt.Array(nt.float64, 2, "C")
    a1 = nt.Array(nt.int64, 1, "C")
    sig = (nt.int64, a2, a2, a2, a2, a2, a1, a1, a1, a2)  # as _eval_block is called
    for d in (_eval_block_paper, _eval_block_cam, _eval_block_rect):
        if hasattr(d, "compile"):  # not when numba's JIT is off (NUMBA_DISABLE_JIT)
            d.compile(sig)
    _PINNED.append(True)


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _eval_inline(P, U, FP, LP, LV, blk_agent, blk_start, blk_end, active, out):  # pragma: no cover
    """Block sums, inlined into a parallel caller: threads only over enough work.

    (A cached serial function must not call a parallel one: numba #8578 segfaults when such
    a caller is loaded from the cache. Inlining puts the prange in the parallel caller.)
    """
    nb = blk_agent.shape[0]
    work = 0
    for k in range(nb):
        for c in range(7):
            out[k, c] = 0.0
        if active[blk_agent[k]]:
            work += blk_end[k] - blk_start[k]
    if work >= PARALLEL_MIN_LANDMARKS and nb > 1:
        for k in prange(nb):  # k is uint64 here: one int64 specialisation (compile time)
            if active[blk_agent[k]]:
                _eval_block(np.int64(k), P, U, FP, LP, LV, blk_agent, blk_start, blk_end, out)
    else:
        for k in range(nb):
            if active[blk_agent[k]]:
                _eval_block(k, P, U, FP, LP, LV, blk_agent, blk_start, blk_end, out)
    return out


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def eval_blocks(P, U, FP, LP, LV, blk_agent, blk_start, blk_end, active):  # pragma: no cover
    """Per block (N_blocks, 7): sum of f, df/dp, df/du over its landmarks, active agents;
    the same code advance runs (threads only over PARALLEL_MIN_LANDMARKS)."""
    out = np.empty((blk_agent.shape[0], 7))
    _eval_inline(P, U, FP, LP, LV, blk_agent, blk_start, blk_end, active, out)
    return out


@njit(cache=True)
def reduce_blocks(out, blk_agent, n_agents):  # pragma: no cover - compiled
    acc = np.zeros((n_agents, 7))
    reduce_into(out, blk_agent, acc)
    return acc


@njit(cache=True)
def reduce_into(out, blk_agent, acc):  # pragma: no cover - compiled
    """acc (N, 7) = per-agent sums of the block sums, in block order."""
    for i in range(acc.shape[0]):
        for c in range(7):
            acc[i, c] = 0.0
    for k in range(out.shape[0]):
        i = blk_agent[k]
        for c in range(7):
            acc[i, c] += out[k, c]


@njit(cache=True, inline="always")
def _phi_term(dx, dy, dz, r2, inv_r2):  # pragma: no cover - compiled
    """phi (9) of one body at offset (dx, dy, dz) and its gradient; inf marks contact."""
    d2 = dx * dx + dy * dy + dz * dz
    if d2 > r2:
        return 0.0, 0.0, 0.0, 0.0
    if d2 == 0.0:
        return -np.inf, 0.0, 0.0, 0.0
    c = 2.0 / (d2 * d2)
    return inv_r2 - 1.0 / d2, c * dx, c * dy, c * dz


@njit(cache=True)
def collision_agents(i, p, P, present, rho):  # pragma: no cover - compiled
    """sum over the other present agents of phi(p, p_j), and its gradient."""
    if rho <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    r2 = rho * rho
    inv_r2 = 1.0 / r2
    val = 0.0
    g0 = g1 = g2 = 0.0
    for j in range(P.shape[0]):
        if j == i or not present[j]:
            continue
        v, a0, a1, a2 = _phi_term(p[0] - P[j, 0], p[1] - P[j, 1], p[2] - P[j, 2], r2, inv_r2)
        if v == -np.inf:
            return -np.inf, 0.0, 0.0, 0.0
        val += v
        g0 += a0
        g1 += a1
        g2 += a2
    return val, g0, g1, g2


@njit(cache=True, inline="always")
def _alone(i, P, present, rho, reach):  # pragma: no cover - compiled
    """No other present agent within ``reach`` of agent i (always, without collisions)."""
    if rho <= 0.0:
        return True
    r2 = reach * reach
    for j in range(P.shape[0]):
        if j == i or not present[j]:
            continue
        dx, dy, dz = P[i, 0] - P[j, 0], P[i, 1] - P[j, 1], P[i, 2] - P[j, 2]
        if dx * dx + dy * dy + dz * dz <= r2:
            return False
    return True


@njit(cache=True)
def collision_static(p, rho, SB, s_origin, s_dims, s_keys, s_start, s_end, s_order):  # pragma: no cover
    """sum over static bodies within rho of phi(p, b), and its gradient."""
    r2 = rho * rho
    inv_r2 = 1.0 / r2 if rho > 0.0 else 0.0
    val = 0.0
    g0 = g1 = g2 = 0.0
    if rho > 0.0 and s_keys.shape[0] > 0:
        cx = int(np.floor((p[0] - s_origin[0]) / rho))
        cy = int(np.floor((p[1] - s_origin[1]) / rho))
        cz = int(np.floor((p[2] - s_origin[2]) / rho))
        for ox in range(-1, 2):
            x = cx + ox
            if x < 0 or x >= s_dims[0]:
                continue
            for oy in range(-1, 2):
                y = cy + oy
                if y < 0 or y >= s_dims[1]:
                    continue
                for oz in range(-1, 2):
                    z = cz + oz
                    if z < 0 or z >= s_dims[2]:
                        continue
                    key = (x * s_dims[1] + y) * s_dims[2] + z
                    pos = np.searchsorted(s_keys, key)
                    if pos >= s_keys.shape[0] or s_keys[pos] != key:
                        continue
                    for q in range(s_start[pos], s_end[pos]):
                        b = s_order[q]
                        v, a0, a1, a2 = _phi_term(p[0] - SB[b, 0], p[1] - SB[b, 1],
                                                  p[2] - SB[b, 2], r2, inv_r2)
                        if v == -np.inf:
                            return -np.inf, 0.0, 0.0, 0.0
                        val += v
                        g0 += a0
                        g1 += a1
                        g2 += a2
    return val, g0, g1, g2


@njit(cache=True)
def _clamp_box(p, lo, hi, has_bounds):  # pragma: no cover - compiled
    if has_bounds:
        for c in range(3):
            if p[c] < lo[c]:
                p[c] = lo[c]
            elif p[c] > hi[c]:
                p[c] = hi[c]


@njit(cache=True)
def projected_gradient(p, gp, lo, hi, has_bounds):  # pragma: no cover - compiled
    """The position gradient with components that push out of the keep-in box removed."""
    g = gp.copy()
    if has_bounds:
        for c in range(3):
            if p[c] <= lo[c] + 1e-9 and g[c] < 0.0 or p[c] >= hi[c] - 1e-9 and g[c] > 0.0:
                g[c] = 0.0
    return g


PITCH_EPS = 1e-9  # rad, as covplan.plan.model.PITCH_EPS


@njit(cache=True, inline="always")
def project_direction(u, dx, dy, dz, pmin, pmax):  # pragma: no cover - compiled
    """covplan.plan.model.project_direction: the tangent direction (dx, dy, dz) at unit u
    with its pitch part dropped where a bound (rad; -inf/inf = none) is active and it points
    outward. Returns the projected (dx, dy, dz)."""
    if pmin == -np.inf and pmax == np.inf:
        return dx, dy, dz
    h = np.sqrt(u[0] * u[0] + u[1] * u[1])
    if h <= 1e-12:
        return dx, dy, dz
    th = np.arctan2(u[2], h)
    ex = -u[2] * u[0] / h
    ey = -u[2] * u[1] / h
    ez = h
    c = dx * ex + dy * ey + dz * ez
    if (th <= pmin + PITCH_EPS and c < 0.0) or (th >= pmax - PITCH_EPS and c > 0.0):
        return dx - c * ex, dy - c * ey, dz - c * ez
    return dx, dy, dz


@njit(cache=True, inline="always")
def clamp_pitch(u, pmin, pmax):  # pragma: no cover - compiled
    """covplan.plan.model.clamp_pitch, in place on the unit vector u (3,)."""
    if pmin == -np.inf and pmax == np.inf:
        return
    h = np.sqrt(u[0] * u[0] + u[1] * u[1])
    th = np.arctan2(u[2], h)
    if th >= pmin and th <= pmax:
        return
    th = min(max(th, pmin), pmax)
    cx, cy = 1.0, 0.0
    if h > 1e-12:
        cx, cy = u[0] / h, u[1] / h
    ct = np.cos(th)
    u[0] = ct * cx
    u[1] = ct * cy
    u[2] = np.sin(th)


@njit(cache=True)
def tangent_gradient(u, gu, pmin, pmax):  # pragma: no cover - compiled
    """(3,) the certificate's u-gradient: the tangent part of gu, projected on the pitch
    limits (as the ascent direction of ``advance``)."""
    dot = gu[0] * u[0] + gu[1] * u[1] + gu[2] * u[2]
    out = np.empty(3)
    out[0], out[1], out[2] = project_direction(u, gu[0] - dot * u[0], gu[1] - dot * u[1],
                                               gu[2] - dot * u[2], pmin, pmax)
    return out


@njit(parallel=True, cache=True)
def advance(P, U, FP, LP, LV, blk_agent, blk_start, blk_end, count, present,
            rho, SB, s_origin, s_dims, s_keys, s_start, s_end, s_order,
            vmax, wmax, kv, kw, dt, lo, hi, has_bounds, pmin, pmax,
            step0, max_steps, last_ex, min_iv_steps, max_iv_steps, speed_below,
            cache, cache_valid, speed, turn,
            rec_every, rec_step, rec_P, rec_U, rec_cov, max_halvings, hold):  # pragma: no cover
    """Integrate the saturated gradient ascent of every agent for up to ``max_steps``.

    Each agent's step is accepted only if its own cov does not decrease (others at their
    current positions, updated in index order); otherwise the step is halved, up to
    ``max_halvings`` times (CAMERA_HALVINGS for an agent with the camera footprint); then,
    if it was to move and turn, the turn alone is tried from a full step down, halved as
    often (a pose on a collision kink blocks any move, never a turn: the coupled step would
    hold an agent whose view can still improve), after which the agent holds. Directions
    move by the projected
    ascent of covplan.plan.model on each agent's pitch limits pmin, pmax (N,) rad (-inf/inf:
    free); a candidate's pitch is clamped back into them. Stops early when an agent's
    exchange is due (STOP_TRIGGER; ``trig`` says whose) or the record buffer is full.

    hold (N,) bool, kept across calls: the agent's last trial failed at every halving. Its
    next trial would be the very same numbers (same pose, same cached landmark sums, no
    other agent within rho + vmax dt so no collision term) and fail again, so it is skipped
    until its cache is dropped (its landmarks changed) or another agent comes that close:
    the path is bitwise the same, near convergence at a fraction of the passes.

    cache (N, CACHE_COLS), kept across calls: columns 0..6 the landmark sums at the current
    pose (valid where cache_valid), columns TURN_COLS a camera agent's turn memory: its turn
    is scaled by 2^-k (k = column 7; its position step is not). A turn that reverses the
    agent's last one (the dot product of the two turn rates < 0: that turn passed the
    maximum along its way) sets k to the halvings of that last turn (its k plus its step's
    halvings, column 11) + 1, at most CAMERA_TURN_HALVINGS; one that continues it lowers k by
    1 (to 0). Without it the camera footprint's steep view edges made every other unsaturated
    turn overshoot (k_w dt times their curvature above 2), so the step was refused and halved:
    1.43 landmark passes per step on the 1e5-landmark tower, 1.00 with it (README, model
    notes: integration). After a step that failed at every halving the last turn rate is 0
    (no turn taken), so the next trial is the same numbers again and ``hold`` stays exact.
    The caller zeroes TURN_COLS when an agent's landmarks change. Agents with (15) never use
    it (their paths are as before).

    Returns (steps done, stop reason, trig (N,) bool, records written).
    """
    # Every buffer is allocated once: in a parallel function numba turns array expressions
    # into thread-pool launches, which would cost more than a small step itself.
    n = P.shape[0]
    nb = blk_agent.shape[0]
    blk = np.empty((nb, 7))
    acc = np.empty((n, 7))
    cand = np.empty((n, 7))
    need = np.empty(n, dtype=np.bool_)
    oldP = np.empty((n, 3))
    oldU = np.empty((n, 3))
    trig = np.zeros(n, dtype=np.bool_)
    n_rec = 0
    cap = rec_step.shape[0]
    vel = np.zeros((n, 3))
    dU = np.zeros((n, 3))
    Pc = P.copy()
    Uc = U.copy()
    scale = np.ones(n)
    tscale = np.ones(n)  # a camera agent's turn scale this step (2^-cache[i, 7])
    pending = np.zeros(n, dtype=np.bool_)
    failed = np.zeros(n, dtype=np.bool_)
    tries = np.zeros(n, dtype=np.int64)
    alone_turn = np.zeros(n, dtype=np.bool_)
    movable = np.zeros(n, dtype=np.bool_)
    stat = np.zeros((n, 4))  # static-body collision part at the current position
    stat_c = np.zeros((n, 4))
    for i in range(n):
        movable[i] = present[i] and count[i] > 0
        if present[i]:
            r = collision_static(P[i], rho, SB, s_origin, s_dims, s_keys, s_start, s_end, s_order)
            stat[i, 0], stat[i, 1], stat[i, 2], stat[i, 3] = r
    steps = 0
    while steps < max_steps:
        k = step0 + steps
        # landmark part at the current pose where not cached (after an exchange)
        any_need = False
        for i in range(n):
            need[i] = False
            if movable[i] and not cache_valid[i]:
                need[i] = True
                any_need = True
        if any_need:
            _eval_inline(P, U, FP, LP, LV, blk_agent, blk_start, blk_end, need, blk)
            reduce_into(blk, blk_agent, acc)
            for i in range(n):
                if need[i]:
                    for c7 in range(7):
                        cache[i, c7] = acc[i, c7]
                    cache_valid[i] = True
        # ascent directions (7), (8): gradient per landmark, saturated
        for i in range(n):
            pending[i] = False
            for c3 in range(3):
                vel[i, c3] = 0.0
                dU[i, c3] = 0.0
            if not movable[i]:
                continue
            if need[i]:
                hold[i] = False
            if hold[i] and _alone(i, P, present, rho, rho + vmax * dt):
                continue
            c = float(count[i])
            ph, q0, q1, q2 = collision_agents(i, P[i], P, present, rho)
            q0 += stat[i, 1]
            q1 += stat[i, 2]
            q2 += stat[i, 3]
            vx = kv * (cache[i, 1] + c * q0) / c
            vy = kv * (cache[i, 2] + c * q1) / c
            vz = kv * (cache[i, 3] + c * q2) / c
            sp = np.sqrt(vx * vx + vy * vy + vz * vz)
            if sp > vmax:
                vx, vy, vz = vx * vmax / sp, vy * vmax / sp, vz * vmax / sp
            gu0, gu1, gu2 = cache[i, 4], cache[i, 5], cache[i, 6]
            dot = gu0 * U[i, 0] + gu1 * U[i, 1] + gu2 * U[i, 2]
            wx = kw * (gu0 - dot * U[i, 0]) / c
            wy = kw * (gu1 - dot * U[i, 1]) / c
            wz = kw * (gu2 - dot * U[i, 2]) / c
            wx, wy, wz = project_direction(U[i], wx, wy, wz, pmin[i], pmax[i])
            w = np.sqrt(wx * wx + wy * wy + wz * wz)
            if w > wmax:
                wx, wy, wz = wx * wmax / w, wy * wmax / w, wz * wmax / w
            vel[i, 0], vel[i, 1], vel[i, 2] = vx, vy, vz
            dU[i, 0], dU[i, 1], dU[i, 2] = wx, wy, wz
            if _is_camera(FP, i):
                # The turn scale 2^-k (README, model notes: integration): a turn that reverses
                # the last one overshot the maximum along its way, so the next starts at half
                # the scale that last turn was taken at; one that continues it stopped short,
                # so the scale doubles back towards 1.
                kh = cache[i, 7]
                dd = wx * cache[i, 8] + wy * cache[i, 9] + wz * cache[i, 10]
                if dd < 0.0:
                    kh = min(cache[i, 11] + 1.0, CAMERA_TURN_HALVINGS)
                elif dd > 0.0:
                    kh = max(kh - 1.0, 0.0)
                cache[i, 7] = kh
                cache[i, 8], cache[i, 9], cache[i, 10] = wx, wy, wz
                tscale[i] = 0.5 ** kh
            if sp > 1e-15 or w > 1e-15:
                pending[i] = True
                scale[i] = 1.0
                tries[i] = 0
        for i in range(n):
            for c3 in range(3):
                oldP[i, c3] = P[i, c3]
                oldU[i, c3] = U[i, c3]
        for i in range(n):
            failed[i] = False
            tries[i] = 0
            alone_turn[i] = False
        for _attempt in range(4 * (CAMERA_HALVINGS + 1)):
            any_p = False
            for i in range(n):
                if not pending[i]:
                    continue
                any_p = True
                s = scale[i] * dt
                for c3 in range(3):
                    Pc[i, c3] = P[i, c3] + s * vel[i, c3]
                _clamp_box(Pc[i], lo, hi, has_bounds)
                w = np.sqrt(dU[i, 0] ** 2 + dU[i, 1] ** 2 + dU[i, 2] ** 2)
                if w > 0.0:
                    th = w * s
                    if _is_camera(FP, i):
                        th *= tscale[i]
                    ct, st = np.cos(th), np.sin(th)
                    for c3 in range(3):
                        Uc[i, c3] = ct * U[i, c3] + st * dU[i, c3] / w
                    nu = np.sqrt(Uc[i, 0] ** 2 + Uc[i, 1] ** 2 + Uc[i, 2] ** 2)
                    for c3 in range(3):
                        Uc[i, c3] /= nu
                    clamp_pitch(Uc[i], pmin[i], pmax[i])
                else:
                    for c3 in range(3):
                        Uc[i, c3] = U[i, c3]
            if not any_p:
                break
            _eval_inline(Pc, Uc, FP, LP, LV, blk_agent, blk_start, blk_end, pending, blk)
            reduce_into(blk, blk_agent, cand)
            for i in range(n):  # Gauss-Seidel acceptance in index order
                if not pending[i]:
                    continue
                c = float(count[i])
                ph_old = collision_agents(i, P[i], P, present, rho)[0] + stat[i, 0]
                r = collision_static(Pc[i], rho, SB, s_origin, s_dims, s_keys, s_start, s_end,
                                     s_order)
                stat_c[i, 0], stat_c[i, 1], stat_c[i, 2], stat_c[i, 3] = r
                ph_new = collision_agents(i, Pc[i], P, present, rho)[0] + stat_c[i, 0]
                old = cache[i, 0] + c * ph_old
                new = cand[i, 0] + c * ph_new
                if new >= old:
                    for c3 in range(3):
                        P[i, c3] = Pc[i, c3]
                        U[i, c3] = Uc[i, c3]
                    for c7 in range(7):
                        cache[i, c7] = cand[i, c7]
                    for c4 in range(4):
                        stat[i, c4] = stat_c[i, c4]
                    pending[i] = False
                    hold[i] = False
                    if _is_camera(FP, i):  # the halvings of the turn just taken
                        cache[i, 11] = cache[i, 7] + tries[i]
                else:
                    scale[i] *= 0.5
                    tries[i] += 1
                    cam = _is_camera(FP, i)
                    if tries[i] > (CAMERA_HALVINGS if cam else max_halvings):
                        # every halving failed. An agent that was to move and turn next tries
                        # its turn alone (its position may rest on a kink, the edge of a
                        # collision radius, while its view can still improve: pier's p3);
                        # then it holds.
                        w2 = dU[i, 0] ** 2 + dU[i, 1] ** 2 + dU[i, 2] ** 2
                        moves = vel[i, 0] != 0.0 or vel[i, 1] != 0.0 or vel[i, 2] != 0.0
                        if moves and not alone_turn[i] and w2 > 0.0:
                            alone_turn[i] = True
                            tries[i] = 0
                            scale[i] = 1.0
                            for c3 in range(3):
                                vel[i, c3] = 0.0
                        else:
                            pending[i] = False
                            failed[i] = True
                            if cam:  # no turn taken: the next trial is this one again
                                cache[i, 8] = cache[i, 9] = cache[i, 10] = 0.0
        for i in range(n):
            if pending[i] or failed[i]:  # every halving failed: the agent holds
                hold[i] = True
        for i in range(n):
            dx = P[i, 0] - oldP[i, 0]
            dy = P[i, 1] - oldP[i, 1]
            dz = P[i, 2] - oldP[i, 2]
            speed[i] = np.sqrt(dx * dx + dy * dy + dz * dz) / dt
            cu = oldU[i, 0] * U[i, 0] + oldU[i, 1] * U[i, 1] + oldU[i, 2] * U[i, 2]
            turn[i] = np.arccos(min(1.0, max(-1.0, cu))) / dt
        steps += 1
        k += 1
        if rec_every > 0 and k % rec_every == 0:
            rec_step[n_rec] = k
            for i in range(n):
                for c3 in range(3):
                    rec_P[n_rec, i, c3] = P[i, c3]
                    rec_U[n_rec, i, c3] = U[i, c3]
                if present[i]:
                    c = float(count[i])
                    ph = 0.0
                    if count[i] > 0:
                        ph = collision_agents(i, P[i], P, present, rho)[0] + stat[i, 0]
                    rec_cov[n_rec, i] = (cache[i, 0] if count[i] > 0 else 0.0) + c * ph
                else:
                    rec_cov[n_rec, i] = np.nan
            n_rec += 1
        fired = False
        for i in range(n):
            if not present[i]:
                continue
            since = k - last_ex[i]
            if (since >= min_iv_steps and speed[i] < speed_below) or since >= max_iv_steps:
                trig[i] = True
                fired = True
        if fired:
            return steps, STOP_TRIGGER, trig, n_rec
        if n_rec >= cap:
            return steps, STOP_BUFFER, trig, n_rec
    return steps, STOP_DONE, trig, n_rec


@njit(cache=True, inline=InlineInto("footprint_values", "partner_gains"), fastmath=FASTMATH)
def _f_row(FP, i, px, py, pz, ux, uy, uz, lx, ly, lz, vx, vy, vz):  # pragma: no cover
    """f of agent i's footprint (row i of FP: (15) or the camera's) for one landmark."""
    if _is_rect(FP, i):
        h = max(np.sqrt(ux * ux + uy * uy), 1e-9)
        return FP[i, 5] * _rect_one(
            px, py, pz, ux, uy, uz, uy / h, -ux / h, -ux * uz / h, -uy * uz / h, h, h, FP, i,
            lx, ly, lz, vx, vy, vz)[0]
    if _is_camera(FP, i):
        return FP[i, 5] * _cam_one(px, py, pz, ux, uy, uz, FP[i, 0], 1.0 / FP[i, 0], FP[i, 6],
                                   FP[i, 7], FP[i, 8], FP[i, 10], FP[i, 11], FP[i, 12],
                                   FP[i, 13], FP[i, 14], lx, ly, lz, vx, vy, vz)[0]
    return _f_one(px, py, pz, ux, uy, uz, FP[i, 0], FP[i, 1], FP[i, 2], FP[i, 3], lx, ly, lz,
                  vx, vy, vz)


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _f_one(px, py, pz, ux, uy, uz, D, a, b, g, lx, ly, lz, vx, vy, vz):  # pragma: no cover
    """f of (15) for one sensor and one landmark (value only)."""
    zx = px + D * ux - lx
    zy = py + D * uy - ly
    zz = pz + D * uz - lz
    nz = np.sqrt(zx * zx + zy * zy + zz * zz)
    wx = px + D * vx - lx
    wy = py + D * vy - ly
    wz = pz + D * vz - lz
    nw = np.sqrt(wx * wx + wy * wy + wz * wz)
    v1 = a * nz * nz + b * nz * (ux * zx + uy * zy + uz * zz)
    v2 = a * nw * nw + b * nw * (vx * wx + vy * wy + vz * wz)
    return -v1 - g * v2


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def best_visibility(P, U, FP, phi_agent, present, LP, LV):  # pragma: no cover - compiled
    """For each landmark the best vis over present agents (f + the agent's collision sum
    phi_agent[i]) and that agent (first on ties): (M,), (M,) int."""
    m = LP.shape[0]
    best = np.full(m, -np.inf)
    arg = np.full(m, -1, dtype=np.int64)
    for j in prange(m):
        for i in range(P.shape[0]):
            if not present[i]:
                continue
            v = _f_row(FP, i, P[i, 0], P[i, 1], P[i, 2], U[i, 0], U[i, 1], U[i, 2], LP[j, 0],
                       LP[j, 1], LP[j, 2], LV[j, 0], LV[j, 1], LV[j, 2]) + phi_agent[i]
            if v > best[j]:
                best[j] = v
                arg[j] = i
    return best, arg


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def owner_visibility(P, U, FP, phi_agent, owner, LP, LV):  # pragma: no cover - compiled
    """vis of each landmark by its owner: (M,)."""
    m = LP.shape[0]
    out = np.empty(m)
    for j in prange(m):
        i = owner[j]
        out[j] = _f_row(FP, i, P[i, 0], P[i, 1], P[i, 2], U[i, 0], U[i, 1], U[i, 2], LP[j, 0],
                        LP[j, 1], LP[j, 2], LV[j, 0], LV[j, 1], LV[j, 2]) + phi_agent[i]
    return out


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def agent_sum(p, u, fp, LP, LV):  # pragma: no cover - compiled
    """sum over landmarks of f and its gradients for one pose: value, (3,), (3,)."""
    m = LP.shape[0]
    nblk = (m + BLOCK - 1) // BLOCK
    out = np.zeros((nblk, 7))
    P = p.reshape(1, 3)
    U = u.reshape(1, 3)
    FP = fp.reshape(1, fp.shape[0])
    ba = np.zeros(nblk, dtype=np.int64)
    bs = np.empty(nblk, dtype=np.int64)
    be = np.empty(nblk, dtype=np.int64)
    for k in range(nblk):
        bs[k] = k * BLOCK
        be[k] = min(m, (k + 1) * BLOCK)
    for k in prange(nblk):
        _eval_block(np.int64(k), P, U, FP, LP, LV, ba, bs, be, out)  # int64: one specialisation
    tot = np.zeros(7)
    for k in range(nblk):
        for c in range(7):
            tot[c] += out[k, c]
    return tot[0], tot[1:4].copy(), tot[4:7].copy()


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def footprint_values(p, u, fp, LP, LV, idx):  # pragma: no cover - compiled
    """f of one pose (footprint row fp) for the landmarks idx: (len(idx),)."""
    m = idx.shape[0]
    FP = fp.reshape(1, fp.shape[0])
    out = np.empty(m)
    for q in prange(m):
        j = idx[q]
        out[q] = _f_row(FP, 0, p[0], p[1], p[2], u[0], u[1], u[2], LP[j, 0], LP[j, 1],
                        LP[j, 2], LV[j, 0], LV[j, 1], LV[j, 2])
    return out


@njit(cache=True)
def group_by_owner(owner, n_agents, LP, LV, order, LPs, LVs):  # pragma: no cover - compiled
    """Landmarks in owner order (a counting sort, stable: by landmark index within an
    agent), written into order (M,) int and LPs, LVs (M, 3) (buffers reused from one
    exchange to the next: fresh ones would cost page faults each time); returns the count
    per agent (N,)."""
    m = owner.shape[0]
    count = np.zeros(n_agents, dtype=np.int64)
    for j in range(m):
        count[owner[j]] += 1
    nxt = np.zeros(n_agents, dtype=np.int64)
    for i in range(1, n_agents):
        nxt[i] = nxt[i - 1] + count[i - 1]
    for j in range(m):
        q = nxt[owner[j]]
        nxt[owner[j]] += 1
        order[q] = j
        for c in range(3):
            LPs[q, c] = LP[j, c]
            LVs[q, c] = LV[j, c]
    return count


@njit(cache=True, fastmath=FASTMATH)
def partner_gains(P, U, FP, phi_agent, cand, LP, LV, idx, need):  # pragma: no cover
    """What each candidate partner would gain from an agent's landmarks idx: per agent j
    (N,), the sum over l in idx of max(0, vis(j, l) - need[l]) where need = the owner's vis
    plus the exchange tolerance (so > 0 exactly for the landmarks an exchange with j would
    move), 0 where not cand[j]. vis(j, l) = f (agent j's footprint) + phi_agent[j]. One thread: it runs
    beside an exchange (a few thousand landmarks)."""
    n = P.shape[0]
    out = np.zeros(n)
    for j in range(n):
        if not cand[j]:
            continue
        s = 0.0
        for q in range(idx.shape[0]):
            k = idx[q]
            v = _f_row(FP, j, P[j, 0], P[j, 1], P[j, 2], U[j, 0], U[j, 1], U[j, 2], LP[k, 0],
                       LP[k, 1], LP[k, 2], LV[k, 0], LV[k, 1], LV[k, 2]) + phi_agent[j] - need[q]
            if v > 0.0:
                s += v
        out[j] = s
    return out


# A process that loads a caller from the cache before it builds a planner state (report's
# cov curve, a test) must also see the stand-alone footprint kernels first: load them now
# when they are cached. On a cold cache the first caller compiled compiles them first anyway.
if _numba.cache_is_warm(sys.modules[__name__], ("_eval_block_paper", "_eval_block_cam",
                                                "_eval_block_rect")):
    pin_footprints()
