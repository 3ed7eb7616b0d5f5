"""QGroundControl plan files (``.plan``) and the QGC WPL 110 text format (``.waypoints``).

The .plan format followed is the one QGroundControl 4.x writes and reads (checked against QGC
4.4's PlanMasterController / MissionController / SimpleMissionItem / GeoFenceController and
its developer guide "Plan File Format"): a JSON object with ``fileType: "Plan"``, file
``version: 1``, ``groundStation``; ``mission`` version 2 with ``firmwareType`` (MAV_AUTOPILOT),
``vehicleType`` (MAV_TYPE), ``cruiseSpeed``, ``hoverSpeed``, ``globalPlanAltitudeMode``,
``plannedHomePosition`` [lat, lon, alt AMSL] and ``items``; ``geoFence`` version 2 with
``polygons`` [{inclusion, polygon [[lat, lon], ...] clockwise, version 1}] and ``circles``;
``rallyPoints`` version 2. Every item is a ``SimpleItem``: ``autoContinue``, ``command``,
``doJumpId`` (1, 2, ...), ``frame``, ``params`` (param1-4, x/lat, y/lon, z/alt; NaN as null)
and, for items with a coordinate, ``AltitudeMode`` (QGC's AltMode enum: 1 = relative to home),
``Altitude`` and ``AMSLAltAboveTerrain`` (null: no terrain lookup).

The plan's items are the mission without a home item: QGroundControl inserts the planned home
position itself as item 0 when it uploads to ArduPilot.

QGC WPL 110 (what MAVProxy, Mission Planner and QGroundControl read): a first line
``QGC WPL 110``, then one tab-separated line per item: index, current (1 for item 0), frame,
command, param1-4, lat, lon, alt, autocontinue. Item 0 is the home position (frame 0, AMSL).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from covplan.errors import InputError
from covplan.io import mavitems as mi
from covplan.io.mavitems import MavItem

QGC_VERSION = "QGroundControl 4.x (.plan file version 1, mission 2, geoFence 2, rallyPoints 2)"
FIRMWARE = {"px4": 12, "ardupilot": 3}  # MAV_AUTOPILOT
AUTOPILOT_OF = {v: k for k, v in FIRMWARE.items()}
VEHICLE_QUADROTOR = 2  # MAV_TYPE
ALT_MODE_RELATIVE = 1  # QGroundControlQmlGlobal::AltMode
COORDINATE_COMMANDS = {mi.NAV_WAYPOINT, mi.NAV_TAKEOFF, mi.NAV_LAND}


def _num(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


def plan_json(items: list[MavItem], autopilot: str, home_lla: tuple[float, float, float],
              speed: float, fence: list[tuple[float, float]]) -> str:
    """The .plan text of one vehicle's mission (items without home) and fence polygon."""
    out = []
    for k, it in enumerate(items):
        d: dict[str, Any] = {"type": "SimpleItem", "autoContinue": it.autocontinue,
                             "command": it.command, "doJumpId": k + 1, "frame": it.frame,
                             "params": [_num(p) for p in (*it.params, it.x, it.y, it.z)]}
        if it.command in COORDINATE_COMMANDS:
            d.update({"AltitudeMode": ALT_MODE_RELATIVE, "Altitude": it.z,
                      "AMSLAltAboveTerrain": None})
        out.append(d)
    doc = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "covplan",
        "mission": {"version": 2, "firmwareType": FIRMWARE[autopilot],
                    "vehicleType": VEHICLE_QUADROTOR, "cruiseSpeed": speed, "hoverSpeed": speed,
                    "globalPlanAltitudeMode": ALT_MODE_RELATIVE,
                    "plannedHomePosition": list(home_lla), "items": out},
        "geoFence": {"version": 2, "circles": [],
                     "polygons": [{"inclusion": True, "version": 1,
                                   "polygon": [[lat, lon] for lat, lon in fence]}] if fence else []},
        "rallyPoints": {"version": 2, "points": []},
    }
    return json.dumps(doc, indent=4, sort_keys=True, allow_nan=False) + "\n"


class PlanFile:
    """A .plan read back: autopilot, home (lat, lon, alt), speed, items, fence polygons."""

    def __init__(self, autopilot: str, home: tuple[float, float, float], speed: float,
                 items: list[MavItem], fences: list[list[tuple[float, float]]]) -> None:
        self.autopilot, self.home, self.speed, self.items, self.fences = (autopilot, home, speed,
                                                                          items, fences)

    def fence_items(self) -> list[MavItem]:
        return [MavItem(mi.NAV_FENCE_POLYGON_VERTEX_INCLUSION, mi.FRAME_GLOBAL,
                        (float(len(poly)), 0.0, 0.0, 0.0), lat, lon, 0.0)
                for poly in self.fences for lat, lon in poly]


def _keys(obj: Any, where: str, required: set[str], optional: set[str] = frozenset()) -> dict:  # type: ignore[assignment]
    if not isinstance(obj, dict):
        raise InputError(f"{where}: expected an object")
    missing = required - set(obj)
    if missing:
        raise InputError(f"{where}: missing {', '.join(sorted(missing))}")
    extra = set(obj) - required - set(optional)
    if extra:
        raise InputError(f"{where}: unexpected {', '.join(sorted(extra))}")
    return obj


def _n(v: Any, where: str, null: bool = False) -> float:
    if v is None and null:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{where}: expected a number, got {v!r}")
    return float(v)


