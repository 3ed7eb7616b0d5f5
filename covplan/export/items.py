"""Vehicle-neutral mission legs from a smoothed trajectory, and the MAVLink items per autopilot.

For every vehicle: a takeoff above its launch point (the ground under its trajectory's start),
an optional wait there (``stagger``), waypoints thinned from the smoothed path, each with the
heading and camera pitch of the trajectory at that point, the final (surveillance) pose held
for ``fly.hold`` seconds with an optional camera capture, then land or RTL as ``fly.on_finish``
says (nothing for ``hold``: the vehicle loiters at the end of its mission).

Thinning is Douglas-Peucker over the smoothed path: a sample is dropped while the straight leg
between the kept ones passes within ``tolerance`` m of it and the heading and the camera pitch,
interpolated along the leg, stay within ``yaw_tolerance`` deg of the trajectory's.

Where a leg's commands go depends on the autopilot (read from PX4's navigator and ArduPilot's
AP_Mission): PX4 runs a DO item when the mission reaches it, so the commands for a leg come
*before* its waypoint; ArduPilot runs the DO/CONDITION items that follow a nav item as soon as
that nav item starts, so they come *after* it. Either way they act while the vehicle flies the
leg. The heading is NAV_WAYPOINT param 4 on PX4 and a CONDITION_YAW on ArduPilot Copter (which
ignores param 4); the camera pitch is DO_GIMBAL_MANAGER_PITCHYAW on PX4 and DO_MOUNT_CONTROL on
ArduPilot. ArduPilot items are written as ArduPilot stores them (NAV_WAYPOINT keeps only its
hold time, NAV_LAND reads back with param 4 = 1), so a read-back compares equal.

Altitudes are MAV_FRAME_GLOBAL_RELATIVE_ALT: metres above the home position, which is where the
vehicle arms. The world frame's z = 0 is the ground the vehicles launch from, so a waypoint's
altitude is its world z. Not the mission's AMSL: a GNSS altitude is off by metres, which near a
structure matters more than the few centimetres of a barometric climb from home.

But PX4 moves its home altitude, for 120 s after takeoff, whenever its GPS altitude and its
baro / GPS-velocity altitude disagree by more than 1 m (commander/HomePosition.cpp:369-403,
HomePosition.hpp:57-58), and it turns a relative item into AMSL with the home of the moment:
the setpoint when the item starts (navigator/mission_block.cpp:627, :845-858), the "reached"
test on every cycle (:169-205). So ``covplan upload`` writes a PX4 mission's heights AMSL
(``px4_altitude: ground``): the vehicle's own ground altitude (its GLOBAL_POSITION_INT, the
estimate the navigator compares with) plus the height, which no home correction moves.

The fence's altitude limit is the planner's box top plus ``fence_margin``: PX4 tests
``altitude - home.alt < GF_MAX_VER_DIST`` (navigator/geofence.cpp:366-376, the current
altitude with the default GF_PREDICT 0, navigator_main.cpp:1004-1011) against that moving
home, so a limit at the box's top trips when home drops a metre under a vehicle flying
inside the box ("Geofence: exceeding maximum altitude above Home", then Hold: GF_ACTION 2).

And PX4 flies a mission's headings only with a heading "good for control" (FlightTaskAuto.cpp:
470-477: otherwise no yaw setpoint and a zero yaw rate), which its EKF grants 1 s after the
in-flight magnetometer alignment (ekf.h:247-256), and that alignment waits until the vehicle
is more than 1.5 m above the ground (ekf2 mag_control.cpp:370-386). A mission flown lower
(frost_lab's 0.6-1.0 m) keeps the heading it armed with, whatever its items say. So a PX4
takeoff climbs to at least ``px4_heading_height`` (2 m, within the planner's box) and waits
there PX4_ALIGN_HOLD s (the stagger wait, made at least that long).

PX4 accepts a multicopter waypoint within its acceptance radius across (param 2) and within
``NAV_MC_ALT_RAD`` in height (navigator/mission_block.cpp:373), and plans to cross the
waypoint's altitude at sqrt(accel * NAV_MC_ALT_RAD * tan(alpha/2)) when the next one is at
another height (lib/motion_planning/PositionSmoothing.cpp:107-140, TrajMath.hpp:87-93,
FlightTaskAuto.cpp:690). Its default 0.8 m (navigator_params.c:104-115, least 0.05 m) is as
large as a small mission's whole height range, so ``covplan upload`` sets it to
:func:`px4_alt_acceptance`: ``px4_alt_acceptance`` when given, else the mission's own
``acceptance_radius`` (the same reach in height as across; PX4's vertical hold is the tighter
of the two), never above PX4's default nor below its least value.

Arrays: positions (N, 3) m, world frame; yaw rad from the world +x axis counter-clockwise;
headings deg clockwise from true north; lla (N, 3) deg, deg, m AMSL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from covplan.errors import InputError
from covplan.io import mavitems as mi
from covplan.io.geo import Geo, world_to_lla
from covplan.io.mavitems import MavItem
from covplan.mission import Export, Mission

NAV_MC_ALT_RAD_DEFAULT = 0.8  # m, PX4's default (navigator_params.c:115)
NAV_MC_ALT_RAD_MIN = 0.05  # m, its @min (navigator_params.c:109)
PX4_ALIGN_HOLD = 1.5  # s at the top of a PX4 takeoff: the in-flight alignment's 1 s and a margin
NO_GEO = ("has no geo anchor: add `geo: {lat: <deg>, lon: <deg>, alt: <m AMSL>, heading: <deg of "
          "the world +x axis from north, default 90>}` to the mission to put its world frame on "
          "Earth")


@dataclass(frozen=True)
class ExportOptions:
    """autopilot: px4 | ardupilot. tolerance: m, path deviation of the thinned waypoints.
    yaw_tolerance: deg, heading / camera pitch deviation. speed: m/s of the legs (None: each
    vehicle's mean speed along its trajectory). acceptance_radius: m. capture: a camera capture
    at the final pose. stagger: s, vehicle k starts k * stagger later. takeoff_altitude: m,
    climb to at least this. hold: s at the final pose. on_finish: hold | land | rtl.
    land_speed: m/s and check_dt: s, of the separation check's model of the flight.
    fence_margin: m, the altitude fence above the planner's box top. px4_altitude: ground |
    relative, how ``covplan upload`` writes PX4 heights. px4_heading_height: m, the PX4
    takeoff's least height, held PX4_ALIGN_HOLD s (0: off). px4_alt_acceptance: m, PX4's
    NAV_MC_ALT_RAD for upload (None: :func:`px4_alt_acceptance` derives it). See the module
    docstring."""

    autopilot: str = Export.autopilot  # the mission's export section holds the defaults
    tolerance: float = Export.tolerance
    yaw_tolerance: float = Export.yaw_tolerance
    speed: float | None = Export.speed
    acceptance_radius: float = Export.acceptance_radius
    capture: bool = Export.capture
    stagger: float = Export.stagger
    fence_margin: float = Export.fence_margin
    px4_altitude: str = Export.px4_altitude
    px4_heading_height: float = Export.px4_heading_height
    px4_alt_acceptance: float | None = Export.px4_alt_acceptance
    takeoff_altitude: float = 1.0
    hold: float = 5.0
    on_finish: str = "land"
    land_speed: float = 0.7
    check_dt: float = 0.05

    @classmethod
    def from_mission(cls, m: Mission, **overrides: object) -> ExportOptions:
        e, f = m.export, m.fly
        base = dict(autopilot=e.autopilot, tolerance=e.tolerance, yaw_tolerance=e.yaw_tolerance,
                    speed=e.speed, acceptance_radius=e.acceptance_radius, capture=e.capture,
                    stagger=e.stagger, fence_margin=e.fence_margin,
                    px4_altitude=e.px4_altitude, px4_heading_height=e.px4_heading_height,
                    px4_alt_acceptance=e.px4_alt_acceptance,
                    takeoff_altitude=f.takeoff_altitude, hold=f.hold,
                    on_finish=f.on_finish)
        base.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**base)  # type: ignore[arg-type]


def px4_alt_acceptance(opt: ExportOptions) -> float:
    """m, the NAV_MC_ALT_RAD ``covplan upload`` sets on a PX4 vehicle: the option when given,
    else the acceptance radius within [NAV_MC_ALT_RAD_MIN, NAV_MC_ALT_RAD_DEFAULT] (module
    docstring)."""
    if opt.px4_alt_acceptance is not None:
        return float(opt.px4_alt_acceptance)
    return round(min(max(opt.acceptance_radius, NAV_MC_ALT_RAD_MIN), NAV_MC_ALT_RAD_DEFAULT), 3)


@dataclass(frozen=True)
class Leg:
    """One nav step. kind: takeoff | waypoint | land | rtl. position (3,) m world (NaN for rtl);
    yaw rad world, pitch rad (camera, up positive), both None for "no change"; hold s; speed
    m/s to set while flying it (None: no change); capture at its start."""

    kind: str
    position: tuple[float, float, float]
    yaw: float | None = None
    pitch: float | None = None
    hold: float = 0.0
    speed: float | None = None
    capture: bool = False


@dataclass(frozen=True)
class VehicleMission:
    """One vehicle's exported mission. home: (3,) m world (the launch point, z = 0);
    waypoints (K, 3) m world with yaw (K,) rad and pitch (K,) rad; legs in order; items: the
    MAVLink items for ``autopilot`` without the home item; fence: (4, 2) lat, lon deg clockwise
    (empty without planner bounds), fence_alt_max: m above home."""

    name: str
    autopilot: str
    home: np.ndarray
    home_lla: tuple[float, float, float]
    waypoints: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    speed: float
    delay: float  # s: the wait above the launch point (departure + stagger)
    legs: list[Leg]
    items: list[MavItem]
    fence: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    fence_alt_max: float | None = None
    final_yaw: float = 0.0
    final_pitch: float = 0.0
    departure: float = 0.0  # s, on the smoothed clock (part of delay)

    @property
    def home_item(self) -> MavItem:
        """Item 0 of a QGC WPL file and of an ArduPilot mission: the home position, AMSL."""
        lat, lon, alt = self.home_lla
        return MavItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL, (0.0, 0.0, 0.0, 0.0), lat, lon, alt)

    @property
    def upload_items(self) -> list[MavItem]:
        """What goes over the mission protocol: ArduPilot's seq 0 is home, PX4's is not."""
        return ([self.home_item] if self.autopilot == "ardupilot" else []) + self.items

    def fence_items(self) -> list[MavItem]:
        n = len(self.fence)
        return [MavItem(mi.NAV_FENCE_POLYGON_VERTEX_INCLUSION, mi.FRAME_GLOBAL,
                        (float(n), 0.0, 0.0, 0.0), float(lat), float(lon), 0.0)
                for lat, lon in self.fence]


def heading_deg(yaw: float, geo: Geo) -> float:
    """World yaw (rad, ccw from +x) -> compass heading (deg clockwise from true north, [0, 360))."""
    return float((geo.heading - math.degrees(yaw)) % 360.0)


# --------------------------------------------------------------------------- thinning


def thin(points: np.ndarray, angles: np.ndarray, tol: float, ang_tol: float) -> np.ndarray:
    """Douglas-Peucker in 3D with angles: indices (sorted, first and last included) of the
    samples kept so that every dropped sample lies within ``tol`` m of its leg and its angles
    (N, A) rad within ``ang_tol`` of their interpolation along the leg. points (N, 3) m."""
    n = len(points)
    if n <= 2:
        return np.arange(n)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    keep = np.zeros(n, bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        a, b = points[i], points[j]
        ab = b - a
        L2 = float(ab @ ab)
        mid = points[i + 1:j]
        if L2 > 0:
            u = np.clip((mid - a) @ ab / L2, 0.0, 1.0)
            d = np.linalg.norm(mid - (a + u[:, None] * ab), axis=1)
        else:
            d = np.linalg.norm(mid - a, axis=1)
        span = s[j] - s[i]
        f = (s[i + 1:j] - s[i]) / span if span > 0 else np.linspace(0, 1, j - i + 1)[1:-1]
        interp = angles[i] + f[:, None] * (angles[j] - angles[i])
        da = np.abs(angles[i + 1:j] - interp).max(axis=1) if angles.shape[1] else np.zeros(len(f))
        err = np.maximum(d / tol, da / ang_tol)
        k = int(np.argmax(err))
        if err[k] > 1.0:
            m = i + 1 + k
            keep[m] = True
            stack += [(i, m), (m, j)]
    return np.flatnonzero(keep)


# --------------------------------------------------------------------------- legs -> items


def _ardupilot_seconds(s: float) -> float:
    """ArduPilot Copter keeps a waypoint's delay as whole seconds (uint16 cmd.p1 = param1,
    truncated: AP_Mission.cpp:1099): rounded up here, so that no vehicle leaves earlier than
    the separation model (which flies these holds) says."""
    return float(math.ceil(s - 1e-9)) if s > 0 else 0.0


def _legs(home: np.ndarray, wp: np.ndarray, yaw: np.ndarray, pitch: np.ndarray, speed: float,
          delay: float, opt: ExportOptions, climb: float = 0.0) -> list[Leg]:
    """climb: m, the least takeoff height (PX4's heading alignment; 0: none)."""
    top = (float(home[0]), float(home[1]), float(max(opt.takeoff_altitude, wp[0, 2], climb)))
    legs = [Leg("takeoff", top, float(yaw[0]), float(pitch[0]), speed=speed)]
    whole = opt.autopilot == "ardupilot"  # whole-second holds (see ``_ardupilot_seconds``)
    if delay > 0:
        legs.append(Leg("waypoint", top, float(yaw[0]), float(pitch[0]), hold=delay))
    for k in range(len(wp)):
        legs.append(Leg("waypoint", tuple(float(x) for x in wp[k]), float(yaw[k]),  # type: ignore[arg-type]
                        float(pitch[k])))
    final = tuple(float(x) for x in wp[-1])
    hold = _ardupilot_seconds(opt.hold) if whole else opt.hold
    legs.append(Leg("waypoint", final, float(yaw[-1]), float(pitch[-1]), hold=hold,  # type: ignore[arg-type]
                    capture=opt.capture))
    if opt.on_finish == "land":
        legs.append(Leg("land", (final[0], final[1], 0.0), float(yaw[-1])))
    elif opt.on_finish == "rtl":
        legs.append(Leg("rtl", (math.nan, math.nan, math.nan)))
    return legs


def items_for(legs: list[Leg], geo: Geo, autopilot: str, acceptance_radius: float
              ) -> list[MavItem]:
    """The MAVLink items of the legs for one autopilot (see the module docstring)."""
    px4 = autopilot == "px4"
    out: list[MavItem] = []
    last_pitch: float | None = None
    last_heading: float | None = None
    for leg in legs:
        dos: list[MavItem] = []
        if leg.speed is not None:
            dos.append(MavItem(mi.DO_CHANGE_SPEED, mi.FRAME_MISSION, (1.0, leg.speed, -1.0, 0.0)))
        heading = None if leg.yaw is None else round(heading_deg(leg.yaw, geo), 3)
        if not px4 and heading is not None and heading != last_heading:
            dos.append(MavItem(mi.CONDITION_YAW, mi.FRAME_MISSION, (heading, 0.0, 0.0, 0.0)))
            last_heading = heading
        if leg.pitch is not None:
            p = round(math.degrees(leg.pitch), 3)
            if p != last_pitch:
                if px4:
                    dos.append(MavItem(mi.DO_GIMBAL_MANAGER_PITCHYAW, mi.FRAME_MISSION,
                                       (p, 0.0, math.nan, math.nan), 0.0, 0.0, 0.0))
                else:
                    dos.append(MavItem(mi.DO_MOUNT_CONTROL, mi.FRAME_MISSION, (p, 0.0, 0.0, 0.0),
                                       0.0, 0.0, float(mi.MOUNT_MODE_MAVLINK_TARGETING)))
                last_pitch = p
        if leg.capture:
            dos.append(MavItem(mi.IMAGE_START_CAPTURE, mi.FRAME_MISSION, (0.0, 0.0, 1.0, 0.0)))
        if leg.kind == "rtl":
            nav = MavItem(mi.NAV_RETURN_TO_LAUNCH, mi.FRAME_MISSION, (0.0, 0.0, 0.0, 0.0))
        else:
            lat, lon, _ = world_to_lla(np.array([leg.position]), geo)[0]
            alt = round(leg.position[2], 3)
            h = 0.0 if heading is None else heading
            if leg.kind == "takeoff":
                params = (0.0, 0.0, 0.0, h if px4 else 0.0)
                cmd = mi.NAV_TAKEOFF
            elif leg.kind == "land":
                params = (0.0, 0.0, 0.0, h if px4 else 1.0)
                cmd = mi.NAV_LAND
            else:
                hold = round(leg.hold, 3)
                params = (hold, acceptance_radius, 0.0, h) if px4 else (hold, 0.0, 0.0, 0.0)
                cmd = mi.NAV_WAYPOINT
            nav = MavItem(cmd, mi.FRAME_GLOBAL_RELATIVE_ALT, params, round(float(lat), 7),
                          round(float(lon), 7), alt)
        out += (dos + [nav]) if px4 else ([nav] + dos)
    return out


# --------------------------------------------------------------------------- per vehicle


def _fence(m: Mission, margin: float) -> tuple[np.ndarray, float | None]:
    """The keep-in polygon (the box's footprint) and the altitude limit: the box's top plus
    ``margin`` m (the autopilots measure it from a home that moves: see the module docstring)."""
    b = m.planner.bounds
    if b is None or m.geo is None:
        return np.zeros((0, 2)), None
    (x0, y0, _), (x1, y1, z1) = b.min, b.max
    corners = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])
    lla = world_to_lla(corners, m.geo)[:, :2]
    # clockwise on the map (lon east, lat north): negative shoelace area
    x, y = lla[:, 1], lla[:, 0]
    if 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)) > 0:
        lla = lla[::-1]
    return np.round(lla, 7), round(float(z1) + margin, 6)


