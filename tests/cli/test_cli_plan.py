"""`covplan plan` end to end: outputs, determinism, an outside check of Cov, bad input."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import yaml
from cp_helpers import ROOT, golden_table, golden_text
from cp_helpers import make_examples as mx
from typer.testing import CliRunner

from covplan.cli import app
from covplan.io.folders import MARKER, folder_kind
from covplan.io.landmarks import Landmarks, read_landmarks, write_landmarks
from covplan.plan.model import FootprintParams, total_cov

runner = CliRunner()
FILES = ["plan.yaml", "paths.csv", "coverage.csv", "exchanges.csv", "changes.csv",
         "assignment.csv", "landmarks.ply"]


@pytest.fixture(scope="module")
def paper_plan(tmp_path_factory):
    out = tmp_path_factory.mktemp("p") / "plan"
    r = runner.invoke(app, ["plan", str(ROOT / "missions/paper_sim.yaml"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    return out, r.output


def test_plan_writes_every_file_and_converges(paper_plan):
    out, text = paper_plan
    assert sorted(p.name for p in out.iterdir()) == sorted([*FILES, MARKER])
    assert folder_kind(out) == "plan"
    doc = yaml.safe_load((out / "plan.yaml").read_text())
    assert doc["converged"] is True and doc["voronoi"]["passed"] is True
    assert doc["voronoi"]["max_vis_gap"] <= doc["voronoi"]["min_gain"]
    assert "converged" in text and "uav4" in text
    with open(out / "paths.csv") as fh:
        assert next(csv.reader(fh)) == ["agent", "t", "x", "y", "z", "ux", "uy", "uz"]
    with open(out / "coverage.csv") as fh:
        assert next(csv.reader(fh)) == ["t", "total", "uav1", "uav2", "uav3", "uav4"]


def test_outside_checker_recomputes_cov_from_the_folder(paper_plan):
    out, _ = paper_plan
    doc = yaml.safe_load((out / "plan.yaml").read_text())
    lm = read_landmarks(out / "landmarks.ply")
    names = [a["name"] for a in doc["agents"]]
    with open(out / "assignment.csv") as fh:
        rows = list(csv.reader(fh))[1:]
    owner = np.array([names.index(a) for _, a in rows])
    P = np.array([a["position"] for a in doc["agents"]])
    U = np.array([a["direction"] for a in doc["agents"]])
    fp = FootprintParams(**doc["parameters"]["footprint"])
    rho = doc["parameters"]["collision"]["rho"]
    bodies = [np.delete(P, i, axis=0) for i in range(len(P))]
    total, covs = total_cov(P, U, [fp] * len(P), lm.positions, lm.view_directions, owner, bodies,
                            rho)
    np.testing.assert_allclose(total, doc["total_cov"], rtol=1e-6)
    np.testing.assert_allclose(covs, [a["cov"] for a in doc["agents"]], rtol=1e-6)
    assert [a["landmarks"] for a in doc["agents"]] == np.bincount(owner).tolist()


def test_rerun_is_byte_identical(paper_plan, tmp_path):
    out, _ = paper_plan
    again = tmp_path / "again"
    r = runner.invoke(app, ["plan", str(ROOT / "missions/paper_sim.yaml"), "-o", str(again)])
    assert r.exit_code == 0, r.output
    for name in FILES:
        assert (out / name).read_bytes() == (again / name).read_bytes(), name


def test_record_every_thins_paths_and_strict_fails_on_no_convergence(tmp_path):
    out = tmp_path / "short"
    r = runner.invoke(app, ["plan", str(ROOT / "missions/paper_sim.yaml"), "-o", str(out),
                            "--duration", "3", "--record-every", "50", "--strict"])
    assert r.exit_code == 3, r.output
    assert "did not converge" in r.output
    doc = yaml.safe_load((out / "plan.yaml").read_text())
    assert doc["converged"] is False
    with open(out / "paths.csv") as fh:
        rows = list(csv.reader(fh))[1:]
    t = sorted({float(row[1]) for row in rows if row[0] == "uav1"})
    assert t[0] == 0.0 and t[-1] == 3.0 and len(t) <= 3 / 0.5 + 4


@pytest.mark.parametrize("mission", ["paper_sim", "frost_lab"])
def test_golden_plans(tmp_path, update_golden, mission):
    out = tmp_path / "plan"
    r = runner.invoke(app, ["plan", str(ROOT / f"missions/{mission}.yaml"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load((out / "plan.yaml").read_text())
    gold = yaml.safe_load(golden_text(f"plan/{mission}.plan.yaml", (out / "plan.yaml").read_text(),
                                      update_golden))
    assert doc["converged"] and doc["voronoi"]["passed"]  # certified at convergence
    for key in ("converged", "steps", "parameters"):
        assert doc[key] == gold[key], key
    assert doc["voronoi"]["passed"] == gold["voronoi"]["passed"]
    np.testing.assert_allclose(doc["total_cov"], gold["total_cov"], rtol=1e-6)
    for a, b in zip(doc["agents"], gold["agents"], strict=True):
        assert a["name"] == b["name"] and a["landmarks"] == b["landmarks"]
        np.testing.assert_allclose(a["position"], b["position"], atol=1e-5)
        np.testing.assert_allclose(a["direction"], b["direction"], atol=1e-5)
    with open(out / "paths.csv") as fh:
        rows = list(csv.reader(fh))[1:]
    names = [a["name"] for a in doc["agents"]]
    thin = np.array([[names.index(r_[0]), *map(float, r_[1:])] for k, r_ in enumerate(rows)
                     if k % 200 == 0 or float(r_[1]) == doc["t_end"]])
    golden_table(f"plan/{mission}.paths.csv", ["agent", "t", "x", "y", "z", "ux", "uy", "uz"],
                 thin, update_golden, atol=1e-4)


def test_u_building_gimbal_plan_is_certified_within_its_limits(tmp_path):
    """The third bundled mission: a gimbal [-90, 30] around a courtyard building; the run
    converges, the certificate (condition 2 on the projected gradient) passes and no
    recorded direction leaves the gimbal's limits."""
    out = tmp_path / "plan"
    r = runner.invoke(app, ["plan", str(ROOT / "missions/u_building.yaml"), "-o", str(out),
                            "--record-every", "25"])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load((out / "plan.yaml").read_text())
    assert doc["converged"] and doc["voronoi"]["passed"], doc["reason"]
    with open(out / "paths.csv") as fh:
        uz = np.array([float(row[7]) for row in list(csv.reader(fh))[1:]])
    pitch = np.degrees(np.arcsin(np.clip(uz, -1, 1)))
    assert pitch.max() <= 30 + 1e-6 and pitch.min() >= -90
    for a in doc["agents"]:
        assert a["camera_pitch_deg"] == [-90.0, 30.0]
        assert a["on_pitch_bound"] in (None, "max")


