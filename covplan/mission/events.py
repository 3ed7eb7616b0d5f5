"""``events:``: team changes in time (an agent leaves, a new one joins)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from covplan.io.files import kind_of
from covplan.mission.agents import Agent, _parse_agent
from covplan.mission.camera import Camera
from covplan.mission.footprint import Footprint
from covplan.mission.keys import key
from covplan.mission.planner import Planner
from covplan.mission.validate import _V


@dataclass(frozen=True)
class Event:
    """A team change at time t (s): ``leave`` names an agent, or ``join`` brings a new one."""

    t: float = key("s, when the team changes; events in time order", required=True, ge=0)
    leave: str | None = key("the name of an agent present then, which leaves", None,
                            nullable=False, schema={"type": "string", "minLength": 1})
    join: Agent | None = key("a new agent, which joins", None, nullable=False)

    SCHEMA: ClassVar[dict[str, Any]] = {"oneOf": [{"required": ["leave"]}, {"required": ["join"]}]}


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
