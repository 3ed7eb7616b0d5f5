"""Map files of a fleet's missions: GeoJSON (RFC 7946) and KML (Google Earth, QGroundControl).

Per vehicle: its waypoint path (what the uploaded mission flies), its final pose as a point
with heading (deg from true north) and camera pitch (deg, up positive), and its view direction
as a line from the final pose along the camera axis, ``view`` m long (the footprint's optimal
viewing distance D); plus the keep-in fence polygon. Heights are metres above the launch
ground (the world frame's z = 0): GeoJSON's third coordinate, KML's relativeToGround.
"""

from __future__ import annotations

import json
import math

import numpy as np

from covplan.export.items import VehicleMission, heading_deg
from covplan.io.geo import Geo, world_to_lla

COLOURS = ["ff0000ff", "ff00ff00", "ffff0000", "ff00ffff", "ffff00ff", "ffffff00", "ff0080ff",
           "ff8000ff"]  # KML aabbggrr


def _view_end(vm: VehicleMission, view: float) -> np.ndarray:
    y, p = vm.final_yaw, vm.final_pitch
    u = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])
    return vm.waypoints[-1] + view * u


def _lonlatz(points: np.ndarray, geo: Geo) -> list[list[float]]:
    lla = world_to_lla(np.atleast_2d(points), geo)
    return [[round(float(lo), 8), round(float(la), 8), round(float(z), 3)]
            for (la, lo, _), z in zip(lla, np.atleast_2d(points)[:, 2], strict=True)]


def geojson_text(vms: list[VehicleMission], geo: Geo, view: dict[str, float]) -> str:
    feats = []
    for vm in vms:
        final = vm.waypoints[-1]
        props = {"vehicle": vm.name, "heading_deg": round(heading_deg(vm.final_yaw, geo), 3),
                 "pitch_deg": round(math.degrees(vm.final_pitch), 3),
                 "height_m": round(float(final[2]), 3)}
        feats.append({"type": "Feature", "properties": {"vehicle": vm.name, "kind": "path",
                                                        "speed_m_s": vm.speed},
                      "geometry": {"type": "LineString",
                                   "coordinates": _lonlatz(vm.waypoints, geo)}})
        feats.append({"type": "Feature", "properties": {**props, "kind": "final_pose"},
                      "geometry": {"type": "Point", "coordinates": _lonlatz(final, geo)[0]}})
        feats.append({"type": "Feature", "properties": {**props, "kind": "view",
                                                        "length_m": view[vm.name]},
                      "geometry": {"type": "LineString", "coordinates": _lonlatz(
                          np.vstack([final, _view_end(vm, view[vm.name])]), geo)}})
    if vms and len(vms[0].fence):
        ring = [[float(lon), float(lat)] for lat, lon in vms[0].fence[::-1]]  # RFC 7946: ccw
        feats.append({"type": "Feature", "properties": {"kind": "fence",
                                                        "alt_max_m": vms[0].fence_alt_max},
                      "geometry": {"type": "Polygon", "coordinates": [ring + [ring[0]]]}})
    return json.dumps({"type": "FeatureCollection", "features": feats}, indent=1) + "\n"


def kml_text(vms: list[VehicleMission], geo: Geo, view: dict[str, float], name: str) -> str:
    import simplekml

    simplekml.Kml.resetidcounter()  # ids from 0 in every file: the same input, the same file
    kml = simplekml.Kml(name=name)
    rel = simplekml.AltitudeMode.relativetoground
    for k, vm in enumerate(vms):
        colour = COLOURS[k % len(COLOURS)]
        folder = kml.newfolder(name=vm.name)
        path = folder.newlinestring(name=f"{vm.name} path", altitudemode=rel,
                                    coords=[tuple(c) for c in _lonlatz(vm.waypoints, geo)])
        path.style.linestyle.color = colour
        path.style.linestyle.width = 3
        final = _lonlatz(vm.waypoints[-1], geo)[0]
        heading = round(heading_deg(vm.final_yaw, geo), 3)
        pitch = round(math.degrees(vm.final_pitch), 3)
        pt = folder.newpoint(name=f"{vm.name} final pose", altitudemode=rel, coords=[tuple(final)],
                             description=f"heading {heading:g} deg, camera pitch {pitch:g} deg, "
                             f"{final[2]:g} m above ground")
        pt.style.iconstyle.heading = heading
        pt.style.iconstyle.color = colour
        ray = folder.newlinestring(name=f"{vm.name} view", altitudemode=rel, coords=[
            tuple(c) for c in _lonlatz(np.vstack([vm.waypoints[-1],
                                                  _view_end(vm, view[vm.name])]), geo)])
        ray.style.linestyle.color = colour
        ray.style.linestyle.width = 1
    if vms and len(vms[0].fence):
        ring = [(float(lon), float(lat)) for lat, lon in vms[0].fence]
        poly = kml.newpolygon(name="keep-in fence", outerboundaryis=ring + [ring[0]])
        poly.style.polystyle.fill = 0
        poly.style.linestyle.color = "ff0000ff"
    return kml.kml()
