"""Mission files: a structure, a fleet and the settings of every stage, validated.

``load_mission(path)`` parses a YAML mission into frozen dataclasses. Every error is one line
that names the file, the key path and what was expected, e.g.
``missions/x.yaml: agents[2].position: expected 3 numbers, got 2``.
Paths inside a mission are relative to the mission file.

One module per section, the dataclass next to its parser (``structure``, ``footprint``,
``collision`` with ``obstacles``, ``camera``, ``agents``, ``planner``, ``events``, ``smooth``,
``fly``, ``export``, ``sweep``, ``geo``); ``mission`` holds the top level; ``validate`` the shared checks.
Callers import from ``covplan.mission`` itself.
"""

from covplan.mission.agents import LAYOUTS, Agent, AgentLayout
from covplan.mission.camera import CAMERA_KEYS, PITCH_TOL_DEG, Camera
from covplan.mission.collision import MIN_START_SEPARATION, Collision, required_separation
from covplan.mission.events import Event
from covplan.mission.export import AUTOPILOTS, Export
from covplan.mission.fly import LOSS_POLICIES, SAFE_ACTIONS, Fly, Vehicle
from covplan.mission.footprint import Footprint
from covplan.mission.mission import Mission, load_mission, parse_mission
from covplan.mission.planner import (
    INITIAL_ASSIGNMENTS,
    MAX_STEPS,
    PARTNER_POLICIES,
    Bounds,
    Exchange,
    Planner,
)
from covplan.mission.smooth import Smooth
from covplan.mission.structure import Crop, ExtractOptions, Structure
from covplan.mission.sweep import Sweep

__all__ = [
    "AUTOPILOTS", "CAMERA_KEYS", "INITIAL_ASSIGNMENTS", "LAYOUTS", "LOSS_POLICIES", "MAX_STEPS",
    "MIN_START_SEPARATION", "PARTNER_POLICIES", "PITCH_TOL_DEG", "SAFE_ACTIONS",
    "Agent", "AgentLayout", "Bounds", "Camera", "Collision", "Crop", "Event", "Exchange", "Export",
    "ExtractOptions", "Fly", "Footprint", "Mission", "Planner", "Smooth", "Structure", "Sweep", "Vehicle",
    "load_mission", "parse_mission", "required_separation",
]
