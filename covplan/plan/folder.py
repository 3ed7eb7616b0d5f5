"""The plan folder: what `covplan plan` writes and `covplan smooth` / `report` read.

    plan.yaml        effective parameters, final poses, Cov, convergence, Voronoi certificate
    paths.csv        agent,t,x,y,z,ux,uy,uz         (ENU, m, s; rows by agent, then t)
    coverage.csv     t,total,<one column per agent>  (empty where an agent is absent)
    exchanges.csv    t,from,to,moved
    changes.csv      t,landmark,from,to                 (every landmark that changed hands)
    assignment.csv   landmark,agent                  (landmark = row in landmarks.ply)
    landmarks.ply    the landmark set planned on (so the folder stands alone)

Folders are written whole into a temporary sibling and renamed into place (covplan.io.folders).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from covplan import __version__
from covplan.errors import InputError
from covplan.io import files
from covplan.io.files import read_table, yaml_mapping
from covplan.io.folders import csv_text, fmt, sig, vec
from covplan.io.landmarks import Landmarks, read_landmarks
from covplan.plan.planner import PlanResult


def voronoi_section(result: PlanResult) -> dict:
    """plan.yaml's ``voronoi`` section: the certificate of Definition 4 on the final state
    (max_vis_gap, min_gain, max_gradient, gradient_tol, [sight_violations], passed)."""
    present = result.present
    grad_max = float(result.gradients[present].max()) if present.any() else 0.0
    tol = float(result.params["planner"]["grad_tol"])
    grads = [(bool(result.held[i]), sig(result.gradients[i, 0], 4), sig(result.gradients[i, 1], 4))
             for i in range(len(result.names)) if present[i]]
    return {
        "max_vis_gap": sig(result.max_vis_gap, 4),
        "min_gain": result.params["planner"]["exchange"]["min_gain"],
        "max_gradient": sig(grad_max, 4),
        "gradient_tol": tol,
        **({"sight_violations": result.sight_violations} if result.blocked is not None else {}),
        "passed": bool(result.gap_within and result.sight_violations == 0 and all(
            held or max(gp, gu) <= tol for held, gp, gu in grads)),
    }


def plan_files(result: PlanResult, landmarks: Landmarks, mission_name: str, mission_file: Path,
               landmarks_source: str) -> dict[str, bytes | str | Landmarks]:
    """The contents of a plan folder for ``result``."""
    n = len(result.names)
    counts = np.bincount(result.owner, minlength=n)
    agents = []
    for i, name in enumerate(result.names):
        extra: dict = {}
        lo, hi = result.pitch_limits[i]
        if np.isfinite(lo) or np.isfinite(hi):
            extra["camera_pitch_deg"] = [sig(np.degrees(lo), 6) if np.isfinite(lo) else -90.0,
                                         sig(np.degrees(hi), 6) if np.isfinite(hi) else 90.0]
            extra["on_pitch_bound"] = pitch_bound(result.directions[i], lo, hi)
        if result.blocked is not None:
            extra["blocked"] = int(result.blocked[i])
        agents.append({
            "name": name,
            "present": bool(result.present[i]),
            "position": vec(result.positions[i]),
            "direction": vec(result.directions[i]),
            "landmarks": int(counts[i]),
            "cov": sig(result.covs[i]),
            "gradient_p": sig(result.gradients[i, 0], 4),
            "gradient_u": sig(result.gradients[i, 1], 4),
            "held": bool(result.held[i]),
            "pitch_deg": sig(np.degrees(np.arcsin(np.clip(result.directions[i][2], -1, 1))), 6),
            **extra,
        })
    moved = [e for e in result.exchanges if e.moved > 0]

    doc = {
        "covplan": __version__,
        "mission": {"name": mission_name, "file": mission_file.name},
        "landmarks": {"file": "landmarks.ply", "source": landmarks_source,
                      "count": len(landmarks)},
        "parameters": result.params,
        "converged": bool(result.converged),
        "reason": result.reason,
        "t_end": sig(result.t_end),
        "steps": int(result.steps),
        "total_cov": sig(result.total),
        "agents": agents,
        "voronoi": voronoi_section(result),
        "exchanges": {
            "count": len(result.exchanges),
            "landmarks_moved": int(sum(e.moved for e in result.exchanges)),
            "with_moves": [[sig(e.t, 6), e.initiator, e.partner, e.moved] for e in moved],
        },
        "separation": {
            "min_between_agents": sig(result.min_separation, 6)
            if np.isfinite(result.min_separation) else None,
            "pair": list(result.min_separation_pair) if result.min_separation_pair else None,
            "t": sig(result.min_separation_t, 6),
            "min_to_structure": sig(result.min_structure_distance, 6),
        },
    }
    plan_yaml = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)

    rows = []
    for i, name in enumerate(result.names):
        sel = result.path_present[:, i]
        for t, p, u in zip(result.path_t[sel], result.path_P[sel, i], result.path_U[sel, i],
                           strict=True):
            rows.append([name, fmt(t, 4), *(fmt(x) for x in p), *(fmt(x) for x in u)])
    paths = csv_text(["agent", "t", "x", "y", "z", "ux", "uy", "uz"], rows)

    cov_rows = []
    for t, row in zip(result.cov_t, result.cov_agents, strict=True):
        cov_rows.append([fmt(t, 4), fmt(float(np.nansum(row)), 6), *(fmt(x, 6) for x in row)])
    coverage = csv_text(["t", "total", *result.names], cov_rows)
    exchanges = csv_text(["t", "from", "to", "moved"],
                          [[fmt(e.t, 4), e.initiator, e.partner, e.moved] for e in result.exchanges])
    changes = csv_text(["t", "landmark", "from", "to"],
                        [[fmt(c.t, 4), c.landmark, c.before, c.after] for c in result.changes])
    assignment = csv_text(["landmark", "agent"],
                           [[k, result.names[a]] for k, a in enumerate(result.owner)])
    return {"plan.yaml": plan_yaml, "paths.csv": paths, "coverage.csv": coverage,
            "exchanges.csv": exchanges, "changes.csv": changes, "assignment.csv": assignment,
            "landmarks.ply": landmarks}


def certificate_failures(doc: dict) -> list[str]:
    """What keeps a plan (plan.yaml's ``doc``) from being certified, one phrase per failed
    check of the Voronoi certificate (max vis gap over min_gain; agents whose gradient is
    over gradient_tol and not held; landmarks out of their owner's sight); [] when
    ``converged`` and ``voronoi.passed`` are both true."""
    vor = doc.get("voronoi") if isinstance(doc.get("voronoi"), dict) else {}
    if doc.get("converged") is True and vor.get("passed") is True:
        return []
    out = []
    gap, gain = vor.get("max_vis_gap"), vor.get("min_gain")
    if isinstance(gap, (int, float)) and isinstance(gain, (int, float)) and gap > gain:
        out.append(f"max vis gap {gap:g} over min_gain {gain:g}")
    tol = vor.get("gradient_tol")
    if isinstance(tol, (int, float)):
        stuck = []
        for a in doc.get("agents", []):
            g = max(float(a.get("gradient_p", 0.0)), float(a.get("gradient_u", 0.0)))
            if a.get("present", True) and not a.get("held", False) and g > tol:
                stuck.append((g, str(a.get("name"))))
        stuck.sort(reverse=True)
        if stuck:
            names = ", ".join(f"{n} {g:.3g}" for g, n in stuck[:3])
            more = f" and {len(stuck) - 3} more" if len(stuck) > 3 else ""
            out.append(f"gradient over gradient_tol {tol:g}, not held: {names}{more}")
    if vor.get("sight_violations"):
        out.append(f"{vor['sight_violations']} landmarks out of their owner's sight")
    if not out:
        out.append(f"not converged ({doc.get('reason', 'no reason recorded')})")
    return out


BOUND_TOL = 1e-6  # rad: a pitch this close to a camera limit rests on it


def pitch_bound(u: np.ndarray, lo: float, hi: float) -> str | None:
    """Which camera pitch limit (rad; +-inf = none) the direction u rests on: "fixed" for a
    fixed camera, "min" or "max", or None (strictly inside)."""
    th = float(np.arcsin(np.clip(u[2], -1.0, 1.0)))
    if lo == hi:
        return "fixed"
    if np.isfinite(lo) and th <= lo + BOUND_TOL:
        return "min"
    if np.isfinite(hi) and th >= hi - BOUND_TOL:
        return "max"
    return None


# ----------------------------------------------------------------------------- reading
#
# One reader per file of the folder. None trusts its file: each checks the header, the field
# count, types, finiteness, index ranges and the agent set against plan.yaml, and turns every
# failure into one InputError line naming the file, the line or key and what was expected.


@dataclass(frozen=True)
class PlanData:
    """A plan folder read back. Paths per agent: t (R,) s, positions (R, 3) m ENU, directions
    (R, 3) unit; coverage: column -> (R,) values (NaN where an agent is absent)."""

    folder: Path
    doc: dict
    names: list[str]
    paths: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]
    landmarks: Landmarks
    owner: np.ndarray
    coverage: dict[str, np.ndarray] = field(default_factory=dict)


def _need(folder: Path, name: str) -> Path:
    p = folder / name
    if not p.exists():
        raise InputError(f"{folder}: not a plan folder ({name} is missing)")
    if p.is_dir():
        raise InputError(f"{p}: is a folder; expected the plan's {name} file")
    return p


def read_plan_yaml(path: Path) -> tuple[dict, list[str]]:
    """plan.yaml: a mapping with agents (unique names, present flags), parameters.collision.rho
    and separation; returns (doc, agent names in plan order)."""
    doc = yaml_mapping(path, "plan.yaml", ("agents", "parameters"))
    agents = doc["agents"]
    if not isinstance(agents, list) or not agents:
        raise InputError(f"{path}: agents: expected a non-empty list of agents")
    names = []
    for i, a in enumerate(agents):
        w = f"agents[{i}]"
        names.append(files.string(files.get(a, "name", path, w), path, f"{w}.name"))
        if not isinstance(a.get("present", True), bool):
            raise InputError(f"{path}: {w}.present: expected true or false")
        if "landmarks" in a and (isinstance(a["landmarks"], bool) or
                                 not isinstance(a["landmarks"], int) or a["landmarks"] < 0):
            raise InputError(f"{path}: {w}.landmarks: expected a whole number >= 0")
    files.unique_names(names, path, "agents")
    coll = files.get(doc["parameters"], "collision", path, "parameters")
    files.number(files.get(coll, "rho", path, "parameters.collision"), path,
                 "parameters.collision.rho", lo=0.0)
    sep = doc.get("separation", {})
    if not isinstance(sep, dict):
        raise InputError(f"{path}: separation: expected a mapping")
    files.number(sep.get("min_between_agents"), path, "separation.min_between_agents", lo=0.0,
                 optional=True)
    lmd = doc.get("landmarks", {})
    if isinstance(lmd, dict) and "count" in lmd:
        files.number(lmd["count"], path, "landmarks.count", lo=0.0)
    return doc, names


def read_plan(folder: Path) -> PlanData:
    """Read a plan folder; every malformed part is a one-line InputError naming the file."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such plan folder")
    py = _need(folder, "plan.yaml")
    doc, names = read_plan_yaml(py)
    paths = read_paths(_need(folder, "paths.csv"), names)
    lm = read_landmarks(_need(folder, "landmarks.ply"))
    count = doc.get("landmarks", {}).get("count") if isinstance(doc.get("landmarks"), dict) \
        else None
    if count is not None and int(count) != len(lm):
        raise InputError(f"{folder / 'landmarks.ply'}: holds {len(lm)} landmarks; plan.yaml "
                         f"landmarks.count says {count}")
    owner = read_assignment(_need(folder, "assignment.csv"), names, len(lm))
    for i, a in enumerate(doc["agents"]):
        if "landmarks" in a and int(np.sum(owner == i)) != a["landmarks"]:
            raise InputError(f"{folder / 'assignment.csv'}: gives agent '{names[i]}' "
                             f"{int(np.sum(owner == i))} landmarks; plan.yaml agents[{i}]."
                             f"landmarks says {a['landmarks']}")
    cov_path = folder / "coverage.csv"
    coverage = read_coverage(cov_path, names) if cov_path.exists() else {}
    if coverage:
        for n in names:
            has_cov = bool(np.isfinite(coverage[n]).any())
            if has_cov != (n in paths):
                what = "no path rows but coverage" if has_cov else "path rows but no coverage"
                raise InputError(f"{folder / 'paths.csv'}: agent '{n}' has {what} in "
                                 "coverage.csv; expected the same agents in both")
    for n, a in zip(names, doc["agents"], strict=True):
        if a.get("present", True) and n not in paths:
            raise InputError(f"{folder / 'paths.csv'}: agent '{n}' (present at the end, in "
                             "plan.yaml) has no rows; expected a path for every agent")
    return PlanData(folder, doc, names, paths, lm, owner, coverage)


PATH_COLUMNS = ["agent", "t", "x", "y", "z", "ux", "uy", "uz"]


def read_paths(path: Path, names: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """paths.csv: per agent (t (R,), P (R, 3), U (R, 3)); t >= 0 non-decreasing (a record
    may repeat at an event or a hold), U unit."""
    tab = read_table(path, PATH_COLUMNS, "paths.csv")
    agent = tab.agents(names)
    vals = tab.matrix(1)
    lines = np.array([ln for ln, _ in tab.rows], dtype=np.int64)
    neg = np.flatnonzero(vals[:, 0] < 0) if len(vals) else []
    if len(neg):
        raise tab.fail(int(lines[neg[0]]), f"column 't': expected a time >= 0, got "
                       f"{vals[neg[0], 0]:g}")
    nu = np.linalg.norm(vals[:, 4:7], axis=1)
    off = np.flatnonzero(np.abs(nu - 1.0) > 1e-3)
    if len(off):
        raise tab.fail(int(lines[off[0]]), f"columns ux,uy,uz: expected a unit direction, got "
                       f"norm {nu[off[0]]:.4g}")
    who = np.array(agent, dtype=object)
    out = {}
    for name in dict.fromkeys(agent):
        sel = np.flatnonzero(who == name)
        a = vals[sel]
        bad = np.flatnonzero(np.diff(a[:, 0]) < 0)
        if len(bad):
            raise tab.fail(int(lines[sel[bad[0] + 1]]), f"agent '{name}': expected times in "
                           "non-decreasing order")
        out[name] = (a[:, 0], a[:, 1:4], a[:, 4:7])
    if not out:
        raise InputError(f"{path}: no path rows; expected rows agent,t,x,y,z,ux,uy,uz")
    return out


def read_assignment(path: Path, names: list[str], m: int) -> np.ndarray:
    """assignment.csv: every landmark 0..m-1 exactly once, owned by a known agent."""
    tab = read_table(path, ["landmark", "agent"], "assignment.csv")
    owner = np.full(m, -1, dtype=np.int64)
    index = {n: k for k, n in enumerate(names)}
    for ln, row in tab.rows:
        k = tab.integer(ln, 0, row[0], 0, m)
        if row[1] not in index:
            tab.name(ln, 1, row[1], names)
        if owner[k] >= 0:
            raise tab.fail(ln, f"landmark {k} is assigned twice; expected each landmark once")
        owner[k] = index[row[1]]
    if (owner < 0).any():
        raise InputError(f"{path}: landmark {int(np.argmax(owner < 0))} has no owner; expected "
                         f"all {m} landmarks of landmarks.ply")
    return owner


def read_coverage(path: Path, names: list[str]) -> dict[str, np.ndarray]:
    """coverage.csv: columns t,total,<agents in plan order>; t and total finite, t
    non-decreasing, agents' values finite or empty (an absent agent)."""
    tab = read_table(path, ["t", "total", *names], "coverage.csv")
    arr = tab.matrix(0, empty_ok=True)
    if not len(arr):
        raise InputError(f"{path}: no rows; expected the coverage over time")
    lines = [ln for ln, _ in tab.rows]
    gap = np.flatnonzero(~np.isfinite(arr[:, :2]).all(axis=1))
    if len(gap):
        raise tab.fail(lines[gap[0]], "columns t,total: expected numbers")
    back = np.flatnonzero(np.diff(arr[:, 0]) < 0)
    if len(back):
        raise tab.fail(lines[back[0] + 1], "column 't': expected times in non-decreasing order")
    return {h: arr[:, k] for k, h in enumerate(tab.header)}


def read_changes(path: Path, names: list[str], m: int) -> list[tuple[float, int, str, str]]:
    """changes.csv: (t, landmark, from, to) with t finite and non-decreasing, landmark in
    0..m-1, from/to known agents."""
    tab = read_table(path, ["t", "landmark", "from", "to"], "changes.csv")
    out: list[tuple[float, int, str, str]] = []
    for ln, row in tab.rows:
        t = tab.number(ln, 0, row[0])
        if out and t < out[-1][0]:
            raise tab.fail(ln, "column 't': expected times in non-decreasing order")
        k = tab.integer(ln, 1, row[1], 0, m)
        out.append((t, k, tab.name(ln, 2, row[2], names), tab.name(ln, 3, row[3], names)))
    return out


def read_exchanges(path: Path, names: list[str]) -> list[tuple[float, str, str, int]]:
    """exchanges.csv: (t, from, to, moved) with known agents and moved >= 0."""
    tab = read_table(path, ["t", "from", "to", "moved"], "exchanges.csv")
    out = []
    for ln, row in tab.rows:
        t = tab.number(ln, 0, row[0])
        out.append((t, tab.name(ln, 1, row[1], names), tab.name(ln, 2, row[2], names),
                    tab.integer(ln, 3, row[3], 0, 2**62)))
    return out
