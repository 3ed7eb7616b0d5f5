"""``agents:``: the starting team, as a list of agents or a layout generated for a fleet of any size."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from covplan.io.files import CSV_COLUMNS, NAME_PATTERN, kind_of
from covplan.mission.camera import Camera, _check_start_pitch, parse_camera
from covplan.mission.collision import Collision, _check_separation
from covplan.mission.footprint import Footprint, parse_footprint
from covplan.mission.keys import key
from covplan.mission.validate import _V, _join

LAYOUTS = ("ring", "shell")


@dataclass(frozen=True)
class Agent:
    """One camera drone: name, start position (3,) m ENU, unit view direction (3,), its
    footprint and camera (the mission's, merged with the agent's own keys)."""

    name: str = key("the agent's name", required=True, schema={"$ref": "name"})
    position: tuple[float, float, float] = key("[x, y, z] m, ENU, the start", required=True)
    direction: tuple[float, float, float] = key(
        "[x, y, z], the start's view direction (any non-zero length; normalised)",
        yaml_default=[1, 0, 0], schema={"$ref": "vector3", "not": {"items": {"const": 0}}})
    footprint: Footprint = key("this agent's footprint: the mission's, with these keys changed")
    camera: Camera = key("this agent's camera: the mission's, with these keys changed",
                         factory=Camera)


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

    count: int = key("number of agents", required=True, ge=1)
    layout: str = key("ring: stacked horizontal rings round the structure; shell: spread over its "
                      "surface, standoff out along the outward normals", "ring", enum=LAYOUTS)
    standoff: float | None = key("m, distance from the structure, above collision.rho (null: "
                                 "footprint.D)", None, gt=0)
    altitude: tuple[float, float] | None = key(
        "[min, max] m, the z range of the starts, min <= max (null: the structure's z range, "
        "within planner.bounds)", None)
    names: str = key("prefix of the agents' names: <names>1 .. <names>N", "uav")

    def agent_names(self) -> list[str]:
        return [f"{self.names}{k + 1}" for k in range(self.count)]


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


def parse_agents(v: _V, araw: Any, fp: Footprint, camera: Camera, collision: Collision
                 ) -> tuple[AgentLayout | None, list[Agent], list[str]]:
    """The ``agents:`` section: (layout or None, the listed agents, the starting names)."""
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
    return layout, agents, names
