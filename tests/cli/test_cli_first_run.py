"""The first run's compile (covplan.plan._numba, run by `plan`, `run` and `sweep` through
covplan.cli.plan.compile_planner): how the kernels are dealt to the compile processes, one
specialisation per argument types, and the one-line estimate. Nothing here compiles the
planner's kernels (the bench, bench/first_run.py, times that)."""

from __future__ import annotations

import numpy as np

from covplan.plan import _numba, kernels


def test_every_root_kernel_is_compiled_in_exactly_one_share():
    roots = _numba.root_kernels(kernels)
    assert {"advance", "agent_sum", "best_visibility", "owner_visibility"} <= set(roots)
    for count in (1, 2, 3):
        dealt = _numba.shares(kernels, count)
        assert sorted(n for share in dealt for n in share) == sorted(roots)


def test_a_share_waits_only_for_what_an_earlier_share_compiles():
    """agent_sum calls _eval_block, which advance (share 0) compiles with the three
    footprints' block kernels: share 1 compiles agent_sum after those are in the cache, and
    its roots that need nothing of share 0 first; inlined kernels are never waited for."""
    ds = _numba._dispatchers(kernels)
    dealt = _numba.shares(kernels, 2)
    assert dealt[0] == ["advance"]
    for k, share in enumerate(dealt):
        waiting = [bool(_numba.waits(kernels, dealt, k, n)) for n in share]
        assert waiting == sorted(waiting)  # the waiting roots last
        for n in share:
            for w in _numba.waits(kernels, dealt, k, n):
                assert ds[w].targetoptions.get("inline") != "always"
                assert any(w in _numba._closure(ds, r) for j in range(k) for r in dealt[j])
        if k == 0:
            assert not any(waiting)
    assert {"_eval_block", "_eval_block_rect", "_eval_block_cam"} <= _numba.waits(
        kernels, dealt, 1, "agent_sum")
    assert not _numba.waits(kernels, dealt, 1, "best_visibility")


@_numba.njit()
def _pick(x, i):  # pragma: no cover - compiled
    return x[i]


@_numba.njit()
def _two_picks(x):  # pragma: no cover - compiled
    return _pick(x, 0) + _pick(x, np.int64(2))


def test_a_constant_argument_compiles_no_second_specialisation():
    """A kernel called with a literal (_f_row(FP, 0, ...) in footprint_values) and with a
    variable compiles once, for int64, not once more for Literal[int](0)."""
    assert _two_picks(np.array([1.0, 2.0, 4.0])) == 5.0
    assert len(_pick.signatures) == 1
    assert str(_pick.signatures[0][1]) == "int64"


def test_the_estimate_scales_with_the_share_and_the_load(monkeypatch):
    monkeypatch.setattr(_numba.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(_numba.os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    one, two = _numba.compile_estimate(1), _numba.compile_estimate(2)
    assert one == 5 * round(_numba.COMPILE_SECONDS / 5)
    assert two == 5 * round(_numba.COMPILE_SECONDS * _numba.LARGEST_SHARE / 5) and two < one
    monkeypatch.setattr(_numba.os, "getloadavg", lambda: (4.0, 0.0, 0.0))  # 3 times as slow
    assert _numba.compile_estimate(2) == 5 * round(3 * _numba.COMPILE_SECONDS *
                                                   _numba.LARGEST_SHARE / 5)


@_numba.njit(inline=_numba.InlineInto("_into_here"))
def _bump(x):  # pragma: no cover - compiled
    return x + 1.0


@_numba.njit()
def _into_here(x):  # pragma: no cover - compiled
    return _bump(x)


@_numba.njit()
def _called_here(x):  # pragma: no cover - compiled
    return _bump(x)


def test_a_kernel_is_inlined_into_the_named_callers_only():
    """_f_row is inlined into footprint_values and partner_gains (their numbers stay those
    of the inlined code) and compiled once for the others."""
    assert _into_here(1.0) == 2.0
    assert _bump.signatures == []  # inlined: nothing compiled on its own
    assert _called_here(1.0) == 2.0
    assert len(_bump.signatures) == 1
    opt = kernels._f_row.targetoptions["inline"]
    assert isinstance(opt, _numba.InlineInto)
    assert opt.callers == {"footprint_values", "partner_gains"}
