"""`covplan report`: every figure drawn with content, the audit against hand-made cases."""

from __future__ import annotations

import shutil
from html.parser import HTMLParser

import matplotlib.image as mpimg
import numpy as np
import pytest
import yaml
from cp_helpers import ROOT
from cp_helpers import make_examples as mx
from typer.testing import CliRunner

from covplan.cli import app
from covplan.io.landmarks import read_landmarks
from covplan.io.surface import Surface
from covplan.report.audit import Camera, closest_approach, seen_mask

runner = CliRunner()
FIGS = ["footprint", "snapshots", "coverage", "trajectories", "flight_coverage"]


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    """paper_sim planned and smoothed (no flight)."""
    d = tmp_path_factory.mktemp("paper")
    m = str(ROOT / "missions/paper_sim.yaml")
    assert runner.invoke(app, ["plan", m, "-o", str(d / "plan")]).exit_code == 0
    assert runner.invoke(app, ["smooth", str(d / "plan"), "-o", str(d / "traj"), "-m", m]
                         ).exit_code == 0
    return d


@pytest.fixture(scope="module")
def frost(tmp_path_factory):
    """frost_lab through the whole pipeline, flown on the simulated fleet."""
    d = tmp_path_factory.mktemp("frost") / "out"
    r = runner.invoke(app, ["run", str(ROOT / "missions/frost_lab.yaml"), "-o", str(d), "--sim"])
    assert r.exit_code == 0, r.output
    return d


def _check_image(path, min_side=300):
    img = mpimg.imread(path)
    assert img.shape[0] >= min_side and img.shape[1] >= min_side
    rgb = img[..., :3]
    non_white = (rgb < 0.95).any(axis=2).mean()
    assert non_white > 0.02, f"{path.name} looks blank ({non_white:.3%} drawn)"
    assert rgb.std() > 0.05


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.srcs = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        a = dict(attrs)
        if tag == "script" and a.get("src"):
            self.srcs.append(a["src"])


@pytest.mark.parametrize("which", ["paper", "frost"])
def test_report_figures_audit_and_html(request, tmp_path, which):
    src = request.getfixturevalue(which)
    mission = ROOT / f"missions/{'paper_sim' if which == 'paper' else 'frost_lab'}.yaml"
    path = src / "traj" if which == "paper" else src  # a traj folder; a run folder
    out = tmp_path / "report"
    r = runner.invoke(app, ["report", str(path), "-m", str(mission), "-o", str(out)])
    assert r.exit_code == 0, r.output
    for f in FIGS:
        _check_image(out / f"{f}.png")
    doc = yaml.safe_load((out / "audit.yaml").read_text())
    assert doc["voronoi"]["passed"] is True
    assert 0.5 < doc["coverage"]["seen_by_any"] <= 1.0
    assert doc["coverage"]["seen_by_owner"] <= doc["coverage"]["seen_by_any"]
    unseen = read_landmarks(out / "unseen.ply") if doc["coverage"]["unseen"] else None
    assert (0 if unseen is None else len(unseen)) == doc["coverage"]["unseen"]
    assert doc["safety"]["passed"] is True
    assert ("flown" in doc["safety"]) == (which == "frost")
    # why not seen: every landmark its owner does not see counted once, per agent and in total
    cov = doc["coverage"]
    per = [sum(a["unseen_why"].values()) for a in doc["agents"]]
    assert sum(per) == sum(cov["unseen_by_owner_why"].values())
    assert abs(sum(per) - (1 - cov["seen_by_owner"]) * cov["landmarks"]) <= 1
    assert cov["standoff_outside_band"] == [a["name"] for a in doc["agents"]
                                            if a["standoff"]["outside_band"]]
    # the verdicts lead the output, as audit.yaml words them
    assert [v["what"] for v in doc["verdicts"]] == ["certificate", "safety", "tracking", "seen"]
    lines = r.output.splitlines()
    for v in doc["verdicts"]:
        line = next(ln for ln in lines if ln.startswith(v["what"].capitalize()))
        assert v["verdict"].upper() in line and v["summary"] in line
    tracking = next(v for v in doc["verdicts"] if v["what"] == "tracking")
    if which == "paper":  # not flown
        assert tracking["verdict"] == "grey" and "tracking" not in doc
    else:
        assert tracking["verdict"] in ("green", "amber", "red")
        assert doc["tracking"]
        for e in doc["tracking"].values():
            assert 0 <= e["final"] <= e["max"] and 0 <= e["mean"] <= e["max"]
    assert "converged: " not in r.output and "['" not in r.output
    html = (out / "report.html").read_text()
    assert "out of view" in html and "too far" in html
    p = _Collect()
    p.feed(html)
    assert "html" in p.tags and "img" in p.tags
    assert p.srcs == [], "report.html must not load scripts from the network"
    names = [a["name"] for a in doc["agents"]]
    for name in names:
        assert f"{name} landmarks" in html and f"{name} final pose" in html
    assert "covplan-3d" in html


