"""The trajectory folder: what `covplan smooth` writes and `covplan fly` reads.

    trajectories.csv  agent,t,x,y,z,vx,vy,vz,ax,ay,az,yaw,yaw_rate,pitch
                      (mission clock, s; ENU, SI units; every 1/rate s)
    smooth.yaml       parameters, per agent timing and bounds reached, fleet separation

Each agent's rows run from its departure (its planner start; a delayed agent holds its start
pose until it goes) to the common end, holding its final pose after arrival; an agent that
leaves mid-mission ends with its own trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from covplan import __version__
from covplan.errors import InputError
from covplan.io import files
from covplan.io.files import read_table, yaml_mapping
from covplan.io.folders import fmt, sig
from covplan.smooth.smooth import SmoothOptions, SmoothResult

COLUMNS = ["agent", "t", "x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "yaw", "yaw_rate",
           "pitch"]


def traj_files(res: SmoothResult, opt: SmoothOptions, plan_folder: Path,
               leavers: set[str], uncertified: list[str] | None = None) -> dict[str, str]:
    """trajectories.csv and smooth.yaml; ``uncertified``: the plan's failed certificate
    checks (covplan.plan.folder.certificate_failures), recorded as plan_certificate."""
    end = max(a.start + a.delay + a.duration for a in res.agents)
    k_end = int(round(end * res.rate))
    lines = [",".join(COLUMNS)]
    agents_doc = []
    for a in res.agents:
        k0 = int(round(a.start * res.rate))
        k_go = int(round((a.start + a.delay) * res.rate))
        k_last = k_go + len(a.t) - 1 if a.name in leavers else k_end
        for k in range(k0, k_last + 1):
            j = min(max(k - k_go, 0), len(a.t) - 1)
            moving = 0 <= k - k_go < len(a.t)
            v = a.velocity[j] if moving else np.zeros(3)
            acc = a.acceleration[j] if moving else np.zeros(3)
            yr = a.yaw_rate[j] if moving else 0.0
            p = a.position[j]
            lines.append(",".join([a.name, f"{k / res.rate:.6f}", fmt(p[0]), fmt(p[1]), fmt(p[2]),
                                   fmt(v[0]), fmt(v[1]), fmt(v[2]), fmt(acc[0]), fmt(acc[1]),
                                   fmt(acc[2]), fmt(a.yaw[j]), fmt(yr), fmt(a.pitch[j])]))
        speed = np.linalg.norm(a.velocity, axis=1)
        agents_doc.append({
            "name": a.name, "start": sig(a.start, 6), "delay": sig(a.delay, 6),
            "duration": sig(a.duration, 6), "path_length": sig(a.length, 6),
            "waypoints": a.waypoints, "hold": a.hold,
            "max_speed": sig(speed.max(), 6),
            "max_acceleration": sig(np.linalg.norm(a.acceleration, axis=1).max(), 6),
            "max_yaw_rate": sig(np.abs(a.yaw_rate).max(), 6),
            "max_deviation": sig(a.max_deviation, 6),
            "final": {"position": [sig(x, 9) for x in a.position[-1]], "yaw": sig(a.yaw[-1], 9),
                      "pitch": sig(a.pitch[-1], 9)},
        })
    doc = {
        "covplan": __version__,
        "plan": plan_folder.name,
        "parameters": {"speed": opt.speed, "accel": opt.accel, "yaw_rate": opt.yaw_rate,
                       "rate": opt.rate, "thin": opt.thin},
        "duration": sig(k_end / res.rate, 6),
        "agents": agents_doc,
        "separation": {
            "min": sig(res.min_separation, 6) if np.isfinite(res.min_separation) else None,
            "pair": list(res.min_pair) if res.min_pair else None,
            "t": sig(res.min_t, 6), "rho": res.rho, "required": sig(res.required_separation, 6),
            "tolerance": opt.tolerance},
        # how the team was put on one clock: smooth.sync's setting and what it chose
        "sync": {"setting": opt.sync, "agents": res.synced,
                 **({"reason": res.sync_reason} if res.sync_reason else {})},
        "resolutions": res.resolutions,
        "plan_certificate": {"passed": not uncertified, "failed": list(uncertified or [])},
    }
    return {"trajectories.csv": "\n".join(lines) + "\n",
            "smooth.yaml": yaml.safe_dump(doc, sort_keys=False, default_flow_style=None,
                                          width=100)}


@dataclass(frozen=True)
class Trajectories:
    """A trajectory folder read back: per agent the columns of trajectories.csv as arrays
    (t (T,), pos (T, 3), vel (T, 3), acc (T, 3), yaw (T,), yaw_rate (T,), pitch (T,))."""

    folder: Path
    doc: dict
    agents: dict[str, dict[str, np.ndarray]]

    @property
    def names(self) -> list[str]:
        return list(self.agents)

    @property
    def rate(self) -> float:
        return float(self.doc["parameters"]["rate"])


def read_trajectories(folder: Path, agents: list[str] | None = None) -> Trajectories:
    """Read a trajectory folder: smooth.yaml (parameters.rate > 0, agents with unique names)
    and trajectories.csv (exact header, finite numbers, times increasing per agent, the same
    agents as smooth.yaml) and, given ``agents`` (the names a mission flies), every one of
    them present; every failure one InputError line naming file and line or key."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such trajectory folder")
    for name in ("trajectories.csv", "smooth.yaml"):
        if not (folder / name).exists():
            raise InputError(f"{folder}: not a trajectory folder ({name} is missing)")
    sy = folder / "smooth.yaml"
    doc = yaml_mapping(sy, "smooth.yaml", ("parameters", "agents"))
    files.number(files.get(doc["parameters"], "rate", sy, "parameters"), sy, "parameters.rate",
                 lo=1e-9)
    if not isinstance(doc["agents"], list) or not doc["agents"]:
        raise InputError(f"{sy}: agents: expected a non-empty list of agents")
    names = [files.string(files.get(a, "name", sy, f"agents[{i}]"), sy, f"agents[{i}].name")
             for i, a in enumerate(doc["agents"])]
    files.unique_names(names, sy, "agents")
    path = folder / "trajectories.csv"
    tab = read_table(path, COLUMNS, "trajectories.csv")
    known = set(names)
    absent = [n for n in agents or [] if n not in known]
    if absent:
        raise InputError(f"{path}: no rows for agent(s) {', '.join(absent)} that the mission "
                         f"names (agents here: {', '.join(names)})")
    agent = tab.agents(names)
    vals = tab.matrix(1)
    who = np.array(agent, dtype=object)
    per_agent = {}
    for name in names:
        sel = np.flatnonzero(who == name)
        if not len(sel):
            raise InputError(f"{path}: agent '{name}' (in smooth.yaml) has no rows; expected "
                             "rows for every agent")
        a = vals[sel]
        back = np.flatnonzero(np.diff(a[:, 0]) <= 0)
        if len(back):
            raise tab.fail(tab.rows[sel[back[0] + 1]][0], f"agent '{name}': expected times in "
                           "increasing order")
        per_agent[name] = {"t": a[:, 0], "pos": a[:, 1:4], "vel": a[:, 4:7],
                           "acc": a[:, 7:10], "yaw": a[:, 10], "yaw_rate": a[:, 11],
                           "pitch": a[:, 12]}
    return Trajectories(folder, doc, per_agent)