def _mission(tmp_path, **changes):
    raw = yaml.safe_load((ROOT / "missions/paper_sim.yaml").read_text())
    raw["structure"]["path"] = str(ROOT / "examples/sim_cylinder.ply")
    raw["planner"]["duration"] = 2.0
    for k, v in changes.items():
        node = raw
        keys = k.split(".")
        for part in keys[:-1]:
            node = node[int(part)] if isinstance(node, list) else node[part]
        node[keys[-1]] = v
    p = tmp_path / "m.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


def _no_normals(tmp_path):
    p = tmp_path / "xyz.ply"
    mx.write_ply_cloud(p, np.random.default_rng(0).random((50, 3)), "no normals")
    return ["--landmarks", str(p)]


def _zero_landmarks(tmp_path):
    p = tmp_path / "empty.ply"
    write_landmarks(p, Landmarks(np.zeros((0, 3)), np.zeros((0, 3))))
    return ["--landmarks", str(p)]


BAD = [
    ("landmarks without normals", {}, _no_normals, "has no normals"),
    ("zero landmarks", {}, _zero_landmarks, "no landmarks"),
    ("agents on top of each other", {"agents.1.position": [-1.5, -1.5, 0.501]}, None,
     "start 0.001 m apart"),
    ("start inside the structure's radius", {"collision.structure": True,
                                             "agents.0.position": [0.6, 0.0, 1.0]}, None,
     "inside the collision radius"),
    ("unknown partner policy", {"planner.exchange.partner": "closest"}, None,
     "planner.exchange.partner: expected one of border, round-robin, random, nearest"),
    ("start outside the gimbal", {"camera": {"pitch": [-90, -10]}}, None,
     "agents[0].direction: agent 'uav1' starts looking at pitch 0 deg, outside its camera's "
     "pitch limits [-90, -10] deg"),
    ("gimbal limits reversed", {"agents.2.camera": {"pitch": [10, -10]}}, None,
     "agents[2].camera.pitch: expected -90 <= min <= max <= 90 degrees, got [10, -10]"),
]


