"""``covplan upload``: every vehicle's exported plan onto the vehicle, read back and compared.

For each vehicle of an export folder (its ``<name>.plan``), in parallel: connect, wait for the
heartbeat, check the autopilot is the one the plan was exported for, upload the mission
(ArduPilot: the plan's home as seq 0, as QGroundControl does) and the keep-in fence
(MAV_MISSION_TYPE_FENCE) with the mission protocol, set the fence's altitude limit (PX4
GF_MAX_VER_DIST, ArduPilot FENCE_ALT_MAX: PARAM_SET, checked by the PARAM_VALUE it brings)
and the export's other ``parameters`` the same way (PX4: NAV_MC_ALT_RAD, the waypoints'
vertical acceptance, see :mod:`covplan.export.items`),
download mission and fence and compare them item by item with what that autopilot keeps of
each item, at the precision it keeps it (:func:`covplan.io.mavitems.kept`). Nothing is flown, and the fence's
action (GF_ACTION, FENCE_ENABLE / FENCE_TYPE) is left as the vehicle has it.

A PX4 export with ``px4_altitude: ground`` (the default) has its heights put on the vehicle's
own ground altitude first: the median of its GLOBAL_POSITION_INT.alt at rest plus each height,
in MAV_FRAME_GLOBAL (see :mod:`covplan.export.items` for why: PX4 moves its home altitude for
120 s after takeoff). ``fly --auto`` checks that ground again before arming.

Refused before anything is sent (as ``fly`` refuses before arming): a vehicle that is not
landed (EXTENDED_SYS_STATE) or armed, unless its ``airborne_start``; a plan whose home (its
first start) is farther than ``fly.max_transit`` from the vehicle's home (HOME_POSITION, when
the vehicle has one within ``connect_timeout``).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from covplan.errors import InputError
from covplan.export.qgc import PlanFile, read_plan
from covplan.fly import _mavlink as mv
from covplan.fly.link import VehicleLink
from covplan.fly.mission_protocol import (
    MissionClient,
    ProtocolOptions,
    TransferStats,
    compare,
    on_ground,
    vehicle_ground,
)
from covplan.fly.options import FlightError
from covplan.io import mavitems as mi
from covplan.io.mavitems import MavItem


@dataclass
class VehicleUpload:
    """The outcome for one vehicle: transfer statistics, the read-back's differences, and the
    error that stopped it (None when it went through)."""

    name: str
    connection: str
    autopilot: str = ""
    mission: TransferStats | None = None
    fence: TransferStats | None = None
    differences: list[str] = field(default_factory=list)
    error: str | None = None
    fence_alt: tuple[str, float] | None = None  # the altitude parameter and the value it reads
    statustexts: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)  # why nothing was sent (refusals)
    ground: float | None = None  # m AMSL the heights were put on (px4_altitude: ground)
    params: dict[str, float] = field(default_factory=dict)  # the others set: what they read

    @property
    def ok(self) -> bool:
        return self.error is None and not self.differences


def read_export(folder: Path) -> tuple[dict, dict[str, PlanFile]]:
    folder = Path(folder)
    man = folder / "export.yaml"
    if not man.exists():
        raise InputError(f"{folder}: not an export folder (export.yaml is missing)")
    doc = yaml.safe_load(man.read_text())
    export_parameters(folder, doc)  # refused before anything is sent
    plans = {}
    for v in doc.get("vehicles", []):
        p = folder / f"{v['name']}.plan"
        if not p.exists():
            raise InputError(f"{p}: missing (upload reads the .plan files: export with --format "
                             "qgc)")
        plans[v["name"]] = read_plan(p)
    return doc, plans


def export_parameters(folder: Path, doc: dict) -> dict[str, float]:
    """The export's ``parameters`` (name: value), checked: a mapping of names to numbers."""
    raw = doc.get("parameters") or {}
    where = f"{Path(folder) / 'export.yaml'}: parameters"
    if not isinstance(raw, dict):
        raise InputError(f"{where}: expected a mapping of parameter names to numbers")
    out = {}
    for k, v in raw.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{where}.{k}: expected a finite number, got {v!r}")
        out[str(k)] = float(v)
    return out


def mission_items(plan: PlanFile) -> list[MavItem]:
    """What goes over the wire: ArduPilot's mission starts with home at seq 0."""
    home = [MavItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL, (0.0, 0.0, 0.0, 0.0), *plan.home)]
    return (home if plan.autopilot == "ardupilot" else []) + plan.items