def vehicle_mission(name: str, agent: dict[str, np.ndarray], m: Mission, opt: ExportOptions,
                    delay: float) -> VehicleMission:
    """One vehicle's mission from its trajectories.csv columns (see Trajectories). Its wait
    above the launch point is its departure time on the smoothed clock plus ``delay`` s."""
    geo = m.geo
    if geo is None:
        raise InputError(f"{m.source}: {NO_GEO}")
    pos, yaw, pitch = agent["pos"], agent["yaw"], agent["pitch"]
    state = np.column_stack([pos, yaw, pitch])
    change = np.concatenate([[True], np.any(np.abs(np.diff(state, axis=0)) > 1e-9, axis=1)])
    idx = np.flatnonzero(change)
    P, Y, Pt = pos[idx], yaw[idx], pitch[idx]
    keep = thin(P, np.column_stack([Y, Pt]), opt.tolerance, math.radians(opt.yaw_tolerance))
    wp, wy, wpt = P[keep], Y[keep], Pt[keep]
    moving = np.linalg.norm(agent["vel"], axis=1) > 1e-6
    length = float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))
    dur = float(np.count_nonzero(moving)) * float(np.median(np.diff(agent["t"]))) \
        if len(agent["t"]) > 1 else 0.0
    speed = opt.speed if opt.speed is not None else (length / dur if dur > 0 and length > 0
                                                     else 0.5)
    speed = round(max(speed, 0.05), 2)
    # its departure on the smoothed clock (smooth delays a departure to keep rho) stays
    depart = round(max(float(agent["t"][idx[1] - 1]) if len(idx) > 1 else float(agent["t"][0]),
                       0.0), 3)
    delay = round(depart + delay, 3)
    if opt.autopilot == "ardupilot":
        delay = _ardupilot_seconds(delay)
    climb = 0.0
    if opt.autopilot == "px4" and opt.px4_heading_height > 0:
        b = m.planner.bounds
        climb = opt.px4_heading_height if b is None else min(opt.px4_heading_height,
                                                             float(b.max[2]))
        delay = max(delay, PX4_ALIGN_HOLD)
    home = np.array([wp[0, 0], wp[0, 1], 0.0])
    home_lla = tuple(float(v) for v in world_to_lla(home[None], geo)[0])
    home_lla = (round(home_lla[0], 7), round(home_lla[1], 7), round(home_lla[2], 3))
    legs = _legs(home, wp, wy, wpt, speed, delay, opt, climb)
    fence, alt_max = _fence(m, opt.fence_margin)
    return VehicleMission(name, opt.autopilot, home, home_lla, wp, wy, wpt, speed, delay, legs,  # type: ignore[arg-type]
                          items_for(legs, geo, opt.autopilot, opt.acceptance_radius), fence,
                          alt_max, float(wy[-1]), float(wpt[-1]), depart)
