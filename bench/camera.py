"""Benchmark the camera a drone really has: Cov and seen-by-owner share per camera model.

    python bench/camera.py [--only NAME ...]

For missions/paper_sim.yaml, missions/frost_lab.yaml, missions/u_building.yaml and a
courtyard building (a square ring round a 6 x 6 m court with a 1 m gate, built here),
plans each mission with every agent's camera

    free     no pitch limits (the paper's simulation)
    gimbal   pitch in [-90, 30] deg
    fixed    pitch 0 deg (a level camera that only yaws)

and planner.line_of_sight off and on, and prints: total Cov, whether the run converged
(certified), the share of landmarks seen by their owner at the final poses (the report's
audit: field of view, distance band [0.5 D, 1.5 D], facing, unoccluded by the structure
mesh, with the direction the camera can take), the landmarks out of their owner's sight
(line of sight on; computed the same way for off) and the share in sight of their owner,
and the plan's wall time (one run, whole plan() call). Start
directions are put on the camera's limits (same heading) where the mission's are not.
Figures only: nothing is asserted.
"""

from __future__ import annotations

import argparse
import copy
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from covplan.extract.extract import extract  # noqa: E402
from covplan.io.surface import Sight, sight_tolerance, structure_surface  # noqa: E402
from covplan.mission import parse_mission  # noqa: E402
from covplan.plan.planner import plan  # noqa: E402
from covplan.report.audit import Camera, camera_directions, seen_mask  # noqa: E402

CAMERAS = {"free": None, "gimbal": [-90.0, 30.0], "fixed": 0.0}


def courtyard(folder: Path) -> Path:
    """A 12 x 12 m, 4 m tall square ring round a 6 x 6 m court with a 1 m gate (south), as
    an OBJ, and a mission around it: four agents outside, one above the court."""
    spec = __import__("importlib.util").util.spec_from_file_location(
        "make_examples", ROOT / "examples" / "make_examples.py")
    mx = __import__("importlib.util").util.module_from_spec(spec)
    spec.loader.exec_module(mx)
    poly = np.array([[-6, -6], [-0.5, -6], [-0.5, -3], [-3, -3], [-3, 3], [3, 3], [3, -3],
                     [0.5, -3], [0.5, -6], [6, -6], [6, 6], [-6, 6]], float)
    v, f = mx.prism(poly, 0.0, 4.0)
    mesh = folder / "courtyard.obj"
    mx.write_obj(mesh, v, f)
    raw = {"name": "courtyard", "structure": {"path": str(mesh), "voxel": 0.5, "k": 10},
           "footprint": {"D": 3.0}, "collision": {"rho": 1.0, "structure": True},
           "agents": [{"name": "c1", "position": [-10, -10, 2.5], "direction": [1, 1, 0]},
                      {"name": "c2", "position": [10, -10, 2.5], "direction": [-1, 1, 0]},
                      {"name": "c3", "position": [10, 10, 2.5], "direction": [-1, -1, 0]},
                      {"name": "c4", "position": [-10, 10, 2.5], "direction": [1, -1, 0]},
                      {"name": "c5", "position": [0, 0, 9], "direction": [0, 1, -0.5]}],
           "planner": {"duration": 200.0, "dt": 0.02, "max_speed": 2.0,
                       "bounds": {"min": [-30, -30, 1.5], "max": [30, 30, 20]},
                       "exchange": {"speed_below": 0.1, "min_interval": 2.0,
                                    "max_interval": 10.0}}}
    path = folder / "courtyard.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def with_camera(raw: dict, pitch: object, los: bool) -> dict:
    raw = copy.deepcopy(raw)
    raw.setdefault("camera", {})
    raw["camera"] = {**(raw["camera"] or {}), "pitch": pitch}
    raw.setdefault("planner", {})["line_of_sight"] = los
    if pitch is not None:
        lo, hi = (pitch, pitch) if not isinstance(pitch, list) else pitch
        for a in raw["agents"]:
            d = np.array(a.get("direction", [1, 0, 0]), float)
            d /= np.linalg.norm(d)
            th = np.clip(np.degrees(np.arcsin(d[2])), lo, hi)
            yaw = np.arctan2(d[1], d[0])
            a["direction"] = [float(np.cos(np.radians(th)) * np.cos(yaw)),
                              float(np.cos(np.radians(th)) * np.sin(yaw)),
                              float(np.sin(np.radians(th)))]
    return raw


def seen_by_owner(m, lm, r, surface) -> float:  # type: ignore[no-untyped-def]
    """The audit's share: landmarks seen by their owner from the final poses."""
    tol = sight_tolerance(lm)
    seen = np.zeros(len(lm), dtype=bool)
    for i, a in enumerate(m.agents):
        if not r.present[i]:
            continue
        c = a.camera
        rng = c.range if c.range is not None else (0.5 * a.footprint.D, 1.5 * a.footprint.D)
        lo, hi = c.pitch_rad()
        u = camera_directions(r.directions[i][None], lo, hi)[0]
        s, _ = seen_mask(r.positions[i], u, lm.positions, lm.normals, Camera(c.fov_deg, *rng),
                         surface, tol)
        seen |= s & (r.owner == i)
    return float(seen.mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", help="mission names to run (default all)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="covplan-bench-camera-"))
    missions = {n: ROOT / "missions" / f"{n}.yaml" for n in ("paper_sim", "frost_lab",
                                                              "u_building")}
    missions["courtyard"] = courtyard(tmp)
    print(f"{'mission':11} {'camera':7} {'los':4} {'Cov':>12} {'conv':5} {'seen_own':>8} "
          f"{'blocked':>8} {'in_sight':>8} {'t_end s':>8} {'wall s':>7}")
    for name, path in missions.items():
        if args.only and name not in args.only:
            continue
        base = yaml.safe_load(path.read_text())
        if base.get("structure"):
            sp = Path(base["structure"]["path"])
            base["structure"]["path"] = str(sp if sp.is_absolute() else path.parent / sp)
        m0 = parse_mission(base, path)
        lm = extract(m0.structure.path, m0.structure.options).landmarks
        surface = structure_surface(m0.structure.path, lm)
        for cam, pitch in CAMERAS.items():
            for los in (False, True):
                m = parse_mission(with_camera(base, pitch, los), path)
                t0 = time.perf_counter()
                r = plan(m, lm, surface=surface)
                wall = time.perf_counter() - t0
                share = seen_by_owner(m, lm, r, surface)
                blocked = int(r.blocked.sum()) if r.blocked is not None else \
                    _blocked(lm, r, surface)
                print(f"{name:11} {cam:7} {'on' if los else 'off':4} {r.total:12.6g} "
                      f"{'yes' if r.converged else 'no':5} {share:8.1%} {blocked:8d} "
                      f"{1 - blocked / len(lm):8.1%} "
                      f"{r.t_end:8.1f} {wall:7.1f}", flush=True)


def _blocked(lm, r, surface) -> int:  # type: ignore[no-untyped-def]
    """Landmarks out of their owner's sight at the end (computed for line of sight off)."""
    s = Sight(surface, lm.positions, lm.normals, sight_tolerance(lm))
    return int(sum((~s.in_sight(r.positions[i], np.flatnonzero(r.owner == i))).sum()
                   for i in np.flatnonzero(r.present)))


if __name__ == "__main__":
    main()
