"""A flight with reconfigurations (issue 16): its segments, and the coverage along them.

flight.yaml's ``reconfigurations`` (written by ``covplan fly`` with
``fly.on_vehicle_loss: reconfigure``) lists every leave and join: ``{t, t_switch, left,
joined, reason, replan_wall_s, certificate, cov_before, cov_after, min_separation, team}``.
The segments are the stretches of the flight between them, each flown by one team.

The coverage along the flight is evaluated from the flown poses (flight.csv: the measured
pose, the reference where it is unknown) of the team present at each instant, every
landmark counted once, by the member that sees it best there (vis of Definition 5, with the
collision term among the present members): the Cov of the best assignment at those poses.
At a Voronoi tessellation (condition 1) that is the team's Cov, so at the end of a segment
that settled it meets the record's ``cov_after``; before, it is an upper bound of what the
team's own landmark sets give (the flight does not log those sets). Pure numpy + the
planner's compiled kernel; no plotting here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from covplan.errors import InputError
from covplan.io import files
from covplan.plan import kernels
from covplan.plan.model import FootprintParams, phi

SAMPLES = 300  # instants along the flight at which the team's coverage is evaluated


@dataclass(frozen=True)
class Reconfiguration:
    """One record of flight.yaml's ``reconfigurations`` (s on the mission clock)."""

    t: float
    t_switch: float
    left: tuple[str, ...]
    joined: tuple[str, ...]
    reason: str
    team: tuple[str, ...]
    cov_before: float | None
    cov_after: float | None
    wall_s: float | None
    passed: bool | None
    min_separation: float | None


def read_reconfigurations(doc: dict, fy: Path) -> list[Reconfiguration]:
    """flight.yaml's ``reconfigurations`` (absent: none), checked: times finite and in
    order, t_switch >= t, names lists of strings; one InputError naming the key otherwise."""
    raw = doc.get("reconfigurations")
    if raw is None:
        return []
    if not isinstance(raw, list):
        raise InputError(f"{fy}: reconfigurations: expected a list of reconfigurations")
    out: list[Reconfiguration] = []
    for k, r in enumerate(raw):
        w = f"reconfigurations[{k}]"
        if not isinstance(r, dict):
            raise InputError(f"{fy}: {w}: expected a mapping")
        t = files.number(files.get(r, "t", fy, w), fy, f"{w}.t")
        ts = files.number(files.get(r, "t_switch", fy, w), fy, f"{w}.t_switch")
        if ts < t:
            raise InputError(f"{fy}: {w}.t_switch: expected a time >= t ({t:g}), got {ts:g}")
        if out and t < out[-1].t:
            raise InputError(f"{fy}: {w}.t: expected reconfigurations in time order")

        def names(key: str, where: str = w, rec: dict = r) -> tuple[str, ...]:
            v = rec.get(key, [])
            if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
                raise InputError(f"{fy}: {where}.{key}: expected a list of vehicle names")
            return tuple(v)

        def num(key: str, where: str = w, rec: dict = r) -> float | None:
            return None if rec.get(key) is None else files.number(rec[key], fy, f"{where}.{key}")

        cert = r.get("certificate")
        passed = cert.get("passed") if isinstance(cert, dict) else None
        out.append(Reconfiguration(t, ts, names("left"), names("joined"), str(r.get("reason", "")),
                                   names("team"), num("cov_before"), num("cov_after"),
                                   num("replan_wall_s"), passed if isinstance(passed, bool)
                                   else None, num("min_separation")))
    return out


def teams(initial: list[str], recs: list[Reconfiguration]) -> list[tuple[float, list[str]]]:
    """(start time, team) of every segment: the initial team from -inf, then each record's
    team (or the previous one with the leavers out and the joiners in) from its t_switch;
    a leaver is out already from the detection t."""
    out = [(-np.inf, list(initial))]
    for r in recs:
        team = list(r.team) if r.team else [n for n in out[-1][1] if n not in r.left] + [
            n for n in r.joined if n not in out[-1][1]]
        if r.left:  # gone from the detection on: its coverage stops counting then
            out.append((r.t, [n for n in out[-1][1] if n not in r.left]))
        out.append((r.t_switch, team))
    return out


def _pose(f: dict[str, np.ndarray], t: float) -> tuple[np.ndarray, float, float] | None:
    """A vehicle's flown position, yaw and pitch at t (the reference where the measured pose
    is unknown), or None outside its rows."""
    tt = f["t"]
    if not len(tt) or t < tt[0] - 1e-9 or t > tt[-1] + 1e-9:
        return None
    k = int(np.clip(np.searchsorted(tt, t), 0, len(tt) - 1))
    p = f["pos"][k] if np.isfinite(f["pos"][k]).all() else f["ref"][k]
    yaw = f["yaw"][k] if np.isfinite(f["yaw"][k]) else f["yaw_ref"][k]
    pitch = f["pitch"][k] if "pitch" in f and np.isfinite(f["pitch"][k]) else f.get(
        "pitch_ref", np.zeros(len(tt)))[k]
    return p, float(yaw), float(pitch)


def team_coverage(flight: dict[str, dict[str, np.ndarray]], initial: list[str],
                  recs: list[Reconfiguration], landmarks_p: np.ndarray, landmarks_v: np.ndarray,
                  fps: dict[str, FootprintParams], rho: float, samples: int = SAMPLES
                  ) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray]:
    """Coverage of the team present along the flight (see the module docstring).

    Returns t (K,) s, the vehicle names (every vehicle of the flight), per vehicle its share
    (K, V) (NaN while not in the team) and the landmarks it is best at (K, V) int."""
    names = list(flight)
    t0 = min(float(f["t"][0]) for f in flight.values() if len(f["t"]))
    t1 = max(float(f["t"][-1]) for f in flight.values() if len(f["t"]))
    marks = [x for r in recs for x in (r.t, r.t_switch)]
    grid = np.unique(np.concatenate([np.linspace(t0, t1, samples),
                                     [x for x in marks if t0 <= x <= t1]]))
    seg = teams(initial, recs)
    LP = np.ascontiguousarray(landmarks_p, dtype=np.float64)
    LV = np.ascontiguousarray(landmarks_v, dtype=np.float64)
    FP = np.array([fps[n].as_array() for n in names])
    share = np.full((len(grid), len(names)), np.nan)
    count = np.zeros((len(grid), len(names)), dtype=np.int64)
    for k, t in enumerate(grid):
        team = [s for s_t, s in seg if s_t <= t + 1e-9][-1]
        P = np.zeros((len(names), 3))
        U = np.tile([1.0, 0.0, 0.0], (len(names), 1))
        present = np.zeros(len(names), dtype=np.bool_)
        for i, n in enumerate(names):
            pose = _pose(flight[n], t) if n in team else None
            if pose is None:
                continue
            p, yaw, pitch = pose
            P[i] = p
            U[i] = [np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)]
            present[i] = True
        if not present.any():
            continue
        phis = np.array([float(phi(P[i], P[present & (np.arange(len(names)) != i)], rho).sum())
                         if present[i] else 0.0 for i in range(len(names))])
        vis, who = kernels.best_visibility(P, U, FP, phis, present, LP, LV)
        share[k, present] = np.bincount(who, weights=vis, minlength=len(names))[present]
        count[k] = np.bincount(who, minlength=len(names))
    return grid, names, share, count
