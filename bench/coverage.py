"""Benchmark coverage quality: the audit's seen share for each footprint and fleet size, beside
a greedy set cover with the same camera rule.

    python bench/coverage.py [MISSION ...] [--agents 4,8,16,24,32] [--seed 0] [--duration S]
                             [--candidates 1500] [--skip-cover-start]

MISSION: missions to compare (default missions/u_building.yaml, the paper footprint, and
missions/u_building_camera.yaml, the same building, D, camera and gimbal with
``footprint.model: camera`` and its exchange tolerance). For every mission and fleet size:
the mission with a generated ``ring`` of that many agents (the sweep's
fleet, seed --seed, stand-off = footprint.D), planned to convergence or the time limit, then
audited as ``covplan report`` / ``covplan sweep`` do (field of view, band, facing, ray casts
against the structure's mesh): the share of landmarks seen by their owner and by any agent,
whether the plan was certified, the median stand-off of the agents from their landmarks, and
the sum of (15) over every landmark at its owner's final pose (the paper's measure, so the
two footprints' plans are compared on the same number: what the camera footprint costs in
Cov terms). A second table sets the two plans of each fleet size side by side on both
measures: the sum of (15) and the sum of the camera footprint (of the camera mission), each
at the owners' final poses without the collision term.

Set cover: candidate viewpoints at D out along the normals of --candidates landmarks (evenly
spread), looking back along the inward normal (pitch clamped to the camera's limits), kept
farther than rho from the structure and inside planner.bounds; the audit's seen set of each,
then greedy: the viewpoint that adds most unseen landmarks, until 95 %. Prints how many
viewpoints reach 50/75/90/95 %. Then (unless --skip-cover-start) both footprints are planned
from the set cover's 90 % viewpoints as starts and audited.

Wall times are of each whole plan (setup, integration, exchanges, certificate) in this
process, kernels loaded first. Figures only: nothing is asserted.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from covplan.extract.extract import extract  # noqa: E402
from covplan.io.landmarks import Landmarks  # noqa: E402
from covplan.mission import Agent, Mission, load_mission  # noqa: E402
from covplan.plan.model import FootprintParams, footprint  # noqa: E402
from covplan.plan.planner import PlanResult, footprint_params, plan, warm_up  # noqa: E402
from covplan.report.audit import audit_camera, camera_directions, seen_mask  # noqa: E402
from covplan.sweep.sweep import (  # noqa: E402
    audit_surface,
    audit_tolerance,
    fleet_mission,
    seen_shares,
)

SHARES = (0.5, 0.75, 0.9, 0.95)


def paper_sum(r: PlanResult, m: Mission, lm: Landmarks) -> float:
    """sum over landmarks of (15) at the owner's final pose (no collision term)."""
    fp = FootprintParams(m.footprint.D, m.footprint.alpha, m.footprint.beta, m.footprint.gamma)
    return footprint_sum(r, fp, lm)


def footprint_sum(r: PlanResult, fp: FootprintParams, lm: Landmarks) -> float:
    """sum over landmarks of the footprint fp at the owner's final pose (no collision term)."""
    tot = 0.0
    for i in range(len(r.names)):
        sel = r.owner == i
        if sel.any():
            tot += float(footprint(r.positions[i], r.directions[i], lm.positions[sel],
                                   lm.view_directions[sel], fp).sum())
    return tot


def audit_row(label: str, m: Mission, lm: Landmarks, surface, r: PlanResult, wall: float,
              cam_fp: FootprintParams | None = None) -> dict:
    by_owner, by_any = seen_shares(r, m, lm, surface)
    med = [float(np.median(np.linalg.norm(lm.positions[r.owner == i] - r.positions[i], axis=1)))
           for i in range(len(r.names)) if (r.owner == i).any()]
    return {"label": label, "agents": len(r.names), "owner": by_owner.mean(),
            "any": by_any.mean(), "certified": r.converged, "t_end": r.t_end, "wall": wall,
            "standoff": float(np.median(med)), "cov": r.total, "paper_sum": paper_sum(r, m, lm),
            "cam_sum": np.nan if cam_fp is None else footprint_sum(r, cam_fp, lm)}


def run(m: Mission, lm: Landmarks, surface, label: str, duration: float | None, seed: int,
        cam_fp: FootprintParams | None = None) -> dict:
    t = time.perf_counter()
    r = plan(m, lm, seed=seed, duration=duration)
    return audit_row(label, m, lm, surface, r, time.perf_counter() - t, cam_fp)


def cost_table(rows: list[dict]) -> None:
    """The paper-footprint and camera-footprint plans of each fleet size on both measures."""
    by = {(r["label"], r["agents"]): r for r in rows}
    sizes = sorted({n for (lab, n) in by if ("paper", n) in by and ("camera", n) in by})
    if not sizes:
        return
    print()
    print("what the camera footprint costs in Cov terms (sums at the owners' final poses, no "
          "collision term; 'camera' = the camera mission's footprint):")
    print("| agents | sum of (15), paper plan | sum of (15), camera plan | camera plan vs "
          "paper plan on (15) | camera footprint, paper plan | camera footprint, camera plan |")
    print("|---|---|---|---|---|---|")
    for n in sizes:
        p, c = by["paper", n], by["camera", n]
        print(f"| {n} | {p['paper_sum']:.5g} | {c['paper_sum']:.5g} | "
              f"{100 * (c['paper_sum'] - p['paper_sum']) / abs(p['paper_sum']):+.1f} % | "
              f"{p['cam_sum']:.5g} | {c['cam_sum']:.5g} |", flush=True)