def ground_distance(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """m between two WGS84 points (lat, lon deg) on the ground (a local equirectangular step:
    good to well under 1 % at the distances max_transit is about)."""
    r = 6371008.8
    lat = math.radians((a[0] + b[0]) / 2)
    dn = math.radians(b[0] - a[0]) * r
    de = math.radians(b[1] - a[1]) * r * math.cos(lat)
    return math.hypot(dn, de)


def refusals(name: str, link: VehicleLink, plan: PlanFile, max_transit: float | None,
             airborne_ok: bool, timeout: float) -> list[str]:
    """Why the vehicle may not take the plan (one line each; [] when it may)."""
    for mid, hz in ((mv.MSG_EXTENDED_SYS_STATE, 2.0), (mv.MSG_HOME_POSITION, 1.0)):
        link.request_interval(mid, hz, 1.0)
    end = time.monotonic() + timeout
    while time.monotonic() < end and (link.home_lla is None or
                                      mv.MSG_EXTENDED_SYS_STATE not in link.seen):
        time.sleep(0.05)
    out = []
    state = {2: "in the air", 3: "taking off", 4: "landing"}.get(link.landed_state)
    if not airborne_ok and (state is not None or link.armed):
        out.append(f"vehicle '{name}': not landed ({state or 'armed'}, mode {link.mode}); set "
                   f"fly.vehicles.{name}.airborne_start: true to upload to it in the air")
    if max_transit is not None and link.home_lla is not None:
        d = ground_distance(link.home_lla, plan.home)
        if not d <= max_transit:
            out.append(f"vehicle '{name}': the plan's home is {d:.1f} m from the vehicle's "
                       f"(fly.max_transit {max_transit:g} m): is the mission's geo or the "
                       "vehicle's position right?")
    return out


def _one(res: VehicleUpload, plan: PlanFile, alt: tuple[str, float] | None,
         opt: ProtocolOptions, connect_timeout: float, gcs_sysid: int,
         max_transit: float | None = None, airborne_ok: bool = False,
         key: Path | None = None, amsl: bool = False,
         params: dict[str, float] | None = None) -> None:
    link = None
    try:
        link = VehicleLink(res.name, res.connection, gcs_sysid, signing_key=key)
        end = time.monotonic() + connect_timeout
        while link.last_hb < 0 and time.monotonic() < end:
            link.gcs_heartbeat()
            time.sleep(0.05)
        link.wait_heartbeat(0.0)
        res.autopilot = link.autopilot
        if link.autopilot != plan.autopilot:
            raise InputError(f"vehicle '{res.name}' runs {link.autopilot}, but {res.name}.plan "
                             f"was exported for {plan.autopilot} (export --autopilot "
                             f"{link.autopilot})")
        refused = refusals(res.name, link, plan, max_transit, airborne_ok, connect_timeout)
        if refused:
            res.refused = refused
            raise InputError("refused: " + "; ".join(refused))
        client = MissionClient(link, gcs_sysid, opt)
        items = mission_items(plan)
        if amsl:  # PX4 moves its home altitude after takeoff (export/items.py's docstring)
            res.ground = vehicle_ground(link, timeout=connect_timeout)
            items = on_ground(items, res.ground)
        res.mission = client.upload(items, mi.MISSION_TYPE_MISSION)
        fence = plan.fence_items()
        res.fence = client.upload(fence, mi.MISSION_TYPE_FENCE)
        if alt is not None:
            got = client.set_param(alt[0], alt[1])
            if abs(got - alt[1]) > 1e-3:
                res.differences.append(f"{alt[0]} reads {got:g}, {alt[1]:g} was set")
            res.fence_alt = (alt[0], got)
        for name, value in (params or {}).items():
            got = client.set_param(name, value)
            if abs(got - value) > 1e-3:
                res.differences.append(f"{name} reads {got:g}, {value:g} was set")
            res.params[name] = got
        ap = plan.autopilot
        res.differences += compare(items, client.download(mi.MISSION_TYPE_MISSION),
                                   ap == "ardupilot", ap, mi.MISSION_TYPE_MISSION)
        res.differences += [f"fence {d}" for d in compare(
            fence, client.download(mi.MISSION_TYPE_FENCE), False, ap, mi.MISSION_TYPE_FENCE)]
    except (FlightError, InputError) as exc:
        res.error = str(exc)
    except Exception as exc:  # a transfer failure (MissionError) or a link that broke
        res.error = str(exc) or type(exc).__name__
    finally:
        if link is not None:
            res.statustexts = list(link.statustexts)
            link.close()


def upload_fleet(folder: Path, connections: dict[str, str], opt: ProtocolOptions | None = None,
                 connect_timeout: float = 10.0, gcs_sysid: int = 255,
                 max_transit: float | None = None,
                 airborne: frozenset[str] = frozenset(),
                 keys: dict[str, Path | None] | None = None) -> list[VehicleUpload]:
    """Upload every vehicle of an export folder; one VehicleUpload per vehicle, in order.
    max_transit m (None: not checked) and airborne (the names that may be in the air): the
    refusals (:func:`refusals`); keys: each vehicle's MAVLink 2 signing key file
    (signing.vehicle_keys; a keyed link signs everything and refuses a vehicle that does
    not sign, as fly's)."""
    doc, plans = read_export(folder)
    fence = doc.get("fence") or {}
    alt = (str(fence["alt_max_parameter"]), float(fence["alt_max"])) \
        if fence.get("alt_max") is not None else None
    amsl = doc.get("autopilot") == "px4" and doc.get("px4_altitude") == "ground"
    params = export_parameters(folder, doc)
    missing = [n for n in plans if n not in connections]
    if missing:
        raise InputError(f"no connection for vehicle(s) {', '.join(missing)}: give "
                         "fly.vehicles.<name>.connection in the mission or --vehicle NAME=CONN")
    results = [VehicleUpload(n, connections[n]) for n in plans]
    threads = [threading.Thread(target=_one, args=(r, plans[r.name], alt,
                                                   opt or ProtocolOptions(), connect_timeout,
                                                   gcs_sysid, max_transit,
                                                   r.name in airborne,
                                                   (keys or {}).get(r.name), amsl, params),
                                 daemon=True)
               for r in results]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return results