def read_plan(path: Path) -> PlanFile:
    """Read a .plan as covplan writes it, strictly (every key, type and version checked)."""
    where = str(path)
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{where}: not a readable JSON plan ({exc})") from None
    _keys(doc, where, {"fileType", "version", "groundStation", "mission"},
          {"geoFence", "rallyPoints"})
    if doc["fileType"] != "Plan" or doc["version"] != 1:
        raise InputError(f"{where}: expected fileType Plan, version 1")
    m = _keys(doc["mission"], f"{where}: mission", {"version", "firmwareType", "vehicleType",
                                                    "cruiseSpeed", "hoverSpeed", "items",
                                                    "plannedHomePosition"},
              {"globalPlanAltitudeMode"})
    if m["version"] != 2:
        raise InputError(f"{where}: mission.version: expected 2, got {m['version']!r}")
    if m["firmwareType"] not in AUTOPILOT_OF:
        raise InputError(f"{where}: mission.firmwareType: expected 12 (PX4) or 3 (ArduPilot)")
    home = m["plannedHomePosition"]
    if not isinstance(home, list) or len(home) != 3:
        raise InputError(f"{where}: mission.plannedHomePosition: expected [lat, lon, alt]")
    items = []
    for k, it in enumerate(m["items"]):
        w = f"{where}: mission.items[{k}]"
        coord = isinstance(it, dict) and it.get("command") in COORDINATE_COMMANDS
        _keys(it, w, {"type", "autoContinue", "command", "doJumpId", "frame", "params"}
              | ({"AltitudeMode", "Altitude", "AMSLAltAboveTerrain"} if coord else set()))
        if it["type"] != "SimpleItem" or it["doJumpId"] != k + 1:
            raise InputError(f"{w}: expected a SimpleItem with doJumpId {k + 1}")
        p = it["params"]
        if not isinstance(p, list) or len(p) != 7:
            raise InputError(f"{w}: params: expected 7 values")
        vals = [_n(x, f"{w}: params[{j}]", null=True) for j, x in enumerate(p)]
        if coord and (it["AltitudeMode"] != ALT_MODE_RELATIVE or it["Altitude"] != p[6]):
            raise InputError(f"{w}: expected AltitudeMode 1 and Altitude == params[6]")
        if not isinstance(it["autoContinue"], bool):
            raise InputError(f"{w}: autoContinue: expected true or false")
        items.append(MavItem(int(it["command"]), int(it["frame"]), tuple(vals[:4]),  # type: ignore[arg-type]
                             vals[4], vals[5], vals[6], it["autoContinue"]))
    fences: list[list[tuple[float, float]]] = []
    if "geoFence" in doc:
        g = _keys(doc["geoFence"], f"{where}: geoFence", {"version", "polygons", "circles"},
                  {"breachReturn"})
        if g["version"] != 2:
            raise InputError(f"{where}: geoFence.version: expected 2")
        for k, poly in enumerate(g["polygons"]):
            pw = f"{where}: geoFence.polygons[{k}]"
            _keys(poly, pw, {"inclusion", "polygon", "version"})
            pts = poly["polygon"]
            if len(pts) < 3 or any(not isinstance(q, list) or len(q) != 2 for q in pts):
                raise InputError(f"{pw}: expected at least 3 [lat, lon] points")
            fences.append([(_n(a, pw), _n(b, pw)) for a, b in pts])
    return PlanFile(AUTOPILOT_OF[m["firmwareType"]],
                    (_n(home[0], where), _n(home[1], where), _n(home[2], where)),
                    _n(m["hoverSpeed"], where), items, fences)


# --------------------------------------------------------------------------- QGC WPL 110


def _f(x: float) -> str:
    return "nan" if math.isnan(x) else repr(float(x))


def wpl_text(items_with_home: list[MavItem]) -> str:
    lines = ["QGC WPL 110"]
    for k, it in enumerate(items_with_home):
        lines.append("\t".join([str(k), "1" if k == 0 else "0", str(it.frame), str(it.command),
                                *(_f(p) for p in it.params), _f(it.x), _f(it.y), _f(it.z),
                                "1" if it.autocontinue else "0"]))
    return "\n".join(lines) + "\n"


def read_wpl(path: Path) -> list[MavItem]:
    """Read a QGC WPL 110 file strictly: the header, 12 tab-separated fields per line, indices
    0, 1, 2, ..., current only on item 0. Returns every item, home (item 0) included."""
    lines = Path(path).read_text().splitlines()
    if not lines or lines[0].strip() != "QGC WPL 110":
        raise InputError(f"{path}: expected the first line 'QGC WPL 110'")
    items = []
    for k, ln in enumerate(lines[1:]):
        f = ln.split("\t")
        w = f"{path}: line {k + 2}"
        if len(f) != 12:
            raise InputError(f"{w}: expected 12 tab-separated fields, got {len(f)}")
        try:
            idx, cur, frame, cmd, ac = int(f[0]), int(f[1]), int(f[2]), int(f[3]), int(f[11])
            nums = [float(x) for x in f[4:11]]
        except ValueError:
            raise InputError(f"{w}: expected integers and numbers") from None
        if idx != k or cur != (1 if k == 0 else 0) or ac not in (0, 1):
            raise InputError(f"{w}: expected index {k}, current {1 if k == 0 else 0}, "
                             "autocontinue 0 or 1")
        items.append(MavItem(cmd, frame, tuple(nums[:4]), nums[4], nums[5], nums[6], bool(ac)))  # type: ignore[arg-type]
    if not items:
        raise InputError(f"{path}: no items")
    return items