def set_cover(m: Mission, lm: Landmarks, surface, candidates: int
              ) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[float]]:
    """Greedy set cover with the audit's camera: the chosen viewpoints (p, u) in order and
    the share seen after each."""
    D = m.footprint.D
    cam = audit_camera(m.camera, D)
    tol = audit_tolerance(lm, surface)
    step = max(1, len(lm) // candidates)
    idx = np.arange(0, len(lm), step)
    P = lm.positions[idx] + D * lm.normals[idx]
    U = camera_directions(-lm.normals[idx], *m.camera.pitch_rad())
    keep = cKDTree(lm.positions).query(P)[0] > m.collision.rho
    b = m.planner.bounds
    if b is not None:
        lo, hi = np.array(b.min), np.array(b.max)
        keep &= ((lo <= P) & (hi >= P)).all(axis=1)
    P, U = P[keep], U[keep]
    sets = [seen_mask(P[k], U[k], lm.positions, lm.normals, cam, surface, tol)[0]
            for k in range(len(P))]
    S = np.array(sets)
    covered = np.zeros(len(lm), dtype=bool)
    chosen, shares = [], []
    while covered.mean() < SHARES[-1]:
        gain = (S & ~covered).sum(axis=1)
        k = int(np.argmax(gain))
        if gain[k] == 0:
            break
        covered |= S[k]
        chosen.append((P[k], U[k]))
        shares.append(float(covered.mean()))
    return chosen, shares


def cover_start(m: Mission, views: list[tuple[np.ndarray, np.ndarray]]) -> Mission:
    """The mission with one agent at each viewpoint (the mission's footprint and camera)."""
    agents = tuple(Agent(f"v{k + 1}", tuple(float(x) for x in p), tuple(float(x) for x in u),  # type: ignore[arg-type]
                         m.footprint, m.camera) for k, (p, u) in enumerate(views))
    return dataclasses.replace(m, agents=agents, layout=None)


def header() -> None:
    print("| footprint | agents | seen by owner | seen by any | certified | t_end (s) | "
          "median stand-off (m) | Cov (own footprint) | sum of (15) | wall (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|")


def row(r: dict) -> None:
    print(f"| {r['label']} | {r['agents']} | {100 * r['owner']:.1f} % | "
          f"{100 * r['any']:.1f} % | {'yes' if r['certified'] else 'no'} | "
          f"{r['t_end']:.0f} | {r['standoff']:.2f} | {r['cov']:.5g} | "
          f"{r['paper_sum']:.5g} | {r['wall']:.0f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("missions", nargs="*", default=[str(ROOT / "missions/u_building.yaml"),
                                                    str(ROOT / "missions/u_building_camera.yaml")])
    ap.add_argument("--agents", default="4,8,16,24,32")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated s per plan (default: planner.duration)")
    ap.add_argument("--candidates", type=int, default=1500)
    ap.add_argument("--skip-cover-start", action="store_true")
    a = ap.parse_args()
    missions = [load_mission(x) for x in a.missions]
    base = missions[0]
    lm = extract(base.structure.path, base.structure.options).landmarks
    surface = audit_surface(base, lm)
    warm_up()
    counts = [int(x) for x in a.agents.split(",")]
    for m in missions:
        print(f"{m.source.name}: footprint {m.footprint.model}, D = {m.footprint.D:g} m, camera "
              f"{audit_camera(m.camera, m.footprint.D)}, pitch {m.camera.pitch}, exchange "
              f"{m.planner.exchange.partner} min_gain {m.planner.exchange.min_gain:g}")
    print(f"{len(lm)} landmarks, ring starts seed {a.seed}; whole plan wall times")
    cams = [m for m in missions if m.footprint.model == "camera"]
    cam_fp = footprint_params(cams[-1].footprint, cams[-1].camera) if cams else None
    header()
    rows = []
    for m in missions:
        for n in counts:
            fm = fleet_mission(m, lm, n, m.footprint.D, a.seed, True)
            rows.append(run(fm, lm, surface, m.footprint.model, a.duration, a.seed, cam_fp))
            row(rows[-1])
    cost_table(rows)
    print()
    t = time.perf_counter()
    views, shares = set_cover(base, lm, surface, a.candidates)
    print(f"greedy set cover ({len(views)} viewpoints to {100 * shares[-1]:.1f} %, "
          f"{time.perf_counter() - t:.0f} s):")
    print("| share | " + " | ".join(f"{100 * s:g} %" for s in SHARES) + " |")
    print("|---|" + "---|" * len(SHARES))
    need = [next((k + 1 for k, v in enumerate(shares) if v >= s), None) for s in SHARES]
    print("| viewpoints | " + " | ".join(str(x) if x else "-" for x in need) + " |")
    if a.skip_cover_start or need[2] is None:
        return
    print()
    print(f"planned from the set cover's {need[2]} viewpoints for 90 % "
          f"({100 * shares[need[2] - 1]:.1f} % seen there):")
    header()
    for m in missions:
        row(run(cover_start(m, views[:need[2]]), lm, surface, m.footprint.model, a.duration,
                a.seed, cam_fp))


if __name__ == "__main__":
    main()
