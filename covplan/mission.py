"""Mission files: a structure, a fleet and the settings of every stage, validated.

``load_mission(path)`` parses a YAML mission into frozen dataclasses. Every error is one line
that names the file, the key path and what was expected, e.g.
``missions/x.yaml: agents[2].position: expected 3 numbers, got 2``.
Paths inside a mission are relative to the mission file.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from covplan.errors import InputError
from covplan.io.files import CSV_COLUMNS, NAME_PATTERN, kind_of, parse_yaml, read_text
from covplan.io.geo import Geo

PARTNER_POLICIES = ("border", "round-robin", "random", "nearest")
INITIAL_ASSIGNMENTS = ("best", "nearest", "first")
SAFE_ACTIONS = ("hold", "land", "rtl")
LAYOUTS = ("ring", "shell")
MIN_START_SEPARATION = 0.01  # m: closer starts make the collision term infinite
MAX_STEPS = 1e8  # integration steps (duration / dt) a plan may take: bounded work


@dataclass(frozen=True)
class Crop:
    """Axis-aligned keep box for landmarks, m, ENU; ``None`` leaves that side open."""

    x_min: float | None = None
    x_max: float | None = None
    y_min: float | None = None
    y_max: float | None = None
    z_min: float | None = None
    z_max: float | None = None

    def is_empty(self) -> bool:
        return all(getattr(self, k) is None for k in _CROP_KEYS)


_CROP_KEYS = ("x_min", "x_max", "y_min", "y_max", "z_min", "z_max")


@dataclass(frozen=True)
class ExtractOptions:
    """Settings of ``covplan extract``.

    voxel: m, edge of the voxel grid (level of detail; one landmark per occupied voxel).
    k: neighbours for the PCA normal of each landmark (eq. 13-14).
    crop: optional keep box applied after extraction.
    max_landmarks: refuse to write more landmarks than this (a guard); None = no guard.
    offset: (3,) m, the local origin subtracted from the input's coordinates (in float64,
      before anything is cast to float32); None = auto: the bounding-box minimum, each axis
      rounded towards zero to 100 m (a scan near the origin keeps its coordinates).
    classes: keep only points of these ASPRS classes (LAS/LAZ; 6 = building); None = all.
    drop_underside: drop landmarks whose outward normal points more than 60 deg below the
      horizon and that lie within one voxel of the structure's lowest point (its ground face,
      which no drone sees).
    """

    voxel: float = 0.1
    k: int = 10
    crop: Crop = field(default_factory=Crop)
    max_landmarks: int | None = None
    offset: tuple[float, float, float] | None = None
    classes: tuple[int, ...] | None = None
    drop_underside: bool = True


@dataclass(frozen=True)
class Structure:
    """What extract reads: ``path`` (mesh or cloud) and its extraction settings."""

    path: Path
    options: ExtractOptions


@dataclass(frozen=True)
class Footprint:
    """The sensor's footprint.

    model: paper (eq. (15): f <= 0, closer to 0 is better) | camera (a smooth footprint of
        the mission's camera, high and flat where a landmark is photographed well; see the
        README's model notes).
    D: m, optimal viewing distance (> 0); for camera the stand-off its attraction pulls to.
    alpha, beta: shape of (15), alpha > beta >= 0. gamma: weight of (15)'s normal-alignment
        term (>= 0).
    transition_deg: deg, camera only: half-width of the smooth edge of the view and incidence
        angles (the footprint is 1 that far inside the camera's limits, 0 that far outside).
    transition: m, camera only: the same for the distance band; None = 0.1 D.
    attraction: camera only, dimensionless (> 0): weight of the pull towards landmarks out
        of view (it acts only where a landmark is out of view, so it never outweighs one in
        view).
    """

    D: float = 2.5
    alpha: float = 0.515
    beta: float = 0.485
    gamma: float = 1.0
    model: str = "paper"
    transition_deg: float = 3.0
    transition: float | None = None
    attraction: float = 0.1

    def transition_m(self) -> float:
        """m, the band's transition half-width."""
        return 0.1 * self.D if self.transition is None else self.transition


@dataclass(frozen=True)
class Collision:
    """Collision avoidance of eq. (9): rho, m, radius of influence (0 disables it);
    structure: the landmarks are bodies to avoid too."""

    rho: float = 0.5
    structure: bool = False


@dataclass(frozen=True)
class Camera:
    """A drone's camera.

    fov_deg: full field of view, degrees (the audit's, and the camera footprint's).
    range: [min, max] m of the distance band (None = [0.5 D, 1.5 D]).
    gsd_mm, image_px: a required ground sampling distance (mm per pixel) and the image
        width (pixels across fov_deg): the band's far end is lowered to where it is met.
    max_incidence_deg: the largest angle between the line of sight and the landmark's
        outward normal (90 = the surface only has to face the camera).
    pitch: (min, max) degrees in [-90, 90] that the camera's pitch can take (a gimbal);
    min == max is a fixed camera (the body yaws, the camera does not pitch); None = the
    view direction is free on the whole sphere (the paper's simulation). Pitch is the angle
    of the view direction above the horizontal (positive up).
    """

    fov_deg: float = 90.0
    range: tuple[float, float] | None = None
    pitch: tuple[float, float] | None = None
    gsd_mm: float | None = None
    image_px: int | None = None
    max_incidence_deg: float = 90.0

    def band(self, D: float) -> tuple[float, float]:
        """(near, far) m: ``range`` (None = [0.5 D, 1.5 D]), its far end lowered to the
        distance at which one pixel covers gsd_mm when that is given (image_px pixels across
        fov_deg: far = gsd image_px / (2 tan(fov / 2)))."""
        near, far = self.range if self.range is not None else (0.5 * D, 1.5 * D)
        if self.gsd_mm is not None and self.image_px is not None:
            far = min(far, self.gsd_far())
        return near, far

    def gsd_far(self) -> float:
        """m, the farthest distance at which the image resolves gsd_mm per pixel."""
        assert self.gsd_mm is not None and self.image_px is not None
        return self.gsd_mm / 1000.0 * self.image_px / (2.0 * math.tan(math.radians(self.fov_deg) / 2))

    def pitch_rad(self) -> tuple[float, float]:
        """(min, max) pitch in rad; (-pi/2, pi/2) when free."""
        if self.pitch is None:
            return (-math.pi / 2, math.pi / 2)
        return (math.radians(self.pitch[0]), math.radians(self.pitch[1]))


@dataclass(frozen=True)
class Agent:
    """One camera drone: name, start position (3,) m ENU, unit view direction (3,), its
    footprint and camera (the mission's, merged with the agent's own keys)."""

    name: str
    position: tuple[float, float, float]
    direction: tuple[float, float, float]
    footprint: Footprint
    camera: Camera = field(default_factory=Camera)


@dataclass(frozen=True)
class AgentLayout:
    """Starts generated for a fleet of any size (``agents: {count: N, layout: ...}``).

    The mission keeps only this spec: the positions depend on the structure, so they are made
    from the landmarks by :func:`covplan.plan.layouts.generate_agents`.
    count: number of agents (>= 1).
    layout: ring (stacked horizontal rings round the structure) | shell (spread over the
        surface offset by ``standoff`` along the landmarks' outward normals).
    standoff: m, distance from the structure (None = footprint.D); must exceed collision.rho.
    altitude: (min, max) m, the z range of the starts (None = the structure's z range, within
        planner.bounds).
    names: prefix of the agents' names: ``<names>1`` .. ``<names>N``.
    """

    count: int
    layout: str = "ring"
    standoff: float | None = None
    altitude: tuple[float, float] | None = None
    names: str = "uav"

    def agent_names(self) -> list[str]:
        return [f"{self.names}{k + 1}" for k in range(self.count)]


@dataclass(frozen=True)
class Exchange:
    """When and with whom agents exchange landmarks (Algorithm 1).

    speed_below: m/s, an agent slower than this may open an exchange.
    min_interval: s, least time between two exchanges opened by the same agent.
    max_interval: s, an agent opens one at the latest after this (Assumption 1).
    partner: who an agent talks to at an exchange. Every policy meets each reachable
        partner within a bounded time (Assumption 1 of the paper: the way the communication
        times are generated is otherwise irrelevant to Theorem 1).
        border (default): round-robin among the partners that would take some of the
        agent's landmarks now (vis better by more than the tolerance: its neighbours across
        a Voronoi border); every ``round_robin_every``-th exchange, and whenever no partner
        would take anything, the reachable partner it has not met for the longest time. A
        pair therefore
        meets at least every round_robin_every x (N - 1) exchanges of the agent, i.e. within
        round_robin_every x (N - 1) x max_interval seconds.
        round-robin: by index over all reachable partners (each every N - 1 exchanges).
        random (seeded) / nearest (nearest first): cycle through all before repeating one.
    range: m, only agents within this distance can talk; None = unlimited.
    min_gain: the tolerance of an exchange, in units of vis (m^2, as f of eq. 15): a
        landmark moves only when the partner's vis exceeds the owner's by more than
        min_gain + min_gain_rel * |owner's vis|. In the mission, ``min_gain: 0.01`` sets the
        absolute part and ``min_gain: "0.1%"`` the relative one (the other is then 0).
        Every move raises Cov by more than the tolerance, so a team can only make finitely
        many moves: the run converges in finite time. The certificate's condition 1 is
        held to the same tolerance.
    min_gain_rel: the relative part (a fraction, 0.001 = 0.1 %).
    round_robin_every: exchanges (a whole number >= 1), border policy only: every this
        many exchanges an agent opens, one goes to the partner it has not met for the
        longest time whatever the borders say (1: always that one). It sets the Assumption-1 bound above.
    """

    speed_below: float = 0.05
    min_interval: float = 1.0
    max_interval: float = 5.0
    partner: str = "border"
    range: float | None = None
    min_gain: float = 0.01
    min_gain_rel: float = 0.0
    round_robin_every: int = 4


@dataclass(frozen=True)
class Bounds:
    """Keep-in box for agent positions, m, ENU."""

    min: tuple[float, float, float]
    max: tuple[float, float, float]


@dataclass(frozen=True)
class Planner:
    """Settings of ``covplan plan``.

    duration: s, simulated time limit. dt: s, integration step.
    max_speed: m/s, saturation of the linear velocity (7).
    max_turn_rate: rad/s, saturation of the angular velocity (8).
    gain_v: 1/s, k_v of (7) applied to the gradient divided by the landmark count.
    gain_w: 1/(m s), k_w of (8), same normalisation.
    turn_below: rad/s, an agent turning slower than this counts as still.
    grad_tol: per-landmark gradient norm (m for p, m^2 for u) under which an agent counts
        as at a local maximum in the Voronoi certificate.
    seed: seed of every random choice (random partner policy).
    initial_assignment: best | nearest | first.
    bounds: optional keep-in box.
    line_of_sight: ownership is visibility-aware: a landmark is only handed to an agent
        that can see it (faces it, ray unobstructed by the structure); see the planner.
    """

    duration: float = 100.0
    dt: float = 0.01
    max_speed: float = 0.5
    max_turn_rate: float = 1.0
    gain_v: float = 1.0
    gain_w: float = 1.0
    turn_below: float = 0.05
    grad_tol: float = 0.01
    seed: int = 0
    initial_assignment: str = "best"
    bounds: Bounds | None = None
    exchange: Exchange = field(default_factory=Exchange)
    line_of_sight: bool = False


@dataclass(frozen=True)
class Event:
    """A team change at time t (s): ``leave`` names an agent, or ``join`` brings a new one."""

    t: float
    leave: str | None = None
    join: Agent | None = None


@dataclass(frozen=True)
class Smooth:
    """Settings of ``covplan smooth``: speed m/s (norm bound), accel m/s^2, yaw_rate rad/s,
    rate Hz (sampling of the references)."""

    speed: float = 0.5
    accel: float = 1.0
    yaw_rate: float = 1.0
    rate: float = 200.0


@dataclass(frozen=True)
class Vehicle:
    """A vehicle's MAVLink connection string; the origin of its local frame (m, world; a
    motion-capture frame: wins over geo and ground alignment); gimbal: auto | v2 | mount | none
    (auto: gimbal manager v2 when the vehicle has one, else ArduPilot's mount); ground: auto |
    none (auto: the world's z = 0 is the ground under the vehicle where it rests)."""

    connection: str
    origin: tuple[float, float, float] | None = None
    gimbal: str = "auto"
    ground: str = "auto"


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

    on_vehicle_loss: abort | reconfigure: what a lost vehicle (no heartbeat, a battery below
    the reserve, its mode taken, removed by the operator) does to the flight: abort sends every
    vehicle to on_abort (as before); reconfigure takes it out of the team and re-plans the
    others from where they are (covplan.fly.replan). battery_reserve: percent of the battery
    (BATTERY_STATUS / SYS_STATUS remaining) below which a vehicle leaves (None: not watched).
    on_leave: land | rtl | hold, where a vehicle that leaves and still listens is sent.
    reconfigure_lead s: the new references take over this long after the loss is detected.
    spares: vehicles connected and prepared at the start that take off and join when one
    leaves (reconfigure), by name."""

    stream_rate: float = 50.0
    takeoff_altitude: float = 1.0
    link_timeout: float = 2.0
    max_error: float = 1.0
    hold: float = 5.0
    on_abort: str = "hold"
    on_finish: str = "land"
    vehicles: dict[str, Vehicle] = field(default_factory=dict)
    ready_timeout: float = 120.0
    start_tolerance: float = 0.1
    start_timeout: float = 30.0
    capture: bool = False
    ground_tolerance: float = 0.5
    still_speed: float = 0.1
    on_vehicle_loss: str = "abort"
    battery_reserve: float | None = None
    on_leave: str = "land"
    reconfigure_lead: float = 1.5
    spares: dict[str, Vehicle] = field(default_factory=dict)


LOSS_POLICIES = ("abort", "reconfigure")
AUTOPILOTS = ("px4", "ardupilot")


@dataclass(frozen=True)
class Export:
    """Settings of ``covplan export`` (autopilot missions for QGroundControl and friends).

    autopilot: px4 | ardupilot, the firmware the missions are written for (its gimbal and yaw
        commands, its home item). tolerance: m, the largest deviation of the waypoint path from
        the smoothed trajectory. yaw_tolerance: deg, the largest deviation of the heading or
        the camera pitch between waypoints. speed: m/s of the waypoint legs; None = each
        vehicle's mean speed along its trajectory. acceptance_radius: m, a waypoint counts as
        reached within this distance. capture: a camera capture at the final pose.
        stagger: s, vehicle k (in mission order) starts k * stagger later.
    """

    autopilot: str = "px4"
    tolerance: float = 0.1
    yaw_tolerance: float = 10.0
    speed: float | None = None
    acceptance_radius: float = 0.3
    capture: bool = False
    stagger: float = 0.0


@dataclass(frozen=True)
class Mission:
    """A whole mission. ``source`` is the mission file; all paths are resolved against it.

    agents: the starting team; empty while ``layout`` is set and not yet generated.
    obstacles: (K, 3) m, ENU, fixed points agents keep rho away from.
    layout: the spec of generated starts (``agents:`` given as a mapping), else None.
    """

    name: str
    source: Path
    structure: Structure | None
    landmarks: Path | None
    footprint: Footprint
    collision: Collision
    agents: tuple[Agent, ...]
    planner: Planner
    smooth: Smooth
    fly: Fly
    camera: Camera
    events: tuple[Event, ...]
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    geo: Geo | None = None  # where the world frame is on Earth (outdoor fleets, export)
    # ``geo: from-structure``: the anchor is the structure's recorded CRS and offset; resolved
    # once the landmarks are known (covplan.extract.extract.resolve_geo), then set in ``geo``
    geo_from_structure: bool = False
    layout: AgentLayout | None = None
    export: Export = field(default_factory=Export)

    def agent_names(self) -> list[str]:
        """The names of the starting team (known before a layout is generated)."""
        return self.layout.agent_names() if self.layout is not None else [a.name for a in self.agents]


# --------------------------------------------------------------------------- validation


class _V:
    """Validation context: the file being read, for messages."""

    def __init__(self, source: Path) -> None:
        self.source = source

    def fail(self, key: str, msg: str) -> InputError:
        return InputError(f"{self.source}: {key}: {msg}" if key else f"{self.source}: {msg}")

    def mapping(self, value: Any, key: str, allowed: tuple[str, ...],
                required: tuple[str, ...] = ()) -> dict[str, Any]:
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a mapping, got {kind_of(value)}")
        for k in value:
            if not isinstance(k, str) or k not in allowed:
                near = _nearest(str(k), allowed)
                hint = f" (did you mean '{near}'?)" if near else ""
                where = f"{key}.{k}" if key else str(k)
                raise self.fail(where, f"unknown key{hint}; expected one of {', '.join(allowed)}")
        for k in required:
            if k not in value:
                raise self.fail(_join(key, k), "missing required key")
        return value

    def number(self, d: dict[str, Any], key: str, path: str, default: float | None, *,
               lo: float | None = None, hi: float | None = None, lo_open: bool = False,
               integer: bool = False, optional: bool = False) -> Any:
        where = _join(path, key)
        if key not in d or (d[key] is None and optional):
            if default is None and not optional:
                raise self.fail(where, "missing required key")
            return default
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(where, f"expected a number, got {kind_of(v)}")
        if integer and (not float(v).is_integer()):
            raise self.fail(where, f"expected a whole number, got {v}")
        if not math.isfinite(v):
            raise self.fail(where, f"expected a finite number, got {v}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise self.fail(where, f"expected a number {'>' if lo_open else '>='} {lo:g}, got {v}")
        if hi is not None and v > hi:
            raise self.fail(where, f"expected a number <= {hi:g}, got {v}")
        return int(v) if integer else float(v)

    def vector(self, v: Any, where: str, n: int = 3) -> tuple[float, ...]:
        if not isinstance(v, (list, tuple)):
            raise self.fail(where, f"expected {n} numbers, got {kind_of(v)}")
        if len(v) != n:
            raise self.fail(where, f"expected {n} numbers, got {len(v)}")
        out = []
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise self.fail(f"{where}[{i}]", f"expected a number, got {kind_of(x)}")
            if not math.isfinite(x):
                raise self.fail(f"{where}[{i}]", f"expected a finite number, got {x}")
            out.append(float(x))
        return tuple(out)

    def choice(self, d: dict[str, Any], key: str, path: str, default: str,
               options: tuple[str, ...]) -> str:
        v = d.get(key, default)
        if v not in options:
            near = _nearest(str(v), options)
            hint = f" (did you mean '{near}'?)" if near else ""
            raise self.fail(_join(path, key), f"expected one of {', '.join(options)}, got {v!r}{hint}")
        return str(v)

    def boolean(self, d: dict[str, Any], key: str, path: str, default: bool) -> bool:
        v = d.get(key, default)
        if not isinstance(v, bool):
            raise self.fail(_join(path, key), f"expected true or false, got {kind_of(v)}")
        return v

    def string(self, d: dict[str, Any], key: str, path: str, default: str | None = None) -> str:
        if key not in d:
            if default is None:
                raise self.fail(_join(path, key), "missing required key")
            return default
        v = d[key]
        if not isinstance(v, str) or not v:
            raise self.fail(_join(path, key), f"expected a non-empty string, got {kind_of(v)}")
        return v

    def path(self, v: Any, where: str) -> Path:
        if not isinstance(v, str) or not v:
            raise self.fail(where, f"expected a file path, got {kind_of(v)}")
        p = Path(v)
        return p if p.is_absolute() else (self.source.parent / p)


def _nearest(word: str, options: tuple[str, ...]) -> str | None:
    """The option closest to ``word`` (case-insensitive), or None."""
    lower = {o.lower(): o for o in options}
    near = difflib.get_close_matches(word.lower(), list(lower), n=1, cutoff=0.5)
    if not near:
        near = [o for o in lower if o[0] == word.lower()[:1]][:1]
    return lower[near[0]] if near else None


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


_TOP = ("name", "structure", "landmarks", "footprint", "collision", "agents", "planner",
        "smooth", "fly", "camera", "events", "obstacles", "geo", "export")


def parse_footprint(v: _V, raw: Any, where: str, base: Footprint) -> Footprint:
    d = v.mapping(raw, where, ("D", "alpha", "beta", "gamma"))
    D = v.number(d, "D", where, base.D, lo=0.0, lo_open=True)
    alpha = v.number(d, "alpha", where, base.alpha, lo=0.0, lo_open=True)
    beta = v.number(d, "beta", where, base.beta, lo=0.0)
    gamma = v.number(d, "gamma", where, base.gamma, lo=0.0)
    if not alpha > beta:
        raise v.fail(_join(where, "beta"),
                     f"expected alpha > beta >= 0 so that (15) stays bounded, got alpha={alpha:g}, "
                     f"beta={beta:g}")
    return Footprint(D, alpha, beta, gamma)


def parse_extract_options(v: _V, d: dict[str, Any], where: str) -> ExtractOptions:
    voxel = v.number(d, "voxel", where, 0.1, lo=0.0, lo_open=True)
    k = v.number(d, "k", where, 10, lo=3, integer=True)
    cd = v.mapping(d.get("crop"), _join(where, "crop"), _CROP_KEYS)
    crop = Crop(**{c: v.number(cd, c, _join(where, "crop"), None, optional=True) for c in _CROP_KEYS})
    for axis in "xyz":
        lo, hi = getattr(crop, f"{axis}_min"), getattr(crop, f"{axis}_max")
        if lo is not None and hi is not None and lo >= hi:
            raise v.fail(_join(where, f"crop.{axis}_max"),
                         f"expected {axis}_max > {axis}_min, got {hi:g} <= {lo:g}")
    max_lm = v.number(d, "max_landmarks", where, None, lo=1, integer=True, optional=True)
    offset = None
    raw_off = d.get("offset", "auto")
    if raw_off != "auto":
        if isinstance(raw_off, str):
            raise v.fail(_join(where, "offset"), f"expected auto or 3 numbers, got {raw_off!r}")
        offset = v.vector(raw_off, _join(where, "offset"))
    classes = None
    if d.get("classes") is not None:
        raw_cls = d["classes"]
        if not isinstance(raw_cls, list) or not raw_cls:
            raise v.fail(_join(where, "classes"),
                         f"expected a non-empty list of ASPRS class numbers, got {kind_of(raw_cls)}")
        for i, c in enumerate(raw_cls):
            if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c <= 255:
                raise v.fail(f"{_join(where, 'classes')}[{i}]",
                             f"expected an ASPRS class number 0-255, got {kind_of(c)}")
        classes = tuple(sorted(set(raw_cls)))
    drop = v.boolean(d, "drop_underside", where, True)
    return ExtractOptions(voxel, k, crop, max_lm, offset, classes, drop)


CAMERA_KEYS = ("fov_deg", "range", "pitch")
PITCH_TOL_DEG = 0.01  # a fixed camera's start direction must have its pitch within this


def parse_camera(v: _V, raw: Any, where: str, base: Camera) -> Camera:
    """A camera mapping merged over ``base`` (the mission's camera for an agent's)."""
    cam = v.mapping(raw, where, CAMERA_KEYS)
    crange = base.range
    if cam.get("range") is not None:
        r = v.vector(cam["range"], _join(where, "range"), 2)
        if not 0 <= r[0] < r[1]:
            raise v.fail(_join(where, "range"), f"expected 0 <= min < max, got {list(r)}")
        crange = (r[0], r[1])
    pitch = base.pitch
    if "pitch" in cam:
        w = _join(where, "pitch")
        pr = cam["pitch"]
        if pr is None:
            pitch = None
        else:
            if isinstance(pr, (int, float)) and not isinstance(pr, bool):
                lo = hi = v.number(cam, "pitch", where, None, lo=-90.0, hi=90.0)
            elif isinstance(pr, (list, tuple)):
                lo, hi = v.vector(pr, w, 2)
            else:
                raise v.fail(w, f"expected a pitch in degrees or [min, max] degrees, got "
                             f"{kind_of(pr)}")
            if not -90.0 <= lo <= hi <= 90.0:
                raise v.fail(w, f"expected -90 <= min <= max <= 90 degrees, got "
                             f"[{lo:g}, {hi:g}]")
            pitch = (lo, hi)
    fov = v.number(cam, "fov_deg", where, base.fov_deg, lo=0.0, lo_open=True, hi=180.0)
    return Camera(fov, crange, pitch)


def _check_start_pitch(v: _V, where: str, name: str, direction: np.ndarray,
                       cam: Camera) -> None:
    if cam.pitch is None:
        return
    lo, hi = cam.pitch
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, float(direction[2])))))
    if lo - PITCH_TOL_DEG <= pitch <= hi + PITCH_TOL_DEG:
        return
    if lo == hi:
        h = math.hypot(direction[0], direction[1])
        yaw = math.atan2(direction[1], direction[0]) if h > 1e-9 else 0.0
        want = [round(math.cos(math.radians(lo)) * math.cos(yaw), 4),
                round(math.cos(math.radians(lo)) * math.sin(yaw), 4),
                round(math.sin(math.radians(lo)), 4)]
        raise v.fail(_join(where, "direction"),
                     f"agent '{name}' has a fixed camera at pitch {lo:g} deg but starts looking "
                     f"at pitch {pitch:.3g} deg; expected a direction at pitch {lo:g} deg, e.g. "
                     f"{want} (same heading)")
    raise v.fail(_join(where, "direction"),
                 f"agent '{name}' starts looking at pitch {pitch:.3g} deg, outside its camera's "
                 f"pitch limits [{lo:g}, {hi:g}] deg")


def _parse_agent(v: _V, raw: Any, where: str, fp: Footprint, camera: Camera) -> Agent:
    d = v.mapping(raw, where, ("name", "position", "direction", "footprint", "camera"),
                  required=("name", "position"))
    name = v.string(d, "name", where)
    if not re.fullmatch(NAME_PATTERN, name):
        raise v.fail(_join(where, "name"), f"expected a name of letters, digits, '_', '-' or '.' "
                     f"(1-64, starting with a letter or digit; safe as a file name), got {name!r}")
    if name.lower() in CSV_COLUMNS:
        raise v.fail(_join(where, "name"), f"'{name}' is a column name of covplan's CSV files "
                     f"(it would collide in coverage.csv); expected another name")
    pos = v.vector(d["position"], _join(where, "position"))
    dirv = np.array(v.vector(d.get("direction", [1, 0, 0]), _join(where, "direction")))
    nrm = float(np.linalg.norm(dirv))
    if nrm < 1e-9:
        raise v.fail(_join(where, "direction"), "expected a non-zero direction vector")
    dirv = dirv / nrm
    afp = parse_footprint(v, d.get("footprint"), _join(where, "footprint"), fp)
    cam = parse_camera(v, d.get("camera"), _join(where, "camera"), camera)
    _check_start_pitch(v, where, name, dirv, cam)
    return Agent(name, pos, (float(dirv[0]), float(dirv[1]), float(dirv[2])), afp,  # type: ignore[arg-type]
                 cam)


def required_separation(rho: float) -> float:
    """m: how far apart any two poses entering a plan must be: max(1 cm, rho)."""
    return max(MIN_START_SEPARATION, rho)


def _check_separation(v: _V, poses: list[tuple[str, Agent]], rho: float, when: str = "start"
                      ) -> None:
    """Every two of ``poses`` ((mission key, agent)) at least max(1 cm, rho) apart."""
    if len(poses) < 2:
        return
    need = required_separation(rho)
    P = np.array([a.position for _, a in poses])
    dist = np.linalg.norm(P[:, None, :] - P[None, :, :], axis=2)
    np.fill_diagonal(dist, np.inf)
    i, j = np.unravel_index(np.argmin(dist), dist.shape)
    if dist[i, j] < need:
        a, b = sorted((int(i), int(j)))
        why = "the collision term would be infinite" if need == MIN_START_SEPARATION else \
            f"max(1 cm, rho={rho:g} m)"
        raise v.fail(f"{poses[b][0]}.position",
                     f"agents '{poses[a][1].name}' and '{poses[b][1].name}' {when} "
                     f"{dist[i, j]:.3g} m apart; expected at least {need:g} m ({why})")


def _check_obstacles(v: _V, poses: list[tuple[str, Agent]], obstacles: np.ndarray, rho: float
                     ) -> None:
    """Every start and join at least max(1 cm, rho) from every obstacle."""
    if len(obstacles) == 0:
        return
    need = required_separation(rho)
    for where, a in poses:
        d = np.linalg.norm(obstacles - np.array(a.position), axis=1)
        k = int(np.argmin(d))
        if d[k] < need:
            raise v.fail(f"{where}.position", f"agent '{a.name}' starts {d[k]:.3g} m from "
                         f"obstacles[{k}]; expected at least {need:g} m (max(1 cm, rho))")


def load_mission(path: Path | str) -> Mission:
    """Load and validate a mission YAML file."""
    src = Path(path)
    if not src.exists():
        raise InputError(f"{src}: no such mission file")
    raw = parse_yaml(read_text(src, "mission file"), src)
    return parse_mission(raw, src)


def parse_mission(raw: Any, src: Path) -> Mission:
    v = _V(src)
    top = v.mapping(raw, "", _TOP, required=("agents",))
    name = v.string(top, "name", "", src.stem)

    structure = None
    if top.get("structure") is not None:
        sd = v.mapping(top["structure"], "structure",
                       ("path", "voxel", "k", "crop", "max_landmarks", "offset", "classes",
                        "drop_underside"), required=("path",))
        structure = Structure(v.path(sd["path"], "structure.path"),
                              parse_extract_options(v, sd, "structure"))
    landmarks = v.path(top["landmarks"], "landmarks") if top.get("landmarks") is not None else None

    fp = parse_footprint(v, top.get("footprint"), "footprint", Footprint())
    cd = v.mapping(top.get("collision"), "collision", ("rho", "structure"))
    collision = Collision(v.number(cd, "rho", "collision", 0.5, lo=0.0),
                          v.boolean(cd, "structure", "collision", False))

    araw = top["agents"]
    camera = parse_camera(v, top.get("camera"), "camera", Camera())
    layout = None
    agents: list[Agent] = []
    if isinstance(araw, dict):
        layout = _parse_layout(v, araw, fp, collision)
        names = layout.agent_names()
    else:
        if not isinstance(araw, list):
            raise v.fail("agents", f"expected a list of agents or a layout mapping ({{count: N, "
                         f"layout: ring}}), got {kind_of(araw)}")
        if len(araw) < 1:
            raise v.fail("agents", "expected at least one agent, got 0")
        agents = [_parse_agent(v, a, f"agents[{i}]", fp, camera) for i, a in enumerate(araw)]
        seen: dict[str, int] = {}
        for i, a in enumerate(agents):
            if a.name in seen:
                raise v.fail(f"agents[{i}].name",
                             f"duplicate agent name '{a.name}' (also agents[{seen[a.name]}])")
            seen[a.name] = i
        _check_separation(v, [(f"agents[{i}]", a) for i, a in enumerate(agents)], collision.rho)
        names = [a.name for a in agents]

    planner = _parse_planner(v, top.get("planner"))
    events = _parse_events(v, top.get("events"), fp, camera, names, planner)

    sm = v.mapping(top.get("smooth"), "smooth", ("speed", "accel", "yaw_rate", "rate"))
    smooth = Smooth(v.number(sm, "speed", "smooth", 0.5, lo=0.0, lo_open=True),
                    v.number(sm, "accel", "smooth", 1.0, lo=0.0, lo_open=True),
                    v.number(sm, "yaw_rate", "smooth", 1.0, lo=0.0, lo_open=True),
                    v.number(sm, "rate", "smooth", 200.0, lo=0.0, lo_open=True))

    fly = _parse_fly(v, top.get("fly"), set(names) | {
        e.join.name for e in events if e.join is not None})

    obstacles = _parse_obstacles(v, top.get("obstacles"))
    joins = [(f"events[{k}].join", e.join, e.t) for k, e in enumerate(events) if e.join]
    # Joins at the same instant among themselves, and at t=0 against the starts (later joins
    # are checked against where the agents then are, by the planner).
    for t in sorted({t for _, _, t in joins}):
        now = [(w, a) for w, a, tj in joins if tj == t]
        if t == 0:
            now = [(f"agents[{i}]", a) for i, a in enumerate(agents)] + now
        _check_separation(v, now, collision.rho, "are (at t=0)" if t == 0 else f"join at "
                          f"t={t:g}")
    _check_obstacles(v, [(f"agents[{i}]", a) for i, a in enumerate(agents)] +
                     [(w, a) for w, a, _ in joins], obstacles, collision.rho)
    geo_from_structure = top.get("geo") == "from-structure"
    if geo_from_structure and structure is None and landmarks is None:
        raise v.fail("geo", "from-structure needs a structure or a landmark file to take the "
                     "anchor from")
    geo = None if geo_from_structure else _parse_geo(v, top.get("geo"))
    if layout is not None and layout.altitude is not None and planner.bounds is not None:
        lo, hi = planner.bounds.min[2], planner.bounds.max[2]
        if layout.altitude[0] > hi or layout.altitude[1] < lo:
            raise v.fail("agents.altitude", f"expected a range meeting planner.bounds in z "
                         f"[{lo:g}, {hi:g}], got {list(layout.altitude)}")
    return Mission(name, src, structure, landmarks, fp, collision, tuple(agents), planner, smooth,
                   fly, camera, tuple(events), obstacles, geo, geo_from_structure, layout,
                   _parse_export(v, top.get("export")))


def _parse_layout(v: _V, raw: dict[str, Any], fp: Footprint, collision: Collision) -> AgentLayout:
    w = "agents"
    d = v.mapping(raw, w, ("count", "layout", "standoff", "altitude", "names"), required=("count",))
    count = v.number(d, "count", w, None, lo=1, integer=True)
    layout = v.choice(d, "layout", w, "ring", LAYOUTS)
    standoff = v.number(d, "standoff", w, None, lo=0.0, lo_open=True, optional=True)
    if (standoff if standoff is not None else fp.D) <= collision.rho:
        what = f"agents.standoff ({standoff:g})" if standoff is not None else \
            f"footprint.D ({fp.D:g}, the default stand-off)"
        raise v.fail(_join(w, "standoff"), f"expected a stand-off above collision.rho "
                     f"({collision.rho:g} m), got {what}")
    altitude = None
    if d.get("altitude") is not None:
        a = v.vector(d["altitude"], _join(w, "altitude"), 2)
        if not a[0] <= a[1]:
            raise v.fail(_join(w, "altitude"), f"expected [min, max] with min <= max, got {list(a)}")
        altitude = (a[0], a[1])
    names = v.string(d, "names", w, "uav")
    return AgentLayout(count, layout, standoff, altitude, names)


def _parse_export(v: _V, raw: Any) -> Export:
    w = "export"
    d = v.mapping(raw, w, ("autopilot", "tolerance", "yaw_tolerance", "speed", "acceptance_radius",
                           "capture", "stagger"))
    return Export(v.choice(d, "autopilot", w, "px4", AUTOPILOTS),
                  v.number(d, "tolerance", w, 0.1, lo=0.0, lo_open=True),
                  v.number(d, "yaw_tolerance", w, 10.0, lo=0.0, lo_open=True, hi=180.0),
                  v.number(d, "speed", w, None, lo=0.0, lo_open=True, optional=True),
                  v.number(d, "acceptance_radius", w, 0.3, lo=0.0, lo_open=True),
                  v.boolean(d, "capture", w, False),
                  v.number(d, "stagger", w, 0.0, lo=0.0))


def _parse_geo(v: _V, raw: Any) -> Geo | None:
    if raw is None:
        return None
    if isinstance(raw, str):
        raise v.fail("geo", f"expected a mapping (lat, lon, alt, heading) or from-structure, got "
                     f"{raw!r}")
    d = v.mapping(raw, "geo", ("lat", "lon", "alt", "heading"), required=("lat", "lon"))
    heading = v.number(d, "heading", "geo", 90.0)
    if not 0.0 <= heading < 360.0:
        raise v.fail("geo.heading", f"expected degrees in [0, 360), got {heading:g}")
    return Geo(v.number(d, "lat", "geo", None, lo=-90.0, hi=90.0),
               v.number(d, "lon", "geo", None, lo=-180.0, hi=180.0),
               v.number(d, "alt", "geo", 0.0), heading)


def _parse_planner(v: _V, raw: Any) -> Planner:
    w = "planner"
    d = v.mapping(raw, w, ("duration", "dt", "max_speed", "max_turn_rate", "gain_v", "gain_w",
                           "turn_below", "grad_tol", "seed", "initial_assignment", "bounds",
                           "exchange", "line_of_sight"))
    ed = v.mapping(d.get("exchange"), "planner.exchange",
                   ("speed_below", "min_interval", "max_interval", "partner", "range",
                    "min_gain", "round_robin_every"))
    we = "planner.exchange"
    min_iv = v.number(ed, "min_interval", we, 1.0, lo=0.0)
    max_iv = v.number(ed, "max_interval", we, max(5.0, min_iv), lo=0.0, lo_open=True)
    if max_iv < min_iv:
        raise v.fail(f"{we}.max_interval",
                     f"expected max_interval >= min_interval ({min_iv:g}), got {max_iv:g}")
    exchange = Exchange(
        v.number(ed, "speed_below", we, 0.05, lo=0.0, lo_open=True), min_iv, max_iv,
        v.choice(ed, "partner", we, Exchange.partner, PARTNER_POLICIES),
        v.number(ed, "range", we, None, lo=0.0, lo_open=True, optional=True),
        *_parse_min_gain(v, ed.get("min_gain", Exchange.min_gain), f"{we}.min_gain"),
        v.number(ed, "round_robin_every", we, Exchange.round_robin_every, lo=1, hi=10_000,
                 integer=True))
    bounds = None
    if d.get("bounds") is not None:
        bd = v.mapping(d["bounds"], "planner.bounds", ("min", "max"), required=("min", "max"))
        lo = v.vector(bd["min"], "planner.bounds.min")
        hi = v.vector(bd["max"], "planner.bounds.max")
        if not all(a < b for a, b in zip(lo, hi, strict=True)):
            raise v.fail("planner.bounds", f"expected min < max on every axis, got {list(lo)} and "
                         f"{list(hi)}")
        bounds = Bounds(lo, hi)  # type: ignore[arg-type]
    duration = v.number(d, "duration", w, 100.0, lo=0.0, lo_open=True)
    dt = v.number(d, "dt", w, 0.01, lo=0.0, lo_open=True)
    if dt > duration:
        raise v.fail("planner.dt", f"expected dt <= duration ({duration:g}), got {dt:g}")
    steps = duration / dt
    if steps > MAX_STEPS:
        raise v.fail("planner.dt", f"duration {duration:g} s / dt {dt:g} s means {steps:.3g} integration "
                     f"steps; expected at most {MAX_STEPS:.0e} (raise dt or shorten duration)")
    return Planner(
        duration, dt,
        v.number(d, "max_speed", w, 0.5, lo=0.0, lo_open=True),
        v.number(d, "max_turn_rate", w, 1.0, lo=0.0, lo_open=True),
        v.number(d, "gain_v", w, 1.0, lo=0.0, lo_open=True),
        v.number(d, "gain_w", w, 1.0, lo=0.0, lo_open=True),
        v.number(d, "turn_below", w, 0.05, lo=0.0, lo_open=True),
        v.number(d, "grad_tol", w, 0.01, lo=0.0, lo_open=True),
        v.number(d, "seed", w, 0, lo=0, hi=2**32 - 1, integer=True),
        v.choice(d, "initial_assignment", w, "best", INITIAL_ASSIGNMENTS),
        bounds, exchange, v.boolean(d, "line_of_sight", w, False))


def _parse_min_gain(v: _V, raw: Any, where: str) -> tuple[float, float]:
    """(absolute, relative) tolerance from a number (absolute) or a string "P%" (relative)."""
    if isinstance(raw, str) and raw.strip().endswith("%"):
        try:
            pct = float(raw.strip()[:-1])
        except ValueError:
            pct = math.nan
        if not math.isfinite(pct) or not 0 <= pct < 100:
            raise v.fail(where, f"expected a percentage between 0% and 100%, got {raw!r}")
        return 0.0, pct / 100.0
    if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw) \
            or raw < 0:
        raise v.fail(where, f"expected a number >= 0 (absolute, units of vis) or a percentage "
                     f"such as \"0.1%\" (relative), got {kind_of(raw)}")
    return float(raw), 0.0


def _parse_events(v: _V, raw: Any, fp: Footprint, camera: Camera, names: list[str],
                  planner: Planner) -> list[Event]:
    if raw is None:
        return []
    if not isinstance(raw, list):
        raise v.fail("events", f"expected a list of events, got {kind_of(raw)}")
    present = set(names)
    known = set(names)
    out: list[Event] = []
    last_t = -math.inf
    for i, e in enumerate(raw):
        w = f"events[{i}]"
        d = v.mapping(e, w, ("t", "leave", "join"), required=("t",))
        t = v.number(d, "t", w, None, lo=0.0)
        if t < last_t:
            raise v.fail(f"{w}.t", f"expected events in time order, got {t:g} after {last_t:g}")
        last_t = t
        if ("leave" in d) == ("join" in d):
            raise v.fail(w, "expected exactly one of 'leave' or 'join'")
        if "leave" in d:
            who = v.string(d, "leave", w)
            if who not in present:
                raise v.fail(f"{w}.leave", f"no agent '{who}' is present at t={t:g}")
            present.discard(who)
            if not present:
                raise v.fail(f"{w}.leave", "the last agent cannot leave")
            out.append(Event(t, leave=who))
        else:
            agent = _parse_agent(v, d["join"], f"{w}.join", fp, camera)
            if agent.name in known:
                raise v.fail(f"{w}.join.name", f"duplicate agent name '{agent.name}'")
            known.add(agent.name)
            present.add(agent.name)
            out.append(Event(t, join=agent))
    return out


def _parse_fly(v: _V, raw: Any, names: set[str]) -> Fly:
    w = "fly"
    d = v.mapping(raw, w, ("stream_rate", "takeoff_altitude", "link_timeout", "max_error", "hold",
                           "on_abort", "on_finish", "vehicles", "ready_timeout",
                           "start_tolerance", "start_timeout", "capture", "ground_tolerance",
                           "still_speed", "on_vehicle_loss", "battery_reserve", "on_leave",
                           "reconfigure_lead", "spares"))
    vd = v.mapping(d.get("vehicles"), "fly.vehicles", tuple(sorted(names)))
    vehicles = {nm: _parse_vehicle(v, spec, f"fly.vehicles.{nm}") for nm, spec in vd.items()}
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
        spares[nm] = _parse_vehicle(v, spec, sw)
    return Fly(
        v.number(d, "stream_rate", w, 50.0, lo=0.0, lo_open=True),
        v.number(d, "takeoff_altitude", w, 1.0, lo=0.0, lo_open=True),
        v.number(d, "link_timeout", w, 2.0, lo=0.0, lo_open=True),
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
        spares)


def _parse_vehicle(v: _V, spec: Any, sw: str) -> Vehicle:
    sd = v.mapping(spec, sw, ("connection", "origin", "gimbal", "ground"),
                   required=("connection",))
    origin = v.vector(sd["origin"], f"{sw}.origin") if sd.get("origin") is not None else None
    return Vehicle(v.string(sd, "connection", sw), origin,  # type: ignore[arg-type]
                   v.choice(sd, "gimbal", sw, "auto", ("auto", "v2", "mount", "none")),
                   v.choice(sd, "ground", sw, "auto", ("auto", "none")))


def _parse_obstacles(v: _V, raw: Any) -> np.ndarray:
    if raw is None:
        return np.zeros((0, 3))
    if isinstance(raw, str):
        p = v.path(raw, "obstacles")
        if not p.exists():
            raise v.fail("obstacles", f"no such point file {p}")
        if p.suffix.lower() == ".ply":
            from covplan.io.ply import read_vertices

            cols, _ = read_vertices(p)
            if not {"x", "y", "z"} <= set(cols):
                raise v.fail("obstacles", f"{p} has no x y z properties")
            pts = np.column_stack([cols["x"], cols["y"], cols["z"]])
        else:
            try:
                pts = np.loadtxt(p, ndmin=2, usecols=(0, 1, 2))
            except ValueError as exc:
                raise v.fail("obstacles", f"cannot read points from {p} ({exc})") from None
        if not np.isfinite(pts).all():
            raise v.fail("obstacles", f"{p} has NaN or infinite coordinates")
        return pts.astype(np.float64)
    if not isinstance(raw, list):
        raise v.fail("obstacles", f"expected a list of [x, y, z] or a point file, got {kind_of(raw)}")
    pts = [v.vector(p, f"obstacles[{i}]") for i, p in enumerate(raw)]
    return np.array(pts, dtype=np.float64).reshape(-1, 3)
