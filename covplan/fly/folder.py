"""The flight folder: what `covplan fly` writes, also after an abort.

    flight.csv   agent,t,x_ref,y_ref,z_ref,yaw_ref,pitch_ref,x,y,z,yaw,pitch
                 (mission clock s; world frame m, rad; pitch: the gimbal's measured pitch,
                 empty when unknown)
    flight.yaml  per vehicle: completed, aborted or left (and why, when), its role (member
                 or spare), autopilot, max and mean tracking error, final error, the frame
                 used (origin, yaw, ground offset and where they came from), gimbal, clamped
                 references, warnings, STATUSTEXTs, last battery %; the flight's outcome, its
                 on_vehicle_loss policy and every reconfiguration (who left or joined and
                 why, when, the switch time, re-planning wall time, certificate, Cov before
                 and after, closest pair, the team after)

A vehicle that left the team has no flight.csv rows after it left; a spare has rows from the
moment the team took it in (holding where it climbed to until its references take over).
"""

from __future__ import annotations

import math

import numpy as np
import yaml

from covplan import __version__
from covplan.fly.fly import FlightResult, FlyOptions, frame_doc
from covplan.io.folders import fmt, sig

HEADER = "agent,t,x_ref,y_ref,z_ref,yaw_ref,pitch_ref,x,y,z,yaw,pitch"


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
            "warnings": list(run.warnings),
            "statustexts": list(run.link.statustexts),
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
    }
    return {"flight.csv": "\n".join(lines) + "\n",
            "flight.yaml": yaml.safe_dump(doc, sort_keys=False, default_flow_style=None,
                                          width=100)}
