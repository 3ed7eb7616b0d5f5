"""The whole mission: its top-level keys, ``load_mission`` and ``parse_mission``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from covplan.errors import InputError
from covplan.io.files import LIMITS, parse_yaml, read_text
from covplan.io.geo import Geo
from covplan.mission.agents import Agent, AgentLayout, parse_agents
from covplan.mission.camera import Camera, parse_camera
from covplan.mission.collision import (
    Collision,
    _check_obstacles,
    _check_separation,
    _parse_obstacles,
    parse_collision,
)
from covplan.mission.events import Event, _parse_events
from covplan.mission.export import Export, _parse_export
from covplan.mission.fly import Fly, _parse_fly
from covplan.mission.footprint import Footprint, check_camera_footprint, parse_footprint
from covplan.mission.geo import _parse_geo
from covplan.mission.keys import key
from covplan.mission.planner import Planner, _parse_planner
from covplan.mission.smooth import Smooth, parse_smooth
from covplan.mission.structure import Structure, parse_structure
from covplan.mission.sweep import Sweep, _parse_sweep
from covplan.mission.validate import _V


@dataclass(frozen=True)
class Mission:
    """A whole mission. ``source`` is the mission file; all paths are resolved against it.

    agents: the starting team; empty while ``layout`` is set and not yet generated.
    obstacles: (K, 3) m, ENU, fixed points agents keep rho away from.
    layout: the spec of generated starts (``agents:`` given as a mapping), else None.
    """

    name: str = key("the mission's name (default: the file's name without .yaml)",
                    schema={"type": "string", "minLength": 1})
    source: Path = key("the mission file", yaml=False)
    structure: Structure | None = key("the structure to cover: a mesh or cloud and how landmarks "
                                      "are extracted from it")
    landmarks: Path | None = key("a landmark file (.ply) to plan on instead of extracting them, "
                                 "relative to the mission file", schema={"type": "string",
                                                                         "minLength": 1})
    footprint: Footprint = key("the camera footprint of eq. (15), every agent's unless it has "
                               "its own")
    collision: Collision = key("collision avoidance, eq. (9)")
    agents: tuple[Agent, ...] = key(
        "the starting team: a list of agents, or a layout generated for a fleet of any size",
        required=True, nullable=False,
        schema={"anyOf": [{"type": "array", "minItems": 1, "items": {"$ref": Agent}},
                          {"$ref": AgentLayout}]})
    planner: Planner = key("the settings of covplan plan")
    smooth: Smooth = key("the settings of covplan smooth")
    fly: Fly = key("the settings of covplan fly")
    camera: Camera = key("the drones' camera, every agent's unless it has its own")
    events: tuple[Event, ...] = key("team changes in time (leave or join)", nullable=True)
    obstacles: np.ndarray = key(
        "fixed points agents keep rho away from: a list of [x, y, z] m, ENU, or a point file "
        "(.ply, or text with x y z columns) relative to the mission file",
        factory=lambda: np.zeros((0, 3)), nullable=True,
        schema={"anyOf": [{"type": "array", "items": {"$ref": "vector3"}},
                          {"type": "string", "minLength": 1}]})
    geo: Geo | None = key(  # where the world frame is on Earth (outdoor fleets, export)
        "where the world frame is on Earth: a WGS84 anchor, or from-structure (the structure's "
        "recorded CRS and offset)", None,
        schema={"anyOf": [{"$ref": Geo}, {"const": "from-structure"}]})
    # ``geo: from-structure``: the anchor is the structure's recorded CRS and offset; resolved
    # once the landmarks are known (covplan.extract.extract.resolve_geo), then set in ``geo``
    geo_from_structure: bool = key("geo: from-structure, not yet resolved", False, yaml=False)
    layout: AgentLayout | None = key("the spec of generated starts", None, yaml=False)
    export: Export = key("the settings of covplan export", factory=Export)
    sweep: Sweep = key("the settings of covplan sweep (its cluster's TLS)", factory=Sweep)

    SCHEMA: ClassVar[dict[str, Any]] = {  # geo: from-structure needs something to take it from
        "if": {"properties": {"geo": {"const": "from-structure"}}, "required": ["geo"]},
        "then": {"anyOf": [{"properties": {"structure": {"type": "object"}},
                            "required": ["structure"]},
                           {"properties": {"landmarks": {"type": "string"}},
                            "required": ["landmarks"]}]}}

    def agent_names(self) -> list[str]:
        """The names of the starting team (known before a layout is generated)."""
        return self.layout.agent_names() if self.layout is not None else [a.name for a in self.agents]


_TOP = ("name", "structure", "landmarks", "footprint", "collision", "agents", "planner",
        "smooth", "fly", "camera", "events", "obstacles", "geo", "export", "sweep")


def load_mission(path: Path | str) -> Mission:
    """Load and validate a mission YAML file."""
    src = Path(path)
    if not src.exists():
        raise InputError(f"{src}: no such mission file")
    raw = parse_yaml(read_text(src, "mission file", LIMITS.mission), src)
    return parse_mission(raw, src)


def parse_mission(raw: Any, src: Path) -> Mission:
    v = _V(src)
    top = v.mapping(raw, "", _TOP, required=("agents",))
    name = v.string(top, "name", "", src.stem)

    structure = parse_structure(v, top.get("structure"))
    landmarks = v.path(top["landmarks"], "landmarks") if top.get("landmarks") is not None else None

    fp = parse_footprint(v, top.get("footprint"), "footprint", Footprint())
    collision = parse_collision(v, top.get("collision"))

    camera = parse_camera(v, top.get("camera"), "camera", Camera())
    check_camera_footprint(v, "footprint", fp, camera)
    layout, agents, names = parse_agents(v, top["agents"], fp, camera, collision)

    planner = _parse_planner(v, top.get("planner"))
    events = _parse_events(v, top.get("events"), fp, camera, names, planner)

    smooth = parse_smooth(v, top.get("smooth"))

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
                   _parse_export(v, top.get("export")), _parse_sweep(v, top.get("sweep")))
