"""What a flight records: its result (:class:`FlightResult`), the dry run's report of each
vehicle, and the flight folder, what `covplan fly` writes, also after an abort:

    flight.csv   agent,t,x_ref,y_ref,z_ref,yaw_ref,pitch_ref,x,y,z,yaw,pitch
                 (mission clock s; world frame m, rad; pitch: the gimbal's measured pitch,
                 empty when unknown)
    flight.yaml  per vehicle: completed, aborted or left (and why, when), its role (member
                 or spare), autopilot, max and mean tracking error, final error, the frame
                 used (origin, yaw, ground offset and where they came from), gimbal, clamped
                 references, warnings, STATUSTEXTs, last battery %; the flight's outcome, its
                 on_vehicle_loss policy and every reconfiguration (who left or joined and
                 why, when, the switch time, re-planning wall time, certificate, Cov before
                 and after, closest pair, the team after); every stall of covplan's own
                 (t: mission s when it began, null before the common clock started;
                 duration s; what stalled: the process, a receive thread, every link)

A vehicle that left the team has no flight.csv rows after it left; a spare has rows from the
moment the team took it in (holding where it climbed to until its references take over).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import yaml

from covplan import __version__
from covplan.fly.options import FlyOptions
from covplan.fly.state import FrameChoice, VehicleRun, kept_texts
from covplan.io.folders import fmt, sig

HEADER = "agent,t,x_ref,y_ref,z_ref,yaw_ref,pitch_ref,x,y,z,yaw,pitch"


@dataclass
class FlightResult:
    """What a flight ends with: every vehicle's run, whether it completed (else why not), the
    references' rate (Hz); a dry run's report (dry_report of each vehicle); the team's
    reconfigurations."""

    vehicles: list[VehicleRun]
    completed: bool
    reason: str
    rate: float
    dry_run: bool = False
    report: list[dict] = field(default_factory=list)
    reconfigurations: list[dict] = field(default_factory=list)  # flight.yaml's records
    on_vehicle_loss: str = "abort"
    problems: list[str] = field(default_factory=list)  # a dry run's: one line per vehicle
    stalls: list[dict] = field(default_factory=list)  # covplan's own (covplan.fly.stalls)


def plain(x: object, digits: int | None = 6) -> object:
    """numpy scalars and arrays inside a record as plain YAML (or JSON) values; floats to
    ``digits`` significant digits (None: as they are), a non-finite one as None."""
    if isinstance(x, dict):
        return {str(k): plain(v, digits) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v, digits) for v in x]
    if isinstance(x, np.ndarray):
        return plain(x.tolist(), digits)
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        if not math.isfinite(float(x)):
            return None
        return float(x) if digits is None else float(sig(float(x), digits))
    return x


def frame_doc(fc: FrameChoice) -> dict:
    """A vehicle's frame as recorded in flight.yaml and the dry run's report."""
    return {"source": fc.source, "origin": [round(float(x), 4) for x in fc.frame.origin],
            "yaw_deg": round(math.degrees(fc.frame.yaw), 4),
            "ground_offset": round(fc.ground_offset, 4)}


def dry_report(run: VehicleRun, max_transit: float) -> dict:
    """What the dry run reports of one prepared vehicle (nothing armed): where it is, how far
    from its start and whether that is reachable (within max_transit m, the start above
    0.2 m), its frame, gimbal, limits and warnings."""
    pos = run.position_enu()
    start = run.ref["pos"][0]
    ok = pos is not None and bool(np.all(np.isfinite(pos)))
    dist = float(np.linalg.norm(start - pos)) if ok else None
    reachable = dist is not None and dist <= max_transit and start[2] > 0.2
    if run.role == "spare":  # it takes off where it is
        start, dist, reachable = pos if ok else start, 0.0 if ok else None, ok
    fc = run.frame_choice
    return {
        "name": run.name, "role": run.role, "connection": run.link.conn_str,
        "autopilot": run.link.autopilot, "mode": run.link.mode,
        "armed": run.link.armed,
        "waiting_for": run.waiting_for or None,
        "autopilot_says": run.last_text() or None,
        "position": [round(float(x), 3) for x in pos] if ok else None,
        "start": [round(float(x), 3) for x in start],
        "distance_to_start": None if dist is None else round(dist, 3),
        "reachable": bool(reachable),
        "frame": None if fc is None else frame_doc(fc),
        "gimbal": run.gimbal,
        "gimbal_limits_deg": None if run.gimbal_limits is None else
        [round(math.degrees(x), 2) for x in run.gimbal_limits],
        "limits": {k: v for k, v in run.link.params.items()},
        "exceeds": run.violations, "warnings": run.warnings,
        "fallback_streams": run.fallback}


def flight_files(res: FlightResult, opt: FlyOptions, traj_name: str) -> dict[str, str]:
    lines = [HEADER]
    vehicles = []
    for run in res.vehicles:
        for row in run.rows:
            lines.append(",".join([run.name, f"{row[0]:.4f}", *(fmt(x) for x in row[1:])]))
        err = np.array(run.errors)
        vehicles.append({
            "name": run.name,
            "role": run.role,
            "connection": run.link.conn_str,
            "autopilot": run.link.autopilot or None,
            "status": run.status,
            "reason": run.reason or None,
            "left_at": None if run.left_at is None else round(run.left_at, 3),
            "joined_at": None if run.joined_at is None else round(run.joined_at, 3),
            "battery": sig(run.link.battery, 4) if np.isfinite(run.link.battery) else None,
            "max_error": sig(err.max(), 4) if len(err) else None,
            "mean_error": sig(err.mean(), 4) if len(err) else None,
            "final_error": sig(run.final_error, 4) if np.isfinite(run.final_error) else None,
            "frame": None if run.frame_choice is None else frame_doc(run.frame_choice),
            "rest_local_ned": None if run.rest_ned is None else [sig(x, 4) for x in run.rest_ned],
            "gimbal": run.gimbal,
            "gimbal_limits_deg": None if run.gimbal_limits is None else
            [sig(math.degrees(x), 4) for x in run.gimbal_limits],
            "gimbal_clamped": run.clamped,
            "final_pitch_error_deg": sig(math.degrees(run.final_pitch_error), 4)
            if np.isfinite(run.final_pitch_error) else None,
            "captures": list(run.captures),
            "fallback_streams": list(run.fallback),
            "stream_rerequests": run.rerequests,
            "position_faults": run.link.gate.faults,  # positions refused as jumps
            "signing_refused": dict(sorted(run.link.signing_refused.items())),  # why -> count
            "warnings": list(run.warnings),
            "statustexts": kept_texts(run.link.statustexts)[0],
            "statustexts_not_kept": kept_texts(run.link.statustexts)[1],
        })
    doc = {
        "covplan": __version__,
        "trajectories": traj_name,
        "outcome": "completed" if res.completed else "aborted",
        "reason": res.reason,
        "on_vehicle_loss": res.on_vehicle_loss,
        "options": {"stream_rate": opt.stream_rate, "takeoff_altitude": opt.takeoff_altitude,
                    "link_timeout": opt.link_timeout, "max_error": opt.max_error,
                    "hold": opt.hold, "on_abort": opt.on_abort, "on_finish": opt.on_finish,
                    "accel_ff": opt.accel_ff, "ready_timeout": opt.ready_timeout,
                    "start_tolerance": opt.start_tolerance, "capture": opt.capture,
                    "battery_reserve": opt.battery_reserve, "on_leave": opt.on_leave,
                    "reconfigure_lead": opt.reconfigure_lead},
        "vehicles": vehicles,
        "reconfigurations": list(res.reconfigurations),
        "stalls": [{k: v for k, v in st.items() if k != "message"} for st in res.stalls],
    }
    return {"flight.csv": "\n".join(lines) + "\n",
            "flight.yaml": yaml.safe_dump(doc, sort_keys=False, default_flow_style=None,
                                          width=100)}
