"""Generated start layouts: valid for 1..32 agents on every bundled structure (geometry only,
no planning), seeded, and perturbed starts that stay valid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cp_helpers import ROOT
from scipy.spatial import cKDTree

from covplan.errors import InputError
from covplan.extract.extract import extract, read_structure
from covplan.io.landmarks import Landmarks
from covplan.mission import ExtractOptions, parse_mission
from covplan.plan.layouts import altitude_range, generate_agents, perturb_agents

STRUCTURES = sorted(p.name for p in (ROOT / "examples").iterdir() if p.suffix != ".py")


@pytest.fixture(scope="module")
def landmark_sets() -> dict[str, Landmarks]:
    out = {}
    for name in STRUCTURES:
        path = ROOT / "examples" / name
        ext = float(np.ptp(read_structure(path).points, axis=0).max())
        out[name] = extract(path, ExtractOptions(voxel=ext / 25, k=10)).landmarks
    return out


def mission_for(lm: Landmarks, layout: str, count: int) -> object:
    lo, hi = lm.positions.min(axis=0), lm.positions.max(axis=0)
    ext = float((hi - lo).max())
    D, rho = 0.5 * ext, 0.05 * ext
    raw = {
        "footprint": {"D": D},
        "collision": {"rho": rho, "structure": True},
        "agents": {"count": count, "layout": layout, "names": "d"},
        # the ground: the box starts a rho above the structure's foot
        "planner": {"bounds": {"min": [*(lo[:2] - 3 * D), lo[2] + rho],
                               "max": [*(hi[:2] + 3 * D), hi[2] + 2 * D]}},
    }
    return parse_mission(raw, Path("t.yaml"))


def test_every_bundled_structure_is_covered():
    assert {"cylinder.ply", "sim_cylinder.ply", "l_building.ply", "u_building.obj",
            "tower.stl", "u_scan.ply", "pier_scan.laz"} <= set(STRUCTURES)


@pytest.mark.parametrize("layout", ["ring", "shell"])
@pytest.mark.parametrize("structure", STRUCTURES)
def test_layouts_valid_for_1_to_32_agents(landmark_sets, structure, layout):
    lm = landmark_sets[structure]
    tree = cKDTree(lm.positions)
    faced = 0
    for count in range(1, 33):
        m = mission_for(lm, layout, count)
        agents = generate_agents(m, m.layout, lm, seed=3)
        rho, D = m.collision.rho, m.footprint.D
        P = np.array([a.position for a in agents])
        U = np.array([a.direction for a in agents])
        assert [a.name for a in agents] == [f"d{k + 1}" for k in range(count)]
        # >= rho apart
        if count > 1:
            d = np.linalg.norm(P[:, None] - P[None], axis=2) + np.eye(count) * 1e9
            assert d.min() >= rho, (structure, layout, count)
        # at the stand-off from the structure, so farther than rho
        dist, near = tree.query(P)
        assert (dist > rho).all()
        assert (dist >= (1.0 if layout == "ring" else 0.95) * D - 1e-9).all(), (structure, count)
        assert (dist <= 1.5 * D).all() or layout == "ring", (structure, count, dist.max())
        # inside the bounds and the altitude range
        b = m.planner.bounds
        lo, hi = np.array(b.min) - 1e-9, np.array(b.max) + 1e-9
        assert (lo <= P).all() and (hi >= P).all()
        zr = altitude_range(m, m.layout, lm)
        assert ((P[:, 2] >= zr[0] - 1e-9) & (P[:, 2] <= zr[1] + 1e-9)).all()
        # looking at the structure: at the nearest landmark
        np.testing.assert_allclose(np.linalg.norm(U, axis=1), 1.0, atol=1e-12)
        to_lm = lm.positions[near] - P
        to_lm /= np.linalg.norm(to_lm, axis=1, keepdims=True)
        assert (np.einsum("ij,ij->i", U, to_lm) > 1 - 1e-9).all()
        faced += int((np.einsum("ij,ij->i", lm.normals[near], -to_lm) > 0).sum())
    # and its surface faces the camera, for nearly every start (a scan's normals are noisy at
    # edges, where the nearest landmark can be one of the other face)
    assert faced >= 0.9 * sum(range(1, 33)), (structure, layout, faced)


def test_layouts_are_seeded(landmark_sets):
    lm = landmark_sets["u_building.obj"]
    for layout in ("ring", "shell"):
        m = mission_for(lm, layout, 8)
        a = generate_agents(m, m.layout, lm, seed=1)
        assert a == generate_agents(m, m.layout, lm, seed=1)
        assert a != generate_agents(m, m.layout, lm, seed=2)


def test_a_fleet_that_does_not_fit_names_the_keys(landmark_sets):
    lm = landmark_sets["sim_cylinder.ply"]
    raw = {"footprint": {"D": 1.0}, "collision": {"rho": 0.9},
           "agents": {"count": 40, "layout": "ring", "altitude": [1.0, 1.0]}}
    m = parse_mission(raw, Path("t.yaml"))
    with pytest.raises(InputError, match=r"40 agents do not fit a ring layout.*collision.rho"):
        generate_agents(m, m.layout, lm, seed=0)


def test_perturbed_starts_stay_valid_and_run_0_is_the_mission(landmark_sets):
    lm = landmark_sets["sim_cylinder.ply"]
    raw = {"footprint": {"D": 2.5}, "collision": {"rho": 0.5},
           "agents": [{"name": "a", "position": [-1.5, -1.5, 0.5]},
                      {"name": "b", "position": [-1.5, 1.5, 1.0]},
                      {"name": "c", "position": [1.5, 1.5, 0.5]}],
           "planner": {"bounds": {"min": [-10, -10, 0.5], "max": [10, 10, 10]}}}
    m = parse_mission(raw, Path("t.yaml"))
    assert perturb_agents(m, lm, seed=0, run=0) == m
    tree = cKDTree(lm.positions)
    moved = 0
    for run in range(1, 20):
        p = perturb_agents(m, lm, seed=0, run=run)
        assert p == perturb_agents(m, lm, seed=0, run=run)
        P = np.array([a.position for a in p.agents])
        assert (tree.query(P)[0] > 0.5).all()
        assert (P[:, 2] >= 0.5).all()
        d = np.linalg.norm(P[:, None] - P[None], axis=2) + np.eye(3) * 1e9
        assert d.min() >= 0.5
        shift = np.linalg.norm(P - np.array([a.position for a in m.agents]), axis=1)
        assert (shift <= 0.5 * 2.5 + 1e-9).all()
        moved += int((shift > 1e-6).sum())
    assert moved >= 40  # nearly every draw moves every start
