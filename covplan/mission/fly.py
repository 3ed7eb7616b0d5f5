"""``fly:``: the settings of ``covplan fly`` and the vehicles (and spares) of the fleet."""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from covplan.io.files import CSV_COLUMNS, NAME_PATTERN, kind_of
from covplan.mission.keys import key
from covplan.mission.validate import _V

SAFE_ACTIONS = ("hold", "land", "rtl")
LOSS_POLICIES = ("abort", "reconfigure")
GIMBALS = ("auto", "v2", "mount", "none")
GROUNDS = ("auto", "none")
AUTOPILOTS = ("px4", "ardupilot")


@dataclass(frozen=True)
class Vehicle:
    """A vehicle's MAVLink connection string; the origin of its local frame (m, world; a
    motion-capture frame: wins over geo and ground alignment); gimbal: auto | v2 | mount | none
    (auto: gimbal manager v2 when the vehicle has one, else ArduPilot's mount); ground: auto |
    none (auto: the world's z = 0 is the ground under the vehicle where it rests)."""

    connection: str = key("the vehicle's MAVLink connection string, e.g. udpin:0.0.0.0:14540",
                          required=True, schema={"type": "string", "minLength": 1})
    origin: tuple[float, float, float] | None = key(
        "[x, y, z] m, world, the origin of the vehicle's local frame (a motion-capture frame: "
        "wins over geo and ground alignment)", None)
    gimbal: str = key("auto: gimbal manager v2 when the vehicle has one, else ArduPilot's mount; "
                      "v2, mount or none", "auto", enum=GIMBALS)
    ground: str = key("auto: the world's z = 0 is the ground under the vehicle where it rests; "
                      "none", "auto", enum=GROUNDS)
    airborne_start: bool = key("the vehicle may be in the air (not landed, or armed) when fly "
                               "starts; otherwise such a vehicle is refused before arming",
                               False)
    autopilot: str | None = key("px4 or ardupilot: a vehicle of another autopilot is refused "
                                "before arming (null: either)", None, enum=AUTOPILOTS)
    signing_key: Path | None = key(
        "a file holding the vehicle's 32-byte MAVLink 2 signing key (raw or 64 hex digits; "
        "relative to the mission file): everything sent is signed, only what is signed with "
        "it is admitted (null: fly.signing_key)", None, schema={"type": "string", "minLength": 1})
    drag: float | None = key("1/s, this airframe's linear drag per unit mass, fed forward as "
                             "drag * velocity (null: fly.drag)", None, ge=0)


