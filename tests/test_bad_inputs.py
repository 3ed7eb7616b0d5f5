"""The catalogue of issue 9: every case a careful user tried, through the CLI.

Classes: data loss (output folders), unsafe plans, silent truncation or corruption,
tracebacks on damaged files and options, warnings. Every refusal is exit 2 and ONE line on
stderr naming the file, the key or the value; nothing is lost. The hypothesis tests damage
real outputs (one run of a small mission on the simulated fleet, made once for the module)
and feed them to the command that reads them.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from cp_helpers import ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from covplan.cli import app
from covplan.cli._app import errors
from covplan.io.folders import MARKER, folder_kind, swap_into_place

runner = CliRunner()
CYL = ROOT / "examples" / "sim_cylinder.ply"

MISSION = {
    "name": "bad-inputs",
    "structure": {"path": str(CYL), "voxel": 0.2, "k": 10},
    "collision": {"rho": 0.5, "structure": False},
    "agents": [{"name": "uav1", "position": [-1.5, -1.5, 0.5], "direction": [1, 0, 0]},
               {"name": "uav2", "position": [-1.5, 1.5, 1.0], "direction": [1, 0, 0]}],
    "planner": {"duration": 2.0, "dt": 0.02,
                "bounds": {"min": [-10, -10, 0.5], "max": [10, 10, 10]}},
    "smooth": {"rate": 20},
    "fly": {"hold": 0.5},
}


def mission(folder: Path, name: str = "m.yaml", **changes) -> Path:
    doc = yaml.safe_load(yaml.safe_dump(MISSION))
    for key, value in changes.items():
        node = doc
        *head, last = key.split(".")
        for k in head:
            node = node[int(k)] if isinstance(node, list) else node[k]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    p = folder / name
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


#: A progress line, printed off a terminal every few seconds by a long step (cli._app.StageLines).
PROGRESS = re.compile(r".* \[\d+ s\]$")


def refused(r, *needles: str) -> str:
    """Exit 2, exactly one line on stderr (an error naming ``needles``), no traceback; the
    only other lines allowed are the progress lines of a long step before it and the
    warnings of an earlier stage (a run's uncertified plan)."""
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not PROGRESS.fullmatch(ln)
             and not ln.startswith("warning: ")]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error: "), lines
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def tree(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` with the digest of its bytes (to show nothing changed)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    """A real run folder (landmarks, plan, traj, flight flown on the simulated fleet) of a
    small 2-agent mission, made once for the module; tests copy what they damage."""
    d = tmp_path_factory.mktemp("real")
    m = mission(d)
    r = runner.invoke(app, ["run", str(m), "-o", str(d / "out"), "--sim"])
    assert r.exit_code == 0, r.output
    return d / "out", m


def copy_run(real, where: Path) -> tuple[Path, Path]:
    out, m = real
    dst = where / "out"
    shutil.copytree(out, dst)
    return dst, m


# ============================================================================ data loss


def test_report_into_its_run_folder_is_refused_and_nothing_is_lost(real, tmp_path):
    out, m = copy_run(real, tmp_path)
    before = tree(out)
    refused(runner.invoke(app, ["report", str(out), "-m", str(m), "-o", str(out)]),
            "contains an input")
    assert tree(out) == before


def test_smooth_and_report_never_write_over_their_input(real, tmp_path):
    out, m = copy_run(real, tmp_path)
    before = tree(out)
    plan = out / "plan"
    refused(runner.invoke(app, ["smooth", str(plan), "-o", str(plan)]), "is an input")
    refused(runner.invoke(app, ["report", str(plan), "-o", str(plan)]), "is an input")
    refused(runner.invoke(app, ["smooth", str(plan), "-o", str(plan / "t")]), "lies inside")
    refused(runner.invoke(app, ["smooth", str(plan), "-o", str(plan), "--force"]), "is an input")
    assert tree(out) == before


def test_plan_into_a_folder_of_unrelated_files_is_refused_unless_force(tmp_path):
    m = mission(tmp_path)
    other = tmp_path / "somefolder"
    other.mkdir()
    (other / "thesis.tex").write_text("years of work")
    refused(runner.invoke(app, ["plan", str(m), "-o", str(other)]), "not a covplan folder",
            "--force")
    assert (other / "thesis.tex").read_text() == "years of work"
    r = runner.invoke(app, ["plan", str(m), "-o", str(other), "--force"])
    assert r.exit_code == 0, r.output
    assert not (other / "thesis.tex").exists() and folder_kind(other) == "plan"


def test_a_folder_of_another_kind_is_refused(real, tmp_path):
    out, m = copy_run(real, tmp_path)
    before = tree(out)
    refused(runner.invoke(app, ["plan", str(m), "-o", str(out / "traj")]),
            "is a covplan traj folder, not a plan folder")
    refused(runner.invoke(app, ["smooth", str(out / "plan"), "-o", str(out / "flight")]),
            "flight folder")
    assert tree(out) == before


def test_same_kind_is_replaced_whole(real, tmp_path):
    out, m = copy_run(real, tmp_path)
    (out / "traj" / "stale.csv").write_text("old")
    r = runner.invoke(app, ["smooth", str(out / "plan"), "-o", str(out / "traj"), "-m", str(m)])
    assert r.exit_code == 0, r.output
    assert not (out / "traj" / "stale.csv").exists()
    assert (out / "traj" / MARKER).exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".traj")]


def test_plan_into_the_current_folder_and_its_parent(tmp_path, monkeypatch):
    m = mission(tmp_path)
    here = tmp_path / "here"
    here.mkdir()
    monkeypatch.chdir(here)
    r = runner.invoke(app, ["plan", str(m), "-o", "."])
    assert r.exit_code == 0, r.output
    assert folder_kind(here) == "plan" and (here / "paths.csv").exists()
    (here / "old-extra.txt").write_text("x")
    # The same kind again, into '.': replaced by swapping contents; the cwd stays valid.
    r = runner.invoke(app, ["plan", str(m), "-o", "."])
    assert r.exit_code == 0, r.output
    assert Path.cwd() == here and not (here / "old-extra.txt").exists()
    assert not [p for p in here.iterdir() if p.name.startswith(".covplan-old")]
    # From a folder inside it: -o .. replaces the parent, again by its contents.
    sub = here / "sub"
    sub.mkdir()
    monkeypatch.chdir(sub)
    r = runner.invoke(app, ["plan", str(m), "-o", ".."])
    assert r.exit_code == 0, r.output
    assert folder_kind(here) == "plan" and (here / "plan.yaml").exists()
    assert not sub.exists()


def test_the_old_folder_stays_whole_when_the_swap_fails(tmp_path, monkeypatch):
    old, new = tmp_path / "out", tmp_path / ".new"
    old.mkdir()
    new.mkdir()
    (old / "a").write_text("old")
    (new / "a").write_text("new")
    real_replace = os.replace
    calls = []

    def flaky(src, dst):  # the second rename (new into place) fails
        calls.append((src, dst))
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", flaky)
    with pytest.raises(OSError):
        swap_into_place(new, old)
    monkeypatch.setattr(os, "replace", real_replace)
    assert (old / "a").read_text() == "old" and (new / "a").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".new", "out"]


def test_a_content_swap_that_fails_midway_puts_the_old_entries_back(tmp_path, monkeypatch):
    target, new = tmp_path / "here", tmp_path / "here" / ".covplan-new-x"
    target.mkdir()
    (target / MARKER).write_text("kind: plan\n")
    (target / "a.csv").write_text("old a")
    (target / "b.csv").write_text("old b")
    new.mkdir()
    (new / "a.csv").write_text("new a")
    (new / "c.csv").write_text("new c")
    monkeypatch.chdir(target)
    real_replace = os.replace

    def flaky(src, dst):  # the second entry of the new folder cannot be moved in
        if Path(src).name == "c.csv" and Path(src).parent == new:
            raise OSError(5, "Input/output error")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", flaky)
    with pytest.raises(OSError):
        swap_into_place(new, target)
    monkeypatch.setattr(os, "replace", real_replace)
    assert (target / "a.csv").read_text() == "old a" and (target / "b.csv").read_text() == "old b"
    assert not (target / "c.csv").exists() and (new / "a.csv").read_text() == "new a"
    assert sorted(p.name for p in target.iterdir()) == [".covplan-new-x", MARKER, "a.csv", "b.csv"]


def test_a_failed_run_leaves_the_previous_run_exactly_and_keeps_the_partial_one(real, tmp_path):
    out, _ = copy_run(real, tmp_path)
    before = tree(out)
    # The same mission without any vehicle connection: it fails at fly, after plan and smooth.
    m2 = mission(tmp_path, "nofly.yaml", fly={"hold": 0.5})
    line = refused(runner.invoke(app, ["run", str(m2), "-o", str(out)]), "no connection",
                   "is unchanged", "out.failed-1")
    assert "partial output" in line
    assert tree(out) == before
    failed = tmp_path / "out.failed-1"
    assert (failed / "plan" / "paths.csv").exists() and (failed / "traj").is_dir()
    assert not (failed / "flight").exists() and folder_kind(failed) is None
    assert "no connection" in (failed / "FAILED.txt").read_text()
    refused(runner.invoke(app, ["run", str(m2), "-o", str(out)]), "out.failed-2")
    assert tree(out) == before


def test_run_onto_an_existing_file(tmp_path):
    m = mission(tmp_path)
    f = tmp_path / "out"
    f.write_text("a file")
    refused(runner.invoke(app, ["run", str(m), "-o", str(f)]), "exists and is not a folder")
    assert f.read_text() == "a file"


def test_an_output_holding_the_mission_is_refused(tmp_path):
    m = mission(tmp_path)
    refused(runner.invoke(app, ["run", str(m), "-o", str(tmp_path)]), "contains an input")
    refused(runner.invoke(app, ["run", str(m), "-o", str(tmp_path), "--force"]),
            "contains an input")
    assert m.exists()


def test_an_unwritable_output_is_found_before_any_work(tmp_path):
    m = mission(tmp_path)
    # /proc takes no new folders, for root too (chmod would not stop root).
    r = runner.invoke(app, ["plan", str(m), "-o", "/proc/covplan-out"])
    refused(r, "not writable")
    assert "converged" not in r.stdout and "closest agents" not in r.stdout


def test_extract_never_writes_over_its_input_or_a_foreign_file(tmp_path):
    src = tmp_path / "cyl.ply"
    shutil.copy(CYL, src)
    before = src.read_bytes()
    refused(runner.invoke(app, ["extract", str(src), "-o", str(src), "--force"]), "is an input")
    foreign = tmp_path / "notes.ply"
    foreign.write_text("mine")
    refused(runner.invoke(app, ["extract", str(src), "-o", str(foreign)]), "--force")
    assert foreign.read_text() == "mine" and src.read_bytes() == before
    r = runner.invoke(app, ["extract", str(src), "-o", str(foreign), "--force", "--voxel", "0.3"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["extract", str(src), "-o", str(foreign), "--voxel", "0.3"])
    assert r.exit_code == 0, r.output  # now covplan's own landmark file: replaced


def test_report_refuses_to_mix_two_runs(real, tmp_path):
    out, m = copy_run(real, tmp_path)
    other = mission(tmp_path, "other.yaml", **{"agents.0.position": [-2.5, -1.5, 0.5]})
    r = runner.invoke(app, ["plan", str(other), "-o", str(out / "plan")])
    assert r.exit_code == 0, r.output  # a plan folder replaced by a plan: allowed
    refused(runner.invoke(app, ["report", str(out), "-o", str(tmp_path / "r")]), "traj",
            "'uav1'", "another run")
    assert not (tmp_path / "r").exists()
    # The same starts but another plan (a different duration): caught by the final poses.
    other = mission(tmp_path, "other2.yaml", **{"planner.duration": 1.0})
    r = runner.invoke(app, ["plan", str(other), "-o", str(out / "plan")])
    assert r.exit_code == 0, r.output
    refused(runner.invoke(app, ["report", str(out), "-o", str(tmp_path / "r")]), "'uav1'",
            "ends", "another run")


def test_report_refuses_a_mission_without_the_plans_agents(real, tmp_path):
    out, _ = copy_run(real, tmp_path)
    other = mission(tmp_path, "other.yaml", **{"agents.1.name": "neo2"})
    refused(runner.invoke(app, ["report", str(out), "-m", str(other), "-o", str(tmp_path / "r")]),
            "other.yaml", "'uav2'")


# ============================================================================ unsafe plans


def test_a_join_at_t0_on_another_agent_is_refused(tmp_path):
    m = mission(tmp_path, events=[{"t": 0.0, "join": {"name": "uav3",
                                                      "position": [-1.5, -1.5, 0.5]}}])
    refused(runner.invoke(app, ["plan", str(m), "-o", str(tmp_path / "p")]), "events[0].join",
            "'uav1' and 'uav3'", "expected at least 0.5 m")
    assert not (tmp_path / "p").exists()


def test_a_later_join_on_an_agent_present_then_is_refused(tmp_path):
    # uav1 moves at most 0.5 m/s: at t = 0.2 s it is within 0.1 m of its start.
    m = mission(tmp_path, events=[{"t": 0.2, "join": {"name": "uav3",
                                                      "position": [-1.5, -1.5, 0.55]}}])
    refused(runner.invoke(app, ["plan", str(m), "-o", str(tmp_path / "p")]), "'uav3'",
            "t=0.2", "'uav1'", "max(1 cm, rho)")


def test_starts_closer_than_rho_are_refused(tmp_path):
    m = mission(tmp_path, **{"agents.1.position": [-1.5, -1.2, 0.5]})
    refused(runner.invoke(app, ["plan", str(m), "-o", str(tmp_path / "p")]),
            "agents[1].position", "0.3 m apart", "at least 0.5 m")


def test_a_start_on_an_obstacle_is_refused(tmp_path):
    m = mission(tmp_path, obstacles=[[-1.5, 1.5, 1.2]])
    refused(runner.invoke(app, ["plan", str(m), "-o", str(tmp_path / "p")]),
            "agents[1].position", "obstacles[0]")


def test_a_start_inside_the_structure_is_refused(tmp_path):
    m = mission(tmp_path, **{"agents.0.position": [0.0, 0.0, 1.0]})
    refused(runner.invoke(app, ["plan", str(m), "-o", str(tmp_path / "p")]),
            "agents[0].position", "'uav1'", "inside the structure")
    m = mission(tmp_path, **{"agents.0.position": [0.0, 0.0, 1.0], "collision.rho": 0.0})
    refused(runner.invoke(app, ["run", str(m), "-o", str(tmp_path / "o")]), "inside")
    assert not (tmp_path / "o").exists()


def test_a_start_within_rho_of_the_structure_body_is_refused(tmp_path):
    m = mission(tmp_path, **{"agents.0.position": [0.8, 0.0, 1.0],
                             "collision.structure": True})
    refused(runner.invoke(app, ["plan", str(m), "-o", str(tmp_path / "p")]),
            "agents[0].position", "from the structure")


def test_smooth_never_holds_the_fleet_to_less_than_rho(real, tmp_path):
    out, _ = copy_run(real, tmp_path)
    py = out / "plan" / "plan.yaml"
    doc = yaml.safe_load(py.read_text())
    doc["parameters"]["collision"]["rho"] = 50.0  # the plan's agents end ~3 m apart
    py.write_text(yaml.safe_dump(doc, sort_keys=False))
    refused(runner.invoke(app, ["smooth", str(out / "plan"), "-o", str(tmp_path / "t")]),
            "'uav1' and 'uav2'", "at t=", "under 50 m", "no departure delay")
    assert not (tmp_path / "t").exists()


def test_smooth_refuses_two_agents_starting_at_one_point(real, tmp_path):
    """The issue's case: the plan put two drones at one point (min_between_agents 0.0);
    smooth used to lower the required separation to that and write them."""
    out, _ = copy_run(real, tmp_path)
    p = out / "plan" / "paths.csv"
    lines = p.read_text().splitlines()
    uav1 = [ln for ln in lines[1:] if ln.startswith("uav1,")]
    p.write_text("\n".join([lines[0], *uav1, *(ln.replace("uav1,", "uav2,", 1) for ln in uav1)])
                 + "\n")
    py = out / "plan" / "plan.yaml"
    doc = yaml.safe_load(py.read_text())
    doc["separation"]["min_between_agents"] = 0.0
    py.write_text(yaml.safe_dump(doc, sort_keys=False))
    refused(runner.invoke(app, ["smooth", str(out / "plan"), "-o", str(tmp_path / "t")]),
            "'uav1' and 'uav2' come 0.000 m apart", "at t=", "under 0.5 m")
    assert not (tmp_path / "t").exists()


# ============================================================================ truncation, corruption


def ascii_landmarks(path: Path, rows: int, claim: int) -> None:
    rng = np.random.default_rng(0)
    p = rng.normal(size=(rows, 3))
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    body = "".join(" ".join(f"{v:.5f}" for v in (*a, *b)) + "\n" for a, b in zip(p, n, strict=True))
    path.write_text("ply\nformat ascii 1.0\ncomment generated by covplan\n"
                    f"element vertex {claim}\n" + "".join(f"property float {c}\n" for c in
                                                          ("x", "y", "z", "nx", "ny", "nz"))
                    + "end_header\n" + body)


def test_a_ply_header_promising_fewer_rows_than_it_holds(tmp_path):
    lm = tmp_path / "lm.ply"
    ascii_landmarks(lm, 771, 500)
    m = mission(tmp_path, landmarks=str(lm), structure=None)
    refused(runner.invoke(app, ["plan", str(m), "-o", str(tmp_path / "p")]), "lm.ply",
            "promises 500", "has 771")


def test_a_binary_ply_with_data_beyond_its_header(real, tmp_path):
    out, _ = copy_run(real, tmp_path)
    lm = out / "plan" / "landmarks.ply"
    lm.write_bytes(lm.read_bytes() + b"\0" * 48)
    refused(runner.invoke(app, ["smooth", str(out / "plan"), "-o", str(tmp_path / "t")]),
            "landmarks.ply", "beyond what its header promises")


def test_an_agent_with_no_path_rows_is_not_dropped(real, tmp_path):
    out, _ = copy_run(real, tmp_path)
    paths = out / "plan" / "paths.csv"
    lines = paths.read_text().splitlines(keepends=True)
    paths.write_text("".join(ln for ln in lines if not ln.startswith("uav2,")))
    refused(runner.invoke(app, ["smooth", str(out / "plan"), "-o", str(tmp_path / "t")]),
            "'uav2'", "paths.csv")


def test_negative_and_repeated_assignment_indices(real, tmp_path):
    out, _ = copy_run(real, tmp_path)
    a = out / "plan" / "assignment.csv"
    text = a.read_text()
    a.write_text(text.replace("\n0,", "\n-1,", 1))
    refused(runner.invoke(app, ["smooth", str(out / "plan"), "-o", str(tmp_path / "t")]),
            "assignment.csv", "line 2", "expected a whole number in 0..")
    a.write_text(text.replace("\n1,", "\n0,", 1))
    refused(runner.invoke(app, ["smooth", str(out / "plan"), "-o", str(tmp_path / "t")]),
            "assignment.csv", "assigned twice")


#: Agent names covplan refuses: CSV column names (any case) and what is no safe file name.
BAD_NAMES = ["t", "total", "T", "agent", "x", "yaw_ref", "a/b", "../up", "-x", "a b", "a,b",
             "uav1.", ""]


@pytest.mark.parametrize("name", BAD_NAMES)
def test_agent_names_that_collide_or_are_no_file_names(tmp_path, name):
    m = mission(tmp_path, **{"agents.1.name": name})
    refused(runner.invoke(app, ["plan", str(m), "-o", str(tmp_path / "p")]), "agents[1].name")


def test_every_csv_column_covplan_writes_is_a_reserved_name(real):
    from covplan.io.files import CSV_COLUMNS

    out, _ = real
    names = {"uav1", "uav2"}
    for f in out.rglob("*.csv"):
        header = f.read_text().splitlines()[0].split(",")
        assert set(header) - names <= CSV_COLUMNS, (f.name, header)


def test_a_duplicate_mission_key_names_its_line(tmp_path):
    m = tmp_path / "m.yaml"
    text = yaml.safe_dump(MISSION, sort_keys=False)
    m.write_text(text + "collision: {rho: 0.0}\n")
    line = refused(runner.invoke(app, ["plan", str(m), "-o", str(tmp_path / "p")]),
                   "duplicate key 'collision'")
    assert f"line {len(text.splitlines()) + 1}" in line
    m.write_text(text.replace("  rho: 0.5\n", "  rho: 0.5\n  rho: 0.0\n"))
    refused(runner.invoke(app, ["plan", str(m), "-o", str(tmp_path / "p")]), "duplicate key 'rho'")


# ============================================================================ tracebacks


def test_undecodable_bytes_in_a_csv(real, tmp_path):
    out, _ = copy_run(real, tmp_path)
    p = out / "plan" / "paths.csv"
    p.write_bytes(p.read_bytes()[:200] + b"\xff\xfe" + p.read_bytes()[200:])
    refused(runner.invoke(app, ["smooth", str(out / "plan"), "-o", str(tmp_path / "t")]),
            "paths.csv", "undecodable")


@pytest.mark.parametrize("text,needle", [("- a\n- b\n", "expected a mapping"),
                                         ("just words\n", "expected a mapping"),
                                         ("{agents: 3, parameters: {}}\n", "agents")])
def test_a_plan_yaml_of_the_wrong_shape(real, tmp_path, text, needle):
    out, _ = copy_run(real, tmp_path)
    (out / "plan" / "plan.yaml").write_text(text)
    refused(runner.invoke(app, ["smooth", str(out / "plan"), "-o", str(tmp_path / "t")]),
            "plan.yaml", needle)


def test_a_wrong_type_inside_a_yaml(real, tmp_path):
    out, _ = copy_run(real, tmp_path)
    sy = out / "traj" / "smooth.yaml"
    doc = yaml.safe_load(sy.read_text())
    doc["parameters"]["rate"] = "fast"
    sy.write_text(yaml.safe_dump(doc))
    refused(runner.invoke(app, ["report", str(out), "-o", str(tmp_path / "r")]), "smooth.yaml",
            "parameters.rate", "expected a number")


@pytest.mark.parametrize("pattern,repl,needle", [
    (r"element vertex \d+", "element vertex -3", "count -3"),
    (r"element vertex \d+", "element vertex 99999999999", "truncated"),
    (r"element vertex \d+", "element vertex 12x", "element count"),
    ("property float nx\n", "property float nx\nproperty float nx\n", "appears twice"),
    ("end_header", "end_headr", "no end_header"),
])
def test_impossible_ply_headers(real, tmp_path, pattern, repl, needle):
    out, _ = copy_run(real, tmp_path)
    lm = out / "plan" / "landmarks.ply"
    data = lm.read_bytes()
    end = data.index(b"end_header") + len(b"end_header")
    head = re.sub(pattern, repl, data[:end].decode(), count=1)
    lm.write_bytes(head.encode() + data[end:])
    refused(runner.invoke(app, ["smooth", str(out / "plan"), "-o", str(tmp_path / "t")]),
            "landmarks.ply", needle)


def test_a_folder_where_a_file_should_be(real, tmp_path):
    out, _ = copy_run(real, tmp_path)
    (out / "plan" / "paths.csv").unlink()
    (out / "plan" / "paths.csv").mkdir()
    refused(runner.invoke(app, ["smooth", str(out / "plan"), "-o", str(tmp_path / "t")]),
            "paths.csv", "is a folder")
    shutil.rmtree(out / "plan")
    shutil.copytree(real[0] / "plan", out / "plan")
    (out / "traj" / "smooth.yaml").unlink()
    (out / "traj" / "smooth.yaml").mkdir()
    refused(runner.invoke(app, ["report", str(out), "-o", str(tmp_path / "r")]), "smooth.yaml",
            "is a folder")


@pytest.mark.parametrize("row", ["uav1,1.0,2.0", "uav1,abc,0,0,0,0,0,0,0,0",
                                 "uav9,1,0,0,0,0,0,0,0,0", "uav1,1,inf,0,0,0,0,0,0,0"])
def test_a_malformed_flight_csv_row(real, tmp_path, row):
    out, _ = copy_run(real, tmp_path)
    f = out / "flight" / "flight.csv"
    lines = f.read_text().splitlines()
    lines.insert(5, row)
    f.write_text("\n".join(lines) + "\n")
    refused(runner.invoke(app, ["report", str(out), "-o", str(tmp_path / "r")]), "flight.csv",
            "line 6")


@pytest.mark.parametrize("args,needle", [
    (["extract", str(CYL), "-o", "{tmp}/e.ply", "--voxel", "nan"], "--voxel"),
    (["extract", str(CYL), "-o", "{tmp}/e.ply", "--voxel", "inf"], "--voxel"),
    (["extract", str(CYL), "-o", "{tmp}/e.ply", "--z-min", "nan"], "--z-min"),
    (["extract", str(CYL), "-o", "{tmp}/e.ply", "--max-landmarks", "0"], "--max-landmarks"),
    (["plan", "{m}", "-o", "{tmp}/p", "--duration", "nan"], "--duration"),
    (["plan", "{m}", "-o", "{tmp}/p", "--duration", "-1"], "--duration"),
    (["plan", "{m}", "-o", "{tmp}/p", "--duration", "1e300"], "--duration"),
    (["plan", "{m}", "-o", "{tmp}/p", "--seed", "-1"], "--seed"),
    (["smooth", "{tmp}", "-o", "{tmp}/t", "--speed", "inf"], "--speed"),
    (["smooth", "{tmp}", "-o", "{tmp}/t", "--rate", "nan"], "--rate"),
    (["sim", "--agents", "2", "--base-port", "65535"], "port 65536"),
    (["sim", "--agents", "1", "--base-port", "0"], "port 0"),
    (["sim", "--agents", "1", "--ready-delay", "nan"], "--ready-delay"),
])
def test_bad_numeric_options(tmp_path, args, needle):
    m = mission(tmp_path)
    args = [a.format(tmp=tmp_path, m=m) for a in args]
    refused(runner.invoke(app, args), needle)


def test_sim_on_an_impossible_mission_port(tmp_path):
    m = mission(tmp_path, fly={"vehicles": {"uav1": {"connection": "udpin:127.0.0.1:99999"}}})
    refused(runner.invoke(app, ["sim", "--mission", str(m)]), "fly.vehicles.uav1.connection",
            "99999")


def test_warnings_never_reach_stderr_raw(capsys):
    import typer

    with errors():
        np.float64(1.0) / np.float64(0.0)  # a numpy RuntimeWarning: silenced
        warnings.warn("tight_layout not applied", UserWarning, stacklevel=1)
    err = capsys.readouterr().err
    assert err.strip() == "warning: tight_layout not applied"
    assert ".py" not in err and "RuntimeWarning" not in err
    with pytest.raises(typer.Exit), errors():
        warnings.warn("something odd", UserWarning, stacklevel=1)
        from covplan.errors import InputError
        raise InputError("x.csv: line 3: bad")
    assert capsys.readouterr().err.strip() == "error: x.csv: line 3: bad"


# ==================================================== hypothesis: damaged real outputs

HYP = settings(max_examples=12, deadline=None, derandomize=True,
               suppress_health_check=[HealthCheck.function_scoped_fixture,
                                      HealthCheck.too_slow])


def damage_csv(text: str, how: str, data) -> str:
    """A CSV damaged so that it must be refused."""
    lines = text.splitlines()
    header, rows = lines[0].split(","), lines[1:]
    k = data.draw(st.integers(0, len(rows) - 1))
    row = rows[k].split(",")
    numeric = [c for c in range(len(row)) if header[c] not in ("agent", "from", "to")]
    c = data.draw(st.sampled_from(numeric))
    if how == "nan":
        row[c] = data.draw(st.sampled_from(["nan", "inf", "-inf", "NaN"]))
    elif how == "type":
        row[c] = data.draw(st.sampled_from(["abc", "1.2.3", "0x", "[1]", "true"]))
    elif how == "fields":
        row = row[:-1] if data.draw(st.booleans()) else [*row, "0"]
    elif how == "swap":
        a, b = data.draw(st.lists(st.integers(0, len(header) - 1), min_size=2, max_size=2,
                                  unique=True))
        header[a], header[b] = header[b], header[a]
    elif how == "agent":
        col = header.index("agent") if "agent" in header else None
        if col is None:
            row[c] = "abc"
        else:
            row[col] = data.draw(st.sampled_from(["uav3", "ghost", "", "UAV1"]))
    rows[k] = ",".join(row)
    return ",".join(header) + "\n" + "\n".join(rows) + "\n"


def run_on_damaged(real, rel: str, damage, cmd) -> tuple:
    with tempfile.TemporaryDirectory() as d:
        out, m = copy_run(real, Path(d))
        p = out / rel
        damage(p)
        r = runner.invoke(app, cmd(out, m, Path(d)))
        return r, p.name


PLAN_CSV = ["plan/paths.csv", "plan/assignment.csv", "plan/coverage.csv"]


@HYP
@given(rel=st.sampled_from(PLAN_CSV), how=st.sampled_from(["nan", "type", "fields", "swap",
                                                          "agent"]), data=st.data())
def test_damaged_plan_csvs_are_refused_by_smooth(real, rel, how, data):
    if rel == "plan/assignment.csv" and how == "nan":
        how = "type"  # its numbers are indices: NaN is a wrong type there

    def damage(p: Path) -> None:
        p.write_text(damage_csv(p.read_text(), how, data))

    r, name = run_on_damaged(real, rel, damage,
                             lambda out, m, d: ["smooth", str(out / "plan"), "-o", str(d / "t")])
    refused(r, name)


REPORT_CSV = ["plan/changes.csv", "plan/exchanges.csv", "traj/trajectories.csv",
              "flight/flight.csv"]


@HYP
@given(rel=st.sampled_from(REPORT_CSV), how=st.sampled_from(["nan", "type", "fields", "swap",
                                                            "agent"]), data=st.data())
def test_damaged_csvs_are_refused_by_report(real, rel, how, data):
    def damage(p: Path) -> None:
        text = p.read_text()
        if len(text.splitlines()) < 2:  # an empty table: give it a row to damage
            text += ",".join("1" for _ in text.splitlines()[0].split(",")) + "\n"
            p.write_text(damage_csv(text, "fields", data))
        else:
            p.write_text(damage_csv(text, how, data))

    r, name = run_on_damaged(real, rel, damage,
                             lambda out, m, d: ["report", str(out), "-o", str(d / "r")])
    refused(r, name)


YAMLS = ["plan/plan.yaml", "traj/smooth.yaml", "flight/flight.yaml"]


@HYP
@given(rel=st.sampled_from(YAMLS), how=st.sampled_from(["list", "scalar", "dup_agent",
                                                       "no_agents", "bytes", "dup_key"]),
       data=st.data())
def test_damaged_yamls_are_refused(real, rel, how, data):
    def damage(p: Path) -> None:
        doc = yaml.safe_load(p.read_text())
        key = "vehicles" if "vehicles" in doc else "agents"
        if how == "list":
            p.write_text(yaml.safe_dump([doc]))
        elif how == "scalar":
            p.write_text(data.draw(st.sampled_from(["42\n", "null\n", "'text'\n"])))
        elif how == "dup_agent":
            doc[key].append(dict(doc[key][0]))
            p.write_text(yaml.safe_dump(doc))
        elif how == "no_agents":
            doc[key] = data.draw(st.sampled_from([None, 3, "uav1", {}]))
            p.write_text(yaml.safe_dump(doc))
        elif how == "bytes":
            raw = p.read_bytes()
            at = data.draw(st.integers(0, len(raw) - 1))
            p.write_bytes(raw[:at] + b"\xc3\x28" + raw[at:])
        else:
            text = p.read_text()
            first = text.splitlines()[0]
            p.write_text(text + first + "\n")

    cmd = (lambda out, m, d: ["smooth", str(out / "plan"), "-o", str(d / "t")]) \
        if rel.startswith("plan/") else (lambda out, m, d: ["report", str(out), "-o",
                                                            str(d / "r")])
    r, name = run_on_damaged(real, rel, damage, cmd)
    refused(r, name)


@HYP
@given(how=st.sampled_from(["truncate", "append", "count", "dup_prop", "bytes"]), data=st.data())
def test_damaged_landmark_ply_is_refused(real, how, data):
    def damage(p: Path) -> None:
        raw = p.read_bytes()
        end = raw.index(b"end_header\n") + len(b"end_header\n")
        if how == "truncate":
            p.write_bytes(raw[:data.draw(st.integers(0, len(raw) - 1))])
        elif how == "append":
            p.write_bytes(raw + data.draw(st.binary(min_size=1, max_size=64)))
        elif how == "count":
            head = raw[:end].decode()
            n = int(head.split("element vertex ")[1].split()[0])
            new = data.draw(st.integers(-5, 3 * n).filter(lambda k: k != n))
            p.write_bytes(head.replace(f"element vertex {n}", f"element vertex {new}").encode()
                          + raw[end:])
        elif how == "dup_prop":
            prop = data.draw(st.sampled_from(["x", "y", "z", "nx", "ny", "nz"]))
            head = raw[:end].decode().replace(f"property float {prop}\n",
                                              f"property float {prop}\nproperty float {prop}\n")
            p.write_bytes(head.encode() + raw[end:])
        else:  # a NaN / inf in the data
            at = end + 4 * data.draw(st.integers(0, (len(raw) - end) // 4 - 1))
            bad = data.draw(st.sampled_from([np.float32(np.nan), np.float32(np.inf)]))
            p.write_bytes(raw[:at] + bad.tobytes() + raw[at + 4:])

    r, name = run_on_damaged(real, "plan/landmarks.ply", damage,
                             lambda out, m, d: ["smooth", str(out / "plan"), "-o", str(d / "t")])
    refused(r, name)


@HYP
@given(rel=st.sampled_from(["plan/paths.csv", "plan/plan.yaml", "plan/assignment.csv",
                            "plan/landmarks.ply"]), data=st.data())
def test_randomly_truncated_or_overwritten_files_never_give_a_traceback(real, rel, data):
    """Damage that may leave a valid file: either it works, or one line and exit 2."""
    def damage(p: Path) -> None:
        raw = p.read_bytes()
        at = data.draw(st.integers(0, len(raw) - 1))
        if data.draw(st.booleans()):
            p.write_bytes(raw[:at])
        else:
            junk = data.draw(st.binary(min_size=1, max_size=16))
            p.write_bytes(raw[:at] + junk + raw[at + len(junk):])

    r, name = run_on_damaged(real, rel, damage,
                             lambda out, m, d: ["smooth", str(out / "plan"), "-o", str(d / "t")])
    assert r.exit_code in (0, 2), r.output
    assert "Traceback" not in r.output
    if r.exit_code == 2:
        refused(r)


def test_a_camera_footprint_without_room_for_its_edges_is_refused(tmp_path):
    m = mission(tmp_path, footprint={"model": "camera", "D": 2.0, "transition": 0.6})
    refused(runner.invoke(app, ["plan", str(m), "-o", str(tmp_path / "p")]),
            "footprint.transition", "band [1, 3] m wider than 4 transitions")
    assert not (tmp_path / "p").exists()
    m = mission(tmp_path, "g.yaml", camera={"gsd_mm": 1.0})
    refused(runner.invoke(app, ["plan", str(m), "-o", str(tmp_path / "p")]),
            "camera.image_px", "expected image_px with gsd_mm")
