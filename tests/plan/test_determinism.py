"""The same input and seed give the same plan, bitwise: whatever the thread count, and
whatever compiled kernel a process happened to load first (kernels.pin_footprints)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from covplan.io.landmarks import Landmarks
from covplan.mission import parse_mission
from covplan.plan import _numba, kernels, planner

ROOT = Path(__file__).resolve().parents[2]

# Blocks of a camera, a rectangular camera and the paper's footprint, evaluated by the root
# kernel eval_blocks; with FIRST=1 the process first calls the stand-alone footprint kernels
# (which a process that compiles the kernels loads before their callers). Prints a digest.
PROBE = """
import hashlib, os, sys
import numpy as np
from covplan.plan import kernels
from covplan.plan.model import FootprintParams
rng = np.random.default_rng(1)
m, n = 6000, 8
LP = rng.normal(size=(m, 3)) * 5
LV = rng.normal(size=(m, 3)); LV /= np.linalg.norm(LV, axis=1, keepdims=True)
P = rng.normal(size=(n, 3)) * 8
U = rng.normal(size=(n, 3)); U /= np.linalg.norm(U, axis=1, keepdims=True)
ba = np.repeat(np.arange(n), 1).astype(np.int64)
bs = np.arange(0, m, m // n).astype(np.int64); be = bs + m // n
fps = [FootprintParams(5.0),
       FootprintParams(5.0, model="camera", near=2.5, far=7.5, transition=0.5),
       FootprintParams(5.0, model="camera", near=2.5, far=7.5, transition=0.5, fov_v_deg=60.0)]
h = hashlib.sha1()
for fp, f in zip(fps, (kernels._eval_block_paper, kernels._eval_block_cam,
                       kernels._eval_block_rect)):
    FP = np.tile(fp.as_array(), (n, 1))
    if os.environ.get("FIRST") == "1":
        f(0, P, U, FP, LP, LV, ba, bs, be, np.zeros((n, 7)))
    h.update(kernels.eval_blocks(P, U, FP, LP, LV, ba, bs, be, np.ones(n, bool)).tobytes())
print(h.hexdigest())
"""


def _probe(first: bool) -> str:
    env = dict(os.environ, PYTHONPATH=str(ROOT), FIRST="1" if first else "0")
    r = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                       timeout=600, check=False)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_the_landmark_sums_do_not_depend_on_which_kernel_a_process_loaded_first():
    """Without the pin, a caller's own copy of a footprint kernel and the stand-alone one
    differ in the last bits, and a process used whichever it loaded first: a cold cache gave
    other plans than a warm one."""
    assert _probe(first=False) == _probe(first=True)


def _camera_mission(duration: float):
    starts = [((6.0, 0.0, 1.0), (-1, 0, 0)), ((-5.0, 2.0, -1.0), (1, 0, 0)),
              ((0.0, -6.0, 2.0), (0, 1, 0))]
    raw = {"name": "t", "footprint": {"model": "camera", "D": 3.0}, "collision": {"rho": 0.5},
           "agents": [{"name": f"a{i}", "position": list(p), "direction": list(d)}
                      for i, (p, d) in enumerate(starts)],
           "planner": {"duration": duration, "exchange": {"min_interval": 0.5,
                                                          "max_interval": 2.0}}}
    return parse_mission(raw, Path("/virtual/t.yaml"))


def _sphere(n: int, r: float) -> Landmarks:
    rng = np.random.default_rng(3)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return Landmarks(v * r, v)


def test_a_camera_plan_is_bitwise_the_same_on_one_thread_and_on_all(monkeypatch):
    """Enough landmarks for the threaded kernel path (PARALLEL_MIN_LANDMARKS), planned once
    on one thread and once with the pacer switching between one thread and all."""
    lm = _sphere(3 * kernels.PARALLEL_MIN_LANDMARKS, 2.0)
    m = _camera_mission(4.0)
    monkeypatch.setattr(_numba, "max_threads", lambda: 1)
    one = planner.plan(m, lm)
    monkeypatch.setattr(_numba, "max_threads", lambda: 2)
    monkeypatch.setattr(planner, "SERIAL_BELOW", 0)
    monkeypatch.setattr(planner._Pacer, "PROBE_EVERY", 3)
    monkeypatch.setattr(planner, "CALL_SECONDS", 1e-3)  # many calls: many switches
    both = planner.plan(m, lm)
    assert one.steps == both.steps and len(one.exchanges) == len(both.exchanges)
    for a, b in ((one.positions, both.positions), (one.directions, both.directions),
                 (one.owner, both.owner), (one.covs, both.covs), (one.path_P, both.path_P),
                 (one.cov_agents, both.cov_agents)):
        assert a.tobytes() == b.tobytes()