def test_svg_and_no_html(paper, tmp_path):
    out = tmp_path / "r"
    r = runner.invoke(app, ["report", str(paper / "plan"), "-o", str(out), "--format", "svg",
                            "--no-html"])
    assert r.exit_code == 0, r.output
    for f in FIGS:
        assert (out / f"{f}.svg").read_text().lstrip().startswith(("<?xml", "<svg"))
    assert not (out / "report.html").exists()


def test_incomplete_folders_name_what_is_missing(paper, tmp_path):
    lonely = tmp_path / "alone" / "traj"
    shutil.copytree(paper / "traj", lonely)
    r = runner.invoke(app, ["report", str(lonely), "-o", str(tmp_path / "r1")])
    assert r.exit_code == 2 and "its plan folder" in r.output and "is missing" in r.output
    broken = tmp_path / "broken"
    shutil.copytree(paper / "plan", broken)
    (broken / "coverage.csv").unlink()
    r = runner.invoke(app, ["report", str(broken), "-o", str(tmp_path / "r2")])
    assert r.exit_code == 2 and "coverage.csv is missing" in r.output
    r = runner.invoke(app, ["report", str(tmp_path / "nothing"), "-o", str(tmp_path / "r3")])
    assert r.exit_code == 2 and "no such folder" in r.output
    assert not (tmp_path / "r1").exists() and not (tmp_path / "r2").exists()


def _wall():
    """A 2 m x 2 m x 0.2 m wall standing at x in [1.0, 1.2]."""
    sq = np.array([[1.0, -1.0], [1.2, -1.0], [1.2, 1.0], [1.0, 1.0]])
    v, f = mx.prism(sq, -1.0, 1.0)
    return Surface(v, f, "mesh")


def test_audit_visibility_hand_cases():
    cam = Camera(90.0, 0.5, 5.0)
    p, u = np.zeros(3), np.array([1.0, 0, 0])
    LP = np.array([
        [3.0, 0.0, 0.0],    # behind the wall: occluded
        [0.9, 0.0, 0.5],    # in front of the wall, facing the camera: seen
        [0.0, 2.0, 0.0],    # 90 degrees off the axis: outside the 90-degree field of view
        [0.9, 0.2, -0.3],   # in front, but its surface faces away: not seen
        [9.0, 0.0, 0.0],    # beyond the range
    ])
    LN = np.array([[-1.0, 0, 0], [-1.0, 0, 0], [0, -1.0, 0], [1.0, 0, 0], [-1.0, 0, 0]])
    seen, why = seen_mask(p, u, LP, LN, cam, _wall(), tol=0.05)
    assert seen.tolist() == [False, True, False, False, False]
    assert not why["unoccluded"][0] and why["in_fov"][0] and why["facing"][0]
    assert not why["in_fov"][2]
    assert not why["facing"][3]
    assert not why["in_range"][4]
    seen_free, _ = seen_mask(p, u, LP, LN, cam, None, tol=0.05)  # no structure: not occluded
    assert seen_free.tolist() == [True, True, False, False, False]


def test_closest_approach_on_unaligned_clocks():
    t1 = np.linspace(0, 10, 101)
    t2 = np.linspace(0.033, 10.033, 77)
    a = np.column_stack([t1 - 5, np.zeros(101), np.zeros(101)])
    b = np.column_stack([np.zeros(77), 5 - t2, np.zeros(77)])
    ca = closest_approach({"a": (t1, a), "b": (t2, b)}, np.array([[0.0, 0.0, 10.0]]))
    assert ca["pair"] == ["a", "b"] and ca["between_agents"] < 0.1
    assert abs(ca["t"] - 5.0) < 0.2 and abs(ca["to_structure"] - 10.0) < 1e-9


