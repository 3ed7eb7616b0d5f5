"""What ``covplan watch -o FLIGHT_DIR`` writes of a team whose agents fly: the flight folder of
``covplan fly`` (flight.csv, flight.yaml: written by fly's own writer,
:func:`covplan.fly.folder.flight_files`) rebuilt from the flight messages the agents send, and
beside it what ``covplan report`` reads with it: ``FLIGHT_DIR-traj`` (the references each
agent streamed to its vehicle, as heard) and ``FLIGHT_DIR-plan`` (the plan folder of what was
observed, as a watch of agents that only plan writes).

Times are the team's clock: 0 when the team began to integrate (every vehicle at its start),
each agent's flight clock shifted by the ``t0`` its messages carry. A vehicle holding at its
start for the others has rows before 0. A flight message lost (or a stretch the watch did not
hear) is a gap in that vehicle's rows: no row is made up. A vehicle whose agent went silent
(its token gone without its goodbye) is recorded as fly records a vehicle that left: status
``left``, at its last row heard.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # fly's modules are imported where used: the watch starts without them
    from covplan.fly.folder import FlightResult
    from covplan.fly.options import FlyOptions
    from covplan.fly.state import VehicleRun

ROW = 11  # values per flight.csv row after the vehicle's name (t first)


@dataclass
class Heard:
    """What the watch heard of one agent's flight: the flight log's rows (each (ROW,) in the
    agent's flight clock, s), the tracking errors fly kept of them (m), the last header
    (phase, status, reason, left_at, final, t0) and the vehicle's last record."""

    rows: list[np.ndarray] = field(default_factory=list)
    errors: list[np.ndarray] = field(default_factory=list)  # fly's tracking errors, m
    header: dict = field(default_factory=dict)
    vehicle: dict = field(default_factory=dict)
    t0: float | None = None  # s of the agent's flight clock when the team began
    final: bool = False

    def add(self, h: dict, rows: np.ndarray, errors: np.ndarray | None = None) -> None:
        if self.final:
            return
        if errors is not None and len(errors):
            self.errors.append(errors)
        self.header = h
        if isinstance(h.get("t0"), (int, float)):
            self.t0 = float(h["t0"])
        if isinstance(h.get("vehicle"), dict):
            self.vehicle = h["vehicle"]
        if len(rows):
            self.rows.append(rows)
        self.final = bool(h.get("final"))


@dataclass
class _Gate:
    faults: int = 0


@dataclass
class HeardLink:
    """The parts of a vehicle's link (covplan.fly.link.VehicleLink) that flight.yaml records,
    as the agent last sent them."""

    conn_str: str = ""
    autopilot: str = ""
    battery: float = float("nan")
    gate: _Gate = field(default_factory=_Gate)
    signing_refused: dict = field(default_factory=dict)
    statustexts: list = field(default_factory=list)


def _num(x: object) -> float:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else math.nan


def team_rows(heard: Heard) -> np.ndarray:
    """(R, ROW) rows on the team's clock, in time order, a row heard twice once."""
    if not heard.rows:
        return np.zeros((0, ROW))
    a = np.concatenate(heard.rows).reshape(-1, ROW)
    a = a[np.isfinite(a[:, 0])]
    a[:, 0] -= heard.t0 or 0.0
    a = a[np.argsort(a[:, 0], kind="stable")]
    keep = np.concatenate([[True], np.diff(a[:, 0]) > 0]) if len(a) else np.zeros(0, bool)
    return a[keep]


def vehicle_run(name: str, heard: Heard, alive: bool, bye: bool, end_reason: str) -> VehicleRun:
    """The vehicle's run (what fly's writer reads) from what was heard."""
    from covplan.fly.state import FrameChoice, VehicleRun
    from covplan.io.geo import LocalFrame

    v, h = heard.vehicle, heard.header
    link = HeardLink(str(v.get("connection") or ""), str(v.get("autopilot") or ""),
                     _num(v.get("battery")), _Gate(int(v.get("position_faults") or 0)),
                     dict(v.get("signing_refused") or {}), list(v.get("statustexts") or []))
    run = VehicleRun(name, link, None, {})  # type: ignore[arg-type]  # the link as heard
    rows = team_rows(heard)
    run.rows = [tuple(float(x) for x in r) for r in rows]
    if heard.errors:
        err = np.concatenate(heard.errors)
        run.errors = [float(e) for e in err[np.isfinite(err)]]
    t0 = heard.t0 or 0.0
    run.role = str(v.get("role") or "member")
    run.status = str(h.get("status") or "not flown")
    run.reason = str(h.get("reason") or "")
    left = h.get("left_at")
    run.left_at = None if not isinstance(left, (int, float)) else float(left) - t0
    joined = v.get("joined_at")
    run.joined_at = None if not isinstance(joined, (int, float)) else float(joined) - t0
    last = float(rows[-1, 0]) if len(rows) else None
    if not heard.final:
        if not alive and not bye:  # its token went without a goodbye: it died, or was cut off
            run.status, run.left_at = "left", last
            run.reason = ("its agent went silent (its process died, or it was cut off from the "
                          "ground): nothing heard of the vehicle after"
                          + (f" t={last:.2f} s" if last is not None else " it started"))
        else:
            run.reason = (run.reason + "; " if run.reason else "") + (
                f"the watch ended ({end_reason}) before the flight did" if alive else
                "its agent left before the end of its flight was heard")
    run.left = run.status == "left"
    run.final_error = _num(v.get("final_error"))
    fr = v.get("frame")
    if isinstance(fr, dict):
        run.frame_choice = FrameChoice(
            LocalFrame(tuple(float(x) for x in fr.get("origin", (0, 0, 0))),  # type: ignore[arg-type]
                       float(fr.get("yaw") or 0.0)),
            str(fr.get("source") or "none"), float(fr.get("ground_offset") or 0.0))
    rest = v.get("rest_ned")
    run.rest_ned = None if rest is None else np.array([_num(x) for x in rest])
    run.gimbal = str(v.get("gimbal") or "none")
    gl = v.get("gimbal_limits")
    run.gimbal_limits = None if gl is None else (float(gl[0]), float(gl[1]))
    run.clamped = int(v.get("clamped") or 0)
    run.final_pitch_error = _num(v.get("final_pitch_error"))
    run.captures = list(v.get("captures") or [])
    run.fallback = list(v.get("fallback") or [])
    run.rerequests = int(v.get("rerequests") or 0)
    run.warnings = list(v.get("warnings") or [])
    return run


def flight_result(runs: list[VehicleRun], rate: float, end_reason: str) -> FlightResult:
    from covplan.fly.folder import FlightResult

    done = [r for r in runs if r.status == "completed"]
    completed = bool(runs) and len(done) == len(runs)
    other = next((r for r in runs if r.status != "completed"), None)
    reason = "completed" if completed else (
        f"{len(done)} of {len(runs)} vehicles completed; vehicle '{other.name}' {other.status}"
        + (f": {other.reason}" if other and other.reason else "") + f" ({end_reason})"
        if other is not None else f"no vehicle flew ({end_reason})")
    return FlightResult(runs, completed, reason, rate)


def traj_files(runs: list[VehicleRun], starts: dict[str, tuple[np.ndarray, np.ndarray]],
               plan_name: str, speed: float, accel: float, yaw_rate: float, rate: float
               ) -> dict[str, str]:
    """The references flown as a trajectory folder (trajectories.csv's columns): at the times
    of the rows heard, velocity and acceleration by finite differences over them; a vehicle
    with no row heard holds its start at t = 0. smooth.yaml says ``source: watch`` (report
    then checks the agents against the plan's, not the endpoints: live references trail the
    plan)."""
    import yaml

    from covplan import __version__
    from covplan.io.folders import fmt, sig
    from covplan.smooth.folder import COLUMNS

    lines = [",".join(COLUMNS)]
    agents = []
    for run in runs:
        a = np.array(run.rows, dtype=float).reshape(-1, ROW)
        if len(a):
            t, pos, yaw, pitch = a[:, 0], a[:, 1:4], a[:, 4], a[:, 5]
        else:
            p, u = starts[run.name]
            t, pos = np.zeros(1), p.reshape(1, 3)
            yaw = np.array([math.atan2(u[1], u[0])])
            pitch = np.array([math.asin(max(-1.0, min(1.0, float(u[2]))))])
        if len(t) > 1:
            vel = np.gradient(pos, t, axis=0)
            acc = np.gradient(vel, t, axis=0)
            yr = np.gradient(np.unwrap(yaw), t)
        else:
            vel, acc, yr = np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1)
        for k in range(len(t)):
            lines.append(",".join([run.name, f"{t[k]:.4f}", *(fmt(x) for x in pos[k]),
                                   *(fmt(x) for x in vel[k]), *(fmt(x) for x in acc[k]),
                                   fmt(yaw[k]), fmt(yr[k]), fmt(pitch[k])]))
        agents.append({"name": run.name, "rows": int(len(t)),
                       "start": sig(float(t[0]), 6), "end": sig(float(t[-1]), 6),
                       "final": {"position": [sig(x, 9) for x in pos[-1]],
                                 "yaw": sig(yaw[-1], 9), "pitch": sig(pitch[-1], 9)}})
    doc = {"covplan": __version__, "plan": plan_name, "source": "watch",
           "parameters": {"speed": speed, "accel": accel, "yaw_rate": yaw_rate, "rate": rate},
           "agents": agents}
    return {"trajectories.csv": "\n".join(lines) + "\n",
            "smooth.yaml": yaml.safe_dump(doc, sort_keys=False, default_flow_style=None,
                                          width=100)}


def sibling_names(output: Path) -> tuple[Path, Path]:
    """The plan and trajectory folders beside the flight folder ``output``."""
    real = Path(output).resolve()
    return real.parent / f"{real.name}-plan", real.parent / f"{real.name}-traj"


def flight_folders(runs: list[VehicleRun], starts: dict[str, tuple[np.ndarray, np.ndarray]],
                   output: Path, plan_files: dict, fly: FlyOptions, speed: float,
                   accel: float, yaw_rate: float, end_reason: str
                   ) -> list[tuple[Path, dict, str]]:
    """The three folders to write, in order (plan, trajectories, flight: the flight folder,
    which names the others, last): (path, files, kind)."""
    from covplan.fly.folder import flight_files

    plan_dir, traj_dir = sibling_names(output)
    rate = float(fly.stream_rate)
    traj = traj_files(runs, starts, plan_dir.name, speed, accel, yaw_rate, rate)
    res = flight_result(runs, rate, end_reason)
    return [(plan_dir, plan_files, "plan"), (traj_dir, traj, "traj"),
            (Path(output), flight_files(res, fly, traj_dir.name), "flight")]