@dataclass(frozen=True)
class Fly:
    """Settings of ``covplan fly``: stream_rate Hz, takeoff_altitude m, link_timeout s,
    max_error m, hold s, on_abort/on_finish hold|land|rtl, vehicles by agent name;
    ready_timeout s to wait for each vehicle's estimator (a local position); start_tolerance m:
    the transit ends within this of the start, nearly still, for 1 s; start_timeout s beyond
    the planned transit time; capture: trigger each camera once during the final hold;
    ground_tolerance m: with geo, the largest disagreement between the EKF origin's altitude
    and the rest height that passes without a warning; still_speed m/s: "nearly still" at the
    start (a GPS-estimated vehicle hovers with 0.1-0.3 m/s of estimator wander).

    on_vehicle_loss: abort | reconfigure: what a lost vehicle (nothing heard, a battery below
    the reserve, its mode taken, removed by the operator) does to the flight: abort sends every
    vehicle to on_abort (as before); reconfigure takes it out of the team and re-plans the
    others from where they are (covplan.fly.replan). battery_reserve: percent of the battery
    (BATTERY_STATUS / SYS_STATUS remaining) below which a vehicle leaves (None: not watched).
    on_leave: land | rtl | hold, where a vehicle that leaves and still listens is sent.
    reconfigure_lead s: the new references take over this long after the loss is detected.
    spares: vehicles connected and prepared at the start that take off and join when one
    leaves (reconfigure), by name.

    rest_time s: a landed vehicle's rest pose (its frame's ground) is the median of this long
    of positions, refused when they spread beyond rest_spread m or its height differs from
    the home position's by more than home_tolerance m; max_speed m/s: a position farther from
    the last one than this speed allows (plus rest_spread m) is a fault, not a pose.

    drag 1/s: the airframes' linear drag per unit mass (acceleration = -drag * velocity), fed
    forward with the acceleration (None: a PX4 SIH's SIH_KDV / SIH_MASS when the vehicle has
    them, else 0; a vehicle's own drag wins). stall_time s: covplan's own process or a link's
    receive thread this late, or every link silent at once, is a stall of covplan (logged,
    never a vehicle's loss; less than link_timeout); silence_abort s: every link silent at
    once this long aborts the flight."""

    stream_rate: float = key("Hz, rate of the setpoints sent to each vehicle", 50.0, gt=0)
    takeoff_altitude: float = key("m, height of the takeoff", 1.0, gt=0)
    link_timeout: float = key("s, a vehicle silent this long is lost", 2.0, gt=0)
    max_error: float = key("m, the largest tracking error before the flight aborts", 1.0, gt=0)
    hold: float = key("s, the final hold", 5.0, ge=0)
    on_abort: str = key("what every vehicle does on an abort", "hold", enum=SAFE_ACTIONS)
    on_finish: str = key("what every vehicle does at the end", "land", enum=SAFE_ACTIONS)
    vehicles: dict[str, Vehicle] = key("the vehicle of each agent, by agent name", factory=dict)
    ready_timeout: float = key("s, wait for each vehicle's estimator (a local position)", 120.0,
                               gt=0)
    start_tolerance: float = key("m, the transit ends within this of the start, nearly still, "
                                 "for 1 s", 0.1, gt=0)
    start_timeout: float = key("s, allowed beyond the planned transit time", 30.0, gt=0)
    capture: bool = key("trigger each camera once during the final hold", False)
    ground_tolerance: float = key("m, with geo: the largest disagreement between the EKF "
                                  "origin's altitude and the rest height without a warning", 0.5,
                                  gt=0)
    still_speed: float = key("m/s, nearly still at the start", 0.1, gt=0)
    on_vehicle_loss: str = key("abort: every vehicle to on_abort; reconfigure: the others are "
                               "re-planned from where they are", "abort", enum=LOSS_POLICIES)
    battery_reserve: float | None = key("percent of the battery below which a vehicle leaves "
                                        "(null: not watched)", None, ge=0, le=100)
    on_leave: str = key("where a vehicle that leaves and still listens is sent", "land",
                        enum=SAFE_ACTIONS)
    reconfigure_lead: float = key("s, the new references take over this long after a loss",
                                  1.5, gt=0)
    signing_key: Path | None = key(
        "a file holding the fleet's 32-byte MAVLink 2 signing key, for every vehicle and spare "
        "that gives none (null: no signing)", None, schema={"type": "string", "minLength": 1})
    spares: dict[str, Vehicle] = key("vehicles prepared at the start that take off and join when "
                                     "one leaves (reconfigure), by name", factory=dict,
                                     schema={"type": "object", "propertyNames": {"$ref": "name"},
                                             "additionalProperties": {"$ref": Vehicle}})
    max_transit: float = key("m, a start farther than this from where its vehicle rests is "
                             "refused before arming", 100.0, gt=0)
    # telemetry that cannot steer (covplan.fly.telemetry): the rest pose and position jumps
    rest_time: float = key("s, a landed vehicle's rest pose is the median of this long of its "
                           "positions", 2.0, gt=0)
    rest_spread: float = key("m, the largest distance of a resting vehicle's position from their "
                             "median (else the rest pose is refused); also a position's noise "
                             "in the jump test", 0.25, gt=0)
    home_tolerance: float = key("m, the largest difference between the rest height and the "
                                "home position's (HOME_POSITION) before the rest pose is "
                                "refused", 1.0, gt=0)
    max_speed: float = key("m/s, a position farther from the last one than this speed allows "
                           "(plus rest_spread) is a fault, not a pose", 20.0, gt=0)
    # the feed-forward and covplan's own stalls (covplan.fly.stream, covplan.fly.stalls)
    drag: float | None = key("1/s, the airframes' linear drag per unit mass, fed forward as "
                             "drag * velocity (null: a PX4 SIH's SIH_KDV / SIH_MASS, else 0)",
                             None, ge=0)
    stall_time: float = key("s, covplan's process or a link's receive thread this late, or "
                            "every link silent at once, is covplan's stall, never a vehicle's "
                            "loss (less than link_timeout)", 0.5, gt=0)
    silence_abort: float = key("s, every link silent at once this long aborts the flight",
                               10.0, gt=0)