@pytest.mark.parametrize("name,changes,extra,message", BAD, ids=[b[0] for b in BAD])
def test_bad_input(tmp_path, name, changes, extra, message):
    mission = _mission(tmp_path, **changes)
    out = tmp_path / "plan"
    args = ["plan", str(mission), "-o", str(out)] + (extra(tmp_path) if extra else [])
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    assert message in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".plan")]


def test_line_of_sight_plan_records_blocked_landmarks_on_the_mesh(tmp_path):
    """planner.line_of_sight through the CLI: the mission's mesh is the occluder and
    plan.yaml counts each agent's landmarks out of its sight and the sight violations."""
    mission = _mission(tmp_path, **{"planner.line_of_sight": True, "camera": {"pitch": 0},
                                    "agents.3.direction": [-1, 0, 0]})
    out = tmp_path / "plan"
    r = runner.invoke(app, ["plan", str(mission), "-o", str(out)])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load((out / "plan.yaml").read_text())
    assert doc["parameters"]["planner"]["line_of_sight"] is True
    assert "sight_violations" in doc["voronoi"]
    from covplan.io.surface import Sight, sight_tolerance, structure_surface

    lm = read_landmarks(out / "landmarks.ply")
    sight = Sight(structure_surface(ROOT / "examples/sim_cylinder.ply", lm), lm.positions,
                  lm.normals, sight_tolerance(lm))
    with open(out / "assignment.csv") as fh:
        owner = [row[1] for row in list(csv.reader(fh))[1:]]
    for a in doc["agents"]:
        mine = np.flatnonzero(np.array(owner) == a["name"])
        assert a["blocked"] == int((~sight.in_sight(np.array(a["position"]), mine)).sum())
        assert a["pitch_deg"] == 0.0 and a["on_pitch_bound"] == "fixed"


def test_pier_converges_with_an_agent_on_a_collision_kink(tmp_path):
    """pier's p3 came to rest 1e-5 m inside rho of the hammerhead: every move there costs
    more collision term than it gains, and the coupled move-and-turn step failed at every
    halving although its view could still improve (gradient 0.95, not held, any duration).
    The turn alone is now tried: the team settles into a certified tessellation."""
    out = tmp_path / "plan"
    r = runner.invoke(app, ["plan", str(ROOT / "missions/pier.yaml"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load((out / "plan.yaml").read_text())
    assert doc["converged"] is True, doc["reason"]
    assert doc["voronoi"]["passed"] is True
    assert doc["t_end"] < doc["parameters"]["planner"]["duration"]
    p3 = next(a for a in doc["agents"] if a["name"] == "p3")
    assert p3["held"] or max(p3["gradient_p"], p3["gradient_u"]) <= \
        doc["voronoi"]["gradient_tol"]
