"""``covplan export``: a trajectory folder -> per-vehicle missions and map files.

    <vehicle>.plan       QGroundControl plan (mission + keep-in fence)         --format qgc
    <vehicle>.waypoints  QGC WPL 110 mission (MAVProxy, Mission Planner, QGC)  --format mission
    fleet.kml            paths, final poses, view directions, fence            --format kml
    fleet.geojson        the same as a GeoJSON FeatureCollection               --format geojson
    export.yaml          always: the settings, every vehicle's home, speed, start delay and
                         modelled duration, the fence and its altitude, the separation check
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import yaml

from covplan import __version__
from covplan.errors import InputError
from covplan.export import maps, qgc
from covplan.export.items import (
    NO_GEO,
    ExportOptions,
    VehicleMission,
    heading_deg,
    px4_alt_acceptance,
    vehicle_mission,
)
from covplan.export.timing import Separation, check, suggest_stagger
from covplan.io.folders import sig
from covplan.io.geo import world_to_lla
from covplan.mission import Mission
from covplan.smooth.folder import Trajectories

FORMATS = ("qgc", "mission", "kml", "geojson")
FENCE_ALT_PARAM = {"px4": "GF_MAX_VER_DIST", "ardupilot": "FENCE_ALT_MAX"}
ALTITUDE_FRAME = ("MAV_FRAME_GLOBAL_RELATIVE_ALT: m above home, the launch point on the ground "
                  "(world z = 0)")
PX4_GROUND = ("the files are MAV_FRAME_GLOBAL_RELATIVE_ALT (m above home, the launch point on the "
              "ground, world z = 0); covplan upload writes them MAV_FRAME_GLOBAL: the vehicle's "
              "own ground altitude (GLOBAL_POSITION_INT, m AMSL) plus the height, because PX4 "
              "moves its home altitude for 120 s after takeoff")


@dataclass
class ExportResult:
    vehicles: list[VehicleMission]
    separation: Separation
    suggested_stagger: float | None
    files: dict[str, str]


def parse_formats(text: str) -> tuple[str, ...]:
    got = tuple(f.strip() for f in text.split(",") if f.strip())
    bad = [f for f in got if f not in FORMATS]
    if bad or not got:
        raise InputError(f"--format: expected a comma-separated list of {', '.join(FORMATS)}, "
                         f"got {text!r}")
    return tuple(f for f in FORMATS if f in got)


def export_fleet(traj: Trajectories, m: Mission, opt: ExportOptions,
                 formats: tuple[str, ...] = FORMATS) -> ExportResult:
    geo = m.geo
    if geo is None:
        raise InputError(f"{m.source}: {NO_GEO}")
    vms = [vehicle_mission(n, traj.agents[n], m, opt, k * opt.stagger)
           for k, n in enumerate(traj.names)]
    plans = {vm.name: (vm.legs, vm.speed, vm.home) for vm in vms}
    sep = check(plans, m.collision.rho, opt.land_speed, opt.check_dt)
    suggestion = suggest_stagger(plans, {vm.name: vm.departure for vm in vms}, m.collision.rho,
                                 opt.land_speed, opt.check_dt, opt.stagger) if sep.below else None
    D = {a.name: a.footprint.D for a in m.agents}
    D.update({e.join.name: e.join.footprint.D for e in m.events if e.join is not None})
    view = {vm.name: D.get(vm.name, m.footprint.D) for vm in vms}
    files: dict[str, str] = {}
    for vm in vms:
        if "qgc" in formats:
            files[f"{vm.name}.plan"] = qgc.plan_json(vm.items, vm.autopilot, vm.home_lla, vm.speed,
                                                     [tuple(p) for p in vm.fence])
        if "mission" in formats:
            files[f"{vm.name}.waypoints"] = qgc.wpl_text([vm.home_item] + vm.items)
    if "kml" in formats:
        files["fleet.kml"] = maps.kml_text(vms, geo, view, m.name)
    if "geojson" in formats:
        files["fleet.geojson"] = maps.geojson_text(vms, geo, view)
    files["export.yaml"] = _manifest(traj, m, opt, formats, vms, sep, suggestion)
    return ExportResult(vms, sep, suggestion, files)


def place(where: tuple[float, float, float], m: Mission) -> dict:
    lla = world_to_lla(np.array([where]), m.geo)[0]  # type: ignore[arg-type]
    return {"world": [sig(x, 6) for x in where], "lat": round(float(lla[0]), 7),
            "lon": round(float(lla[1]), 7)}


def _manifest(traj: Trajectories, m: Mission, opt: ExportOptions, formats: tuple[str, ...],
              vms: list[VehicleMission], sep: Separation, suggestion: float | None) -> str:
    geo = m.geo
    assert geo is not None
    vehicles = []
    for vm in vms:
        f = vm.waypoints[-1]
        lla = world_to_lla(f[None], geo)[0]
        vehicles.append({
            "name": vm.name,
            "files": [n for n in (f"{vm.name}.plan" if "qgc" in formats else None,
                                  f"{vm.name}.waypoints" if "mission" in formats else None) if n],
            "home": list(vm.home_lla), "items": len(vm.items), "waypoints": len(vm.waypoints),
            "speed": vm.speed, "start_delay": sig(vm.delay, 6),
            "modelled_duration": sig(sep.durations[vm.name], 6),
            "final": {"lat": round(float(lla[0]), 7), "lon": round(float(lla[1]), 7),
                      "height": sig(f[2], 6), "heading_deg": round(heading_deg(vm.final_yaw, geo), 3),
                      "camera_pitch_deg": round(math.degrees(vm.final_pitch), 3)},
        })
    fence = None
    if vms and len(vms[0].fence):
        fence = {"polygon": [[float(a), float(b)] for a, b in vms[0].fence],
                 "alt_max": vms[0].fence_alt_max, "margin": opt.fence_margin,
                 "alt_max_parameter": FENCE_ALT_PARAM[opt.autopilot]}
    doc = {
        "covplan": __version__,
        "mission": m.name,
        "trajectories": traj.folder.name,
        "formats": list(formats),
        "qgc_format": qgc.QGC_VERSION,
        "autopilot": opt.autopilot,
        "altitude_frame": PX4_GROUND if (opt.autopilot == "px4"
                                         and opt.px4_altitude == "ground") else ALTITUDE_FRAME,
        "px4_altitude": opt.px4_altitude if opt.autopilot == "px4" else None,
        "geo": {"lat": geo.lat, "lon": geo.lon, "alt": geo.alt, "heading": geo.heading},
        "options": {"tolerance": opt.tolerance, "yaw_tolerance": opt.yaw_tolerance,
                    "speed": opt.speed, "acceptance_radius": opt.acceptance_radius,
                    "capture": opt.capture, "stagger": opt.stagger,
                    "fence_margin": opt.fence_margin, "px4_altitude": opt.px4_altitude,
                    "px4_heading_height": opt.px4_heading_height,
                    "px4_alt_acceptance": opt.px4_alt_acceptance,
                    "takeoff_altitude": opt.takeoff_altitude, "hold": opt.hold,
                    "on_finish": opt.on_finish},
        "vehicles": vehicles,
        "fence": fence,
        # what covplan upload sets beside the fence (items.px4_alt_acceptance)
        "parameters": {"NAV_MC_ALT_RAD": px4_alt_acceptance(opt)} if opt.autopilot == "px4"
        else {},
        "separation": {
            "model": "straight legs at each mission's speed from a common start (plus stagger)",
            "min": sig(sep.min_distance, 6) if math.isfinite(sep.min_distance) else None,
            "pair": list(sep.pair) if sep.pair else None, "t": sig(sep.t, 6), "rho": sep.rho,
            "below_rho": [{"pair": [c.a, c.b], "from": sig(c.t_from, 6), "to": sig(c.t_to, 6),
                           "distance": sig(c.distance, 6), "t": sig(c.t, 6),
                           "where": place(c.where, m)} for c in sep.below],
            "suggested_stagger": suggestion,
        },
        # the certificate of the plan the trajectories come from (smooth.yaml's record)
        "plan_certificate": traj.doc.get("plan_certificate"),
    }
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)