def _parse_fly(v: _V, raw: Any, names: set[str]) -> Fly:
    w = "fly"
    d = v.mapping(raw, w, ("stream_rate", "takeoff_altitude", "link_timeout", "max_error", "hold",
                           "on_abort", "on_finish", "vehicles", "ready_timeout",
                           "start_tolerance", "start_timeout", "capture", "ground_tolerance",
                           "still_speed", "on_vehicle_loss", "battery_reserve", "on_leave",
                           "reconfigure_lead", "spares", "max_transit", "signing_key",
                           "rest_time", "rest_spread", "home_tolerance", "max_speed", "drag",
                           "stall_time", "silence_abort"))
    fleet_key = v.path(d["signing_key"], "fly.signing_key") \
        if d.get("signing_key") is not None else None
    vd = v.mapping(d.get("vehicles"), "fly.vehicles", tuple(sorted(names)))
    vehicles = {nm: _parse_vehicle(v, spec, f"fly.vehicles.{nm}", fleet_key)
                for nm, spec in vd.items()}
    raw_spares = d.get("spares")
    if raw_spares is None:
        raw_spares = {}
    if not isinstance(raw_spares, dict):
        raise v.fail("fly.spares", f"expected a mapping of name: {{connection: ...}}, got "
                     f"{kind_of(raw_spares)}")
    spares = {}
    for nm, spec in raw_spares.items():
        sw = f"fly.spares.{nm}"
        if not isinstance(nm, str) or not re.fullmatch(NAME_PATTERN, nm) or \
                nm.lower() in CSV_COLUMNS:
            raise v.fail(sw, "expected a spare's name of letters, digits, '_', '-' or '.' "
                         "(1-64, starting with a letter or digit; not a CSV column name)")
        if nm in names:
            raise v.fail(sw, f"'{nm}' is already an agent of the mission")
        spares[nm] = _parse_vehicle(v, spec, sw, fleet_key)
    link_timeout = v.number(d, "link_timeout", w, 2.0, lo=0.0, lo_open=True)
    stall_time = v.number(d, "stall_time", w, 0.5, lo=0.0, lo_open=True)
    if stall_time >= link_timeout:
        raise v.fail("fly.stall_time", f"expected less than fly.link_timeout ({link_timeout:g} "
                     f"s: a stall must be told from a loss before the loss counts), got "
                     f"{stall_time:g}")
    return Fly(
        v.number(d, "stream_rate", w, 50.0, lo=0.0, lo_open=True),
        v.number(d, "takeoff_altitude", w, 1.0, lo=0.0, lo_open=True),
        link_timeout,
        v.number(d, "max_error", w, 1.0, lo=0.0, lo_open=True),
        v.number(d, "hold", w, 5.0, lo=0.0),
        v.choice(d, "on_abort", w, "hold", SAFE_ACTIONS),
        v.choice(d, "on_finish", w, "land", SAFE_ACTIONS),
        vehicles,
        v.number(d, "ready_timeout", w, 120.0, lo=0.0, lo_open=True),
        v.number(d, "start_tolerance", w, 0.1, lo=0.0, lo_open=True),
        v.number(d, "start_timeout", w, 30.0, lo=0.0, lo_open=True),
        v.boolean(d, "capture", w, False),
        v.number(d, "ground_tolerance", w, 0.5, lo=0.0, lo_open=True),
        v.number(d, "still_speed", w, 0.1, lo=0.0, lo_open=True),
        v.choice(d, "on_vehicle_loss", w, "abort", LOSS_POLICIES),
        v.number(d, "battery_reserve", w, None, lo=0.0, hi=100.0, optional=True),
        v.choice(d, "on_leave", w, "land", SAFE_ACTIONS),
        v.number(d, "reconfigure_lead", w, 1.5, lo=0.0, lo_open=True),
        fleet_key, spares,
        v.number(d, "max_transit", w, 100.0, lo=0.0, lo_open=True),
        v.number(d, "rest_time", w, 2.0, lo=0.0, lo_open=True),
        v.number(d, "rest_spread", w, 0.25, lo=0.0, lo_open=True),
        v.number(d, "home_tolerance", w, 1.0, lo=0.0, lo_open=True),
        v.number(d, "max_speed", w, 20.0, lo=0.0, lo_open=True),
        v.number(d, "drag", w, None, lo=0.0, optional=True),
        stall_time,
        v.number(d, "silence_abort", w, 10.0, lo=0.0, lo_open=True))


def _parse_vehicle(v: _V, spec: Any, sw: str, fleet_key: Path | None = None) -> Vehicle:
    sd = v.mapping(spec, sw, ("connection", "origin", "gimbal", "ground", "airborne_start",
                              "autopilot", "signing_key", "drag"), required=("connection",))
    origin = v.vector(sd["origin"], f"{sw}.origin") if sd.get("origin") is not None else None
    own = v.path(sd["signing_key"], f"{sw}.signing_key") \
        if sd.get("signing_key") is not None else None
    veh = Vehicle(v.string(sd, "connection", sw), origin,  # type: ignore[arg-type]
                  v.choice(sd, "gimbal", sw, "auto", GIMBALS),
                  v.choice(sd, "ground", sw, "auto", GROUNDS),
                  v.boolean(sd, "airborne_start", sw, False),
                  None if sd.get("autopilot") is None else
                  v.choice(sd, "autopilot", sw, "px4", AUTOPILOTS),
                  drag=v.number(sd, "drag", sw, None, lo=0.0, optional=True))
    key_file = own or fleet_key
    return veh if key_file is None else replace(veh, signing_key=key_file)
