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

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from covplan import __version__
from covplan.errors import InputError
from covplan.io.folders import csv_text, fmt, sig, vec
from covplan.io.landmarks import Landmarks, read_landmarks
from covplan.plan.planner import PlanResult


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
    present = result.present
    grad_max = float(result.gradients[present].max()) if present.any() else 0.0
    tol = float(result.params["planner"]["grad_tol"])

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
        "voronoi": {
            "max_vis_gap": sig(result.max_vis_gap, 4),
            "min_gain": result.params["planner"]["exchange"]["min_gain"],
            "max_gradient": sig(grad_max, 4),
            "gradient_tol": tol,
            **({"sight_violations": result.sight_violations}
               if result.blocked is not None else {}),
            "passed": bool(result.gap_within and result.sight_violations == 0 and all(
                a["held"] or max(a["gradient_p"], a["gradient_u"]) <= tol
                for a in agents if a["present"])),
        },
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


@dataclass(frozen=True)
class PlanData:
    """A plan folder read back. Paths per agent: t (R,), positions (R, 3), directions (R, 3)."""

    folder: Path
    doc: dict
    names: list[str]
    paths: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]
    landmarks: Landmarks
    owner: np.ndarray


def _need(folder: Path, name: str) -> Path:
    p = folder / name
    if not p.exists():
        raise InputError(f"{folder}: not a plan folder ({name} is missing)")
    return p


def read_plan(folder: Path) -> PlanData:
    """Read a plan folder; every malformed part is a one-line InputError naming the file."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such plan folder")
    py = _need(folder, "plan.yaml")
    try:
        doc = yaml.safe_load(py.read_text())
    except yaml.YAMLError:
        raise InputError(f"{py}: not valid YAML") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("agents"), list):
        raise InputError(f"{py}: malformed plan (expected a mapping with 'agents')")
    try:
        names = [str(a["name"]) for a in doc["agents"]]
    except (KeyError, TypeError):
        raise InputError(f"{py}: malformed plan (agents[].name missing)") from None
    paths = read_paths(_need(folder, "paths.csv"), names)
    lm = read_landmarks(_need(folder, "landmarks.ply"))
    owner = read_assignment(_need(folder, "assignment.csv"), names, len(lm))
    return PlanData(folder, doc, names, paths, lm, owner)


def read_paths(path: Path, names: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    cols = ["agent", "t", "x", "y", "z", "ux", "uy", "uz"]
    with open(path, newline="") as fh:
        rd = csv.reader(fh)
        header = next(rd, None)
        if header != cols:
            raise InputError(f"{path}: expected columns {','.join(cols)}, got "
                             f"{','.join(header or [])}")
        per: dict[str, list[list[float]]] = {}
        for ln, row in enumerate(rd, start=2):
            if len(row) != len(cols):
                raise InputError(f"{path}: line {ln}: expected {len(cols)} fields, got {len(row)}")
            if row[0] not in names:
                raise InputError(f"{path}: line {ln}: unknown agent '{row[0]}'")
            try:
                vals = [float(x) for x in row[1:]]
            except ValueError:
                raise InputError(f"{path}: line {ln}: expected numbers") from None
            if not np.isfinite(vals).all():
                raise InputError(f"{path}: line {ln}: NaN or infinite value")
            per.setdefault(row[0], []).append(vals)
    out = {}
    for name, rows in per.items():
        a = np.array(rows)
        if (np.diff(a[:, 0]) < 0).any():
            raise InputError(f"{path}: rows of agent '{name}' are not in time order")
        out[name] = (a[:, 0], a[:, 1:4], a[:, 4:7])
    if not out:
        raise InputError(f"{path}: no path rows")
    return out


def read_assignment(path: Path, names: list[str], m: int) -> np.ndarray:
    owner = np.full(m, -1, dtype=np.int64)
    index = {n: k for k, n in enumerate(names)}
    with open(path, newline="") as fh:
        rd = csv.reader(fh)
        if next(rd, None) != ["landmark", "agent"]:
            raise InputError(f"{path}: expected columns landmark,agent")
        for ln, row in enumerate(rd, start=2):
            try:
                k = int(row[0])
                owner[k] = index[row[1]]
            except (ValueError, IndexError, KeyError):
                raise InputError(f"{path}: line {ln}: expected a landmark index and an agent "
                                 "name") from None
    if (owner < 0).any():
        raise InputError(f"{path}: landmark {int(np.argmax(owner < 0))} has no owner")
    return owner

