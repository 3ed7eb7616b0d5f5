"""The coverage model: analytic gradients, the single-landmark optimum, kernels == reference."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from covplan.plan import kernels
from covplan.plan.model import FootprintParams, agent_cov, footprint, footprint_grad, phi, phi_grad

FOOTPRINTS = [FootprintParams(2.5, 0.515, 0.485, 1.0), FootprintParams(1.3, 0.515, 0.485, 0.5),
              FootprintParams(5.0, 1.0, 0.0, 0.0), FootprintParams(0.7, 0.9, 0.6, 3.0)]
fp_st = st.sampled_from(FOOTPRINTS)


def unit(v):
    return v / np.linalg.norm(v)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), fp_st)
def test_gradients_match_finite_differences(seed, fp):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=3) * 3
    u = unit(rng.normal(size=3))
    P = rng.normal(size=(5, 3)) * 2
    V = np.array([unit(v) for v in rng.normal(size=(5, 3))])
    f, gp, gu = footprint_grad(p, u, P, V, fp)
    h = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        np.testing.assert_allclose((footprint(p + e, u, P, V, fp) - footprint(p - e, u, P, V, fp))
                                   / (2 * h), gp[:, k], rtol=1e-5, atol=1e-5)
        # the ambient u-gradient: u is a free vector in (15)
        np.testing.assert_allclose((footprint(p, u + e, P, V, fp) - footprint(p, u - e, P, V, fp))
                                   / (2 * h), gu[:, k], rtol=1e-5, atol=1e-5)
    assert (f <= 1e-12).all()


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_collision_gradient_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    rho = 1.0
    p = rng.normal(size=3)
    B = p + rng.normal(size=(6, 3)) * 0.6
    h = 1e-7
    g = phi_grad(p, B, rho)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (phi(p + e, B, rho).sum() - phi(p - e, B, rho).sum()) / (2 * h)
        assert abs(fd - g[k]) <= 1e-4 * (1 + abs(g[k]))
    assert (phi(p, B, rho) <= 0).all()


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), fp_st)
def test_single_landmark_optimum(seed, fp):
    """f = 0 exactly at p = p_l + D n, u = -n, and f < 0 at every other pose tried."""
    rng = np.random.default_rng(seed)
    n = unit(rng.normal(size=3))
    pl = rng.normal(size=3)
    P, V = pl[None], -n[None]
    best = footprint(pl + fp.D * n, -n, P, V, fp)[0]
    assert abs(best) < 1e-12
    for _ in range(20):
        p = pl + fp.D * n + rng.normal(size=3) * 0.3
        u = unit(-n + rng.normal(size=3) * 0.3)
        assert footprint(p, u, P, V, fp)[0] < best


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([3000, 3 * kernels.PARALLEL_MIN_LANDMARKS]))
def test_kernel_sums_equal_the_reference(seed, m):
    """Below and above the size from which the block sums run on threads."""
    rng = np.random.default_rng(seed)
    n_agents = 3
    LP = rng.normal(size=(m, 3)) * 3
    LV = np.array([unit(v) for v in rng.normal(size=(m, 3))])
    owner = np.sort(rng.integers(0, n_agents, size=m))
    P = rng.normal(size=(n_agents, 3)) * 4
    U = np.array([unit(v) for v in rng.normal(size=(n_agents, 3))])
    fps = [FOOTPRINTS[k % len(FOOTPRINTS)] for k in range(n_agents)]
    FP = np.array([f.as_array() for f in fps])
    ba, bs, be = [], [], []
    for i in range(n_agents):
        idx = np.flatnonzero(owner == i)
        for s in range(idx[0], idx[-1] + 1, kernels.BLOCK):
            ba.append(i)
            bs.append(s)
            be.append(min(s + kernels.BLOCK, idx[-1] + 1))
    args = (P, U, FP, LP, LV, np.array(ba), np.array(bs), np.array(be), np.ones(n_agents, bool))
    acc = kernels.reduce_blocks(kernels.eval_blocks(*args), np.array(ba), n_agents)
    for i in range(n_agents):
        sel = owner == i
        val, gp, gu = agent_cov(P[i], U[i], fps[i], LP[sel], LV[sel], np.zeros((0, 3)), 0.0)
        np.testing.assert_allclose(acc[i, 0], val, rtol=1e-10)
        np.testing.assert_allclose(acc[i, 1:4], gp, rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(acc[i, 4:7], gu, rtol=1e-9, atol=1e-8)


def test_static_collision_index_matches_brute_force():
    from covplan.plan.planner import _body_index

    rng = np.random.default_rng(1)
    B = rng.uniform(-3, 3, size=(2000, 3))
    rho = 0.7
    idx = _body_index(B, rho)
    for p in rng.uniform(-4, 4, size=(50, 3)):
        val, g0, g1, g2 = kernels.collision_static(p, rho, B, *idx)
        np.testing.assert_allclose(val, phi(p, B, rho).sum(), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose([g0, g1, g2], phi_grad(p, B, rho), rtol=1e-9, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), fp_st)
def test_compiled_visibility_kernels_equal_the_reference(seed, fp):
    rng = np.random.default_rng(seed)
    LP = rng.normal(size=(500, 3)) * 3
    LV = np.array([unit(v) for v in rng.normal(size=(500, 3))])
    P = rng.normal(size=(3, 3)) * 4
    U = np.array([unit(v) for v in rng.normal(size=(3, 3))])
    FP = np.tile(fp.as_array(), (3, 1))
    phis = rng.uniform(-1, 0, 3)
    ref = np.stack([footprint(P[i], U[i], LP, LV, fp) + phis[i] for i in range(3)])
    np.testing.assert_allclose(kernels.footprint_values(P[0], U[0], FP[0], LP, LV, np.arange(500)),
                               ref[0] - phis[0],
                               rtol=1e-10, atol=1e-10)
    present = np.array([True, False, True])
    best, arg = kernels.best_visibility(P, U, FP, phis, present, LP, LV)
    ref2 = ref.copy()
    ref2[1] = -np.inf
    np.testing.assert_allclose(best, ref2.max(axis=0), rtol=1e-10)
    assert (arg == ref2.argmax(axis=0)).mean() > 0.999  # ties within rounding may differ
    owner = rng.choice([0, 2], size=500)
    np.testing.assert_allclose(kernels.owner_visibility(P, U, FP, phis, owner, LP, LV),
                               ref[owner, np.arange(500)], rtol=1e-10)
    val, gp, gu = kernels.agent_sum(P[0], U[0], FP[0], LP, LV)
    f, g1, g2 = footprint_grad(P[0], U[0], LP, LV, fp)
    np.testing.assert_allclose([val, *gp, *gu], [f.sum(), *g1.sum(0), *g2.sum(0)], rtol=1e-9,
                               atol=1e-8)