def test_large_sets_are_decimated_in_pictures_but_not_in_the_audit(paper, tmp_path,
                                                                   monkeypatch):
    """With the drawing caps below paper_sim's landmark count: the page says how many it
    draws, holds no more than that, and the audit still counts and checks every landmark."""
    import covplan.report.report as rep

    m = len(read_landmarks(paper / "plan" / "landmarks.ply"))
    assert m > 400

    monkeypatch.setattr(rep, "HTML_POINTS", 100)
    monkeypatch.setattr(rep, "DRAW_POINTS", 50)
    monkeypatch.setattr(rep, "SURFACE_POINTS", 400)
    out = tmp_path / "r"
    r = runner.invoke(app, ["report", str(paper / "plan"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    page = (out / "report.html").read_text()
    assert f"The 3-D view draws 100 of {m} landmarks" in page
    assert "the audit above uses every landmark" in page
    doc = yaml.safe_load((out / "audit.yaml").read_text())
    assert doc["coverage"]["landmarks"] == m
    assert sum(a["landmarks"] for a in doc["agents"]) == m
    assert doc["surface"].startswith(f"reconstructed from 400 of {m} landmarks")
    if doc["coverage"]["unseen"]:  # (an empty unseen.ply is refused by read_landmarks)
        assert len(read_landmarks(out / "unseen.ply")) == doc["coverage"]["unseen"]
    _check_image(out / "snapshots.png")
    # the markers drawn: one Scatter3d per agent, 100 points in all
    import base64
    import json
    import re

    traces = json.loads(re.search(r"Plotly\.newPlot\(\s*\"covplan-3d\",\s*(\[.*?\]),\s*\{",
                                  page, re.S).group(1))

    def count(x):  # plotly writes numpy arrays as typed binary
        if isinstance(x, dict):
            return len(base64.b64decode(x["bdata"])) // np.dtype(x["dtype"]).itemsize
        return len(x)

    assert sum(count(t["x"]) for t in traces if t.get("mode") == "markers") == 100


def test_a_flight_with_a_leave_and_a_join_shows_its_segments(paper, tmp_path):
    """A flight folder as `covplan fly` writes it with on_vehicle_loss: reconfigure (flown
    poses = references; uav2 lost at 4.5 s, new references from 5 s; a spare joins once the
    team holds): the report draws the segments and tabulates the records, and the team's
    coverage at the end meets the last record's Cov after (the flight ends at a
    tessellation)."""
    from covplan.fly.replan import MemberState, ReplanOptions, reconfigure
    from covplan.mission import load_mission
    from covplan.plan.folder import read_plan
    from covplan.report.segments import read_reconfigurations, team_coverage
    from covplan.smooth.folder import read_trajectories

    m = load_mission(ROOT / "missions/paper_sim.yaml")
    plan = read_plan(paper / "plan")
    lm = plan.landmarks
    tr = read_trajectories(paper / "traj")
    rate = tr.rate

    refs = dict(tr.agents)
    owners = {n: np.flatnonzero(plan.owner == i) for i, n in enumerate(plan.names)}
    r1 = reconfigure(m, lm, owners, [_state(n, refs[n], 5.0, rate) for n in plan.names], ["uav2"], [],
                     4.5, 5.0, rate, ReplanOptions(), reason="link lost")
    flown = {n: [(refs[n], 0.0, 4.5 if n == "uav2" else 5.0)] for n in plan.names}
    t_join = float(r1.references["uav1"]["t"][-1]) + 1.0
    here = np.array([0.0, -2.6, 1.2])
    spare = MemberState("spare1", here, np.zeros(3), np.array([0.0, 1.0, 0.0]), here,
                        np.zeros(3), np.zeros(3), float(np.pi / 2))
    r2 = reconfigure(m, lm, r1.owners, [_state(n, r1.references[n], t_join, rate) for n in r1.names],
                     [], [spare], t_join - 0.5, t_join, rate, ReplanOptions(), reason="spare")
    for n in r1.names:
        flown[n].append((r1.references[n], 5.0, t_join))
    for n in r2.names:
        R = r2.references[n]
        flown.setdefault(n, []).append((R, t_join, float(R["t"][-1]) + 2.0))
    fl = _flight_folder(paper, tmp_path, flown, (r1, r2), rate)
    out = tmp_path / "report"
    res = runner.invoke(app, ["report", str(fl), "-m", str(ROOT / "missions/paper_sim.yaml"),
                              "-o", str(out)])
    assert res.exit_code == 0, res.output
    _check_image(out / "reconfigurations.png")
    html = (out / "report.html").read_text()
    assert "Reconfigurations in flight" in html and "link lost" in html and "spare1" in html
    # the numbers behind the figure: the team present, each landmark by its best member
    from covplan.plan.model import FootprintParams
    from covplan.report.report import read_flight

    flight, fdoc = read_flight(fl, tr.names)
    recs_read = read_reconfigurations(fdoc, fl / "flight.yaml")
    assert [r.left for r in recs_read] == [("uav2",), ()]
    fps = {n: FootprintParams(2.5, 0.515, 0.485, 1.0) for n in flight}
    t, names, share, count = team_coverage(flight, list(tr.names), recs_read, lm.positions,
                                           lm.view_directions, fps, m.collision.rho)
    total = np.nansum(share, axis=1)
    assert np.isnan(share[t > 4.5 + 1e-6, names.index("uav2")]).all()
    assert np.isnan(share[t < t_join - 1e-6, names.index("spare1")]).all()
    assert (count[-1] > 0).sum() == 4 and count[-1].sum() == len(lm)
    before, after = total[np.searchsorted(t, 4.5) - 1], total[np.searchsorted(t, 4.5) + 1]
    assert after < before  # uav2's landmarks went to members that see them worse
    assert abs(total[-1] - r2.cov_after) <= 1e-3 * abs(r2.cov_after)


def test_a_re_planning_in_flight_that_was_not_certified_is_amber(paper, tmp_path):
    """The certificate verdict's amber case: the plan is certified, but the re-planning
    after uav2's loss (a real one, capped at 0.2 s of planner time, so not a tessellation)
    was not; the report says so in its panel, report.html and audit.yaml, naming when."""
    from covplan.fly.replan import ReplanOptions, reconfigure
    from covplan.mission import load_mission
    from covplan.plan.folder import read_plan
    from covplan.smooth.folder import read_trajectories

    m = load_mission(ROOT / "missions/paper_sim.yaml")
    plan = read_plan(paper / "plan")
    tr = read_trajectories(paper / "traj")
    refs = dict(tr.agents)
    owners = {n: np.flatnonzero(plan.owner == i) for i, n in enumerate(plan.names)}
    r = reconfigure(m, plan.landmarks, owners,
                    [_state(n, refs[n], 5.0, tr.rate) for n in plan.names], ["uav2"], [],
                    4.5, 5.0, tr.rate, ReplanOptions(duration=0.2), reason="link lost")
    assert r.certificate["passed"] is False  # the record as fly writes it
    flown = {n: [(refs[n], 0.0, 4.5 if n == "uav2" else 5.0)] for n in plan.names}
    for n in r.names:
        flown[n].append((r.references[n], 5.0, float(r.references[n]["t"][-1]) + 1.0))
    fl = _flight_folder(paper, tmp_path, flown, [r], tr.rate)
    out = tmp_path / "report"
    res = runner.invoke(app, ["report", str(fl), "-m", str(ROOT / "missions/paper_sim.yaml"),
                              "-o", str(out)])
    assert res.exit_code == 0, res.output
    v = next(v for v in yaml.safe_load((out / "audit.yaml").read_text())["verdicts"]
             if v["what"] == "certificate")
    assert v["verdict"] == "amber", v
    assert v["summary"] == "passed for the plan; re-planning in flight not certified at t = 4.5 s"
    line = next(x for x in res.output.splitlines() if "Certificate" in x)
    assert "AMBER" in line and v["summary"] in line
    html = (out / "report.html").read_text()
    assert v["summary"] in html


def _state(name, R, tm, rate):  # type: ignore[no-untyped-def]
    """A member's state at tm on its references R, as the fly loop hands it to reconfigure."""
    from covplan.fly.replan import MemberState

    k = min(int(round((tm - R["t"][0]) * rate)), len(R["t"]) - 1)
    moving = k < len(R["t"]) - 1
    y, p = float(R["yaw"][k]), float(R["pitch"][k])
    u = np.array([np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), np.sin(p)])
    v = R["vel"][k] if moving else np.zeros(3)
    return MemberState(name, R["pos"][k], v, u, R["pos"][k], v, R["acc"][k], y,
                       float(R["yaw_rate"][k]) if moving else 0.0, p)


def _flight_folder(paper, tmp_path, flown, recs, rate):  # type: ignore[no-untyped-def]
    """A flight folder as `covplan fly` writes it with on_vehicle_loss: reconfigure, flown
    poses = references: flight.csv from ``flown`` {name: [(references, from s, to s)]},
    flight.yaml's reconfigurations from the records ``recs`` (covplan.fly.replan's
    Reconfiguration), and the plan and traj folders beside it. Returns the flight folder."""
    from covplan.io.folders import fmt

    lines = ["agent,t,x_ref,y_ref,z_ref,yaw_ref,pitch_ref,x,y,z,yaw,pitch"]
    for n, parts in flown.items():
        for R, a, b in parts:
            for tm in np.arange(a, b - 1e-9, 0.1):
                k = min(max(int(round((tm - R["t"][0]) * rate)), 0), len(R["t"]) - 1)
                p, y, pi = R["pos"][k], R["yaw"][k], R["pitch"][k]
                lines.append(",".join([n, f"{tm:.4f}", *(fmt(x) for x in (*p, y, pi, *p, y)),
                                       ""]))
    docs = [{"t": r.t, "t_switch": r.t_switch, "left": list(r.left), "joined": list(r.joined),
             "reason": r.reason, "replan_wall_s": round(r.wall_s, 3),
             "certificate": r.certificate, "cov_before": r.cov_before,
             "cov_after": r.cov_after, "min_separation": r.min_separation,
             "team": list(r.names)} for r in recs]
    fl = tmp_path / "flight"
    fl.mkdir()
    (fl / "flight.csv").write_text("\n".join(lines) + "\n")
    doc = {"trajectories": "traj", "outcome": "completed",
           "vehicles": [{"name": n} for n in flown], "reconfigurations": docs}
    shutil.copytree(paper / "traj", tmp_path / "traj")  # the flight folder's siblings
    (fl / "flight.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    shutil.copytree(paper / "plan", tmp_path / "plan")
    return fl


def _mission_text(agents: str, rho: float = 0.5, duration: float = 2.0) -> str:
    """paper_sim's cylinder with other agents and a short plan (not converged: cheap)."""
    return f"""name: report-case
structure: {{path: {ROOT / 'examples/sim_cylinder.ply'}, voxel: 0.2, k: 10}}
footprint: {{D: 2.5, alpha: 0.515, beta: 0.485, gamma: 1.0}}
collision: {{rho: {rho}, structure: false}}
camera: {{}}
agents: {agents}
planner: {{duration: {duration}, dt: 0.02, max_speed: 0.5, seed: 0,
          bounds: {{min: [-10, -10, 0.5], max: [10, 10, 10]}}}}
"""


def test_safety_fails_for_an_agent_closer_than_rho_to_the_structure(tmp_path):
    """structure: false plans round the structure, not off it: an agent that starts 0.3 m
    from the cylinder (rho 0.5 m) is under rho in the planned track, and the verdict says so
    (audit.yaml used to pass it, the table showing 'closest to the structure 0.3 m')."""
    mission = tmp_path / "m.yaml"
    mission.write_text(_mission_text(
        "[{name: near, position: [0.8, 0.0, 1.0], direction: [-1, 0, 0]}, "
        "{name: far, position: [-2.5, 0.0, 1.0], direction: [1, 0, 0]}]", duration=0.2))
    plan = tmp_path / "plan"
    r = runner.invoke(app, ["plan", str(mission), "-o", str(plan)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "report"
    r = runner.invoke(app, ["report", str(plan), "-m", str(mission), "-o", str(out), "--no-html"])
    assert r.exit_code == 0, r.output
    sf = yaml.safe_load((out / "audit.yaml").read_text())["safety"]
    assert sf["planned"]["to_structure"] < 0.5 and sf["planned"]["structure_agent"] == "near"
    assert sf["passed"] is False
    assert any(f.startswith("planned: agent near comes") and "from the structure" in f
               for f in sf["failures"]), sf["failures"]
    line = next(ln for ln in r.output.splitlines() if ln.startswith("Safety "))
    assert "RED" in line and "failed:" in line
    assert any(ln.strip().startswith("planned: agent near comes") for ln in r.output.splitlines())
    v = next(v for v in yaml.safe_load((out / "audit.yaml").read_text())["verdicts"]
             if v["what"] == "safety")
    assert v["verdict"] == "red"


def test_report_takes_a_mission_with_generated_starts(tmp_path):
    """agents: {count, layout}: the plan's agents are the layout's (uav1..uavN); report -m
    used to refuse with "has no agent 'uav1'"; a mission naming other agents still fails."""
    mission = tmp_path / "m.yaml"
    mission.write_text(_mission_text("{count: 3, layout: ring}", duration=0.2))
    plan = tmp_path / "plan"
    r = runner.invoke(app, ["plan", str(mission), "-o", str(plan)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "report"
    r = runner.invoke(app, ["report", str(plan), "-m", str(mission), "-o", str(out), "--no-html"])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load((out / "audit.yaml").read_text())
    assert [a["name"] for a in doc["agents"]] == ["uav1", "uav2", "uav3"]
    other = tmp_path / "other.yaml"
    other.write_text(_mission_text("{count: 3, layout: ring, names: d}"))
    r = runner.invoke(app, ["report", str(plan), "-m", str(other), "-o", str(tmp_path / "r2")])
    assert r.exit_code == 2 and "has no agent 'uav1'" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1
