"""``export:``: the settings of ``covplan export`` (autopilot missions)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from covplan.mission.keys import key
from covplan.mission.validate import _V

AUTOPILOTS = ("px4", "ardupilot")
PX4_ALTITUDES = ("ground", "relative")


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
        fence_margin: m, the autopilot's altitude fence (GF_MAX_VER_DIST / FENCE_ALT_MAX) is
        this far above the planner's box (bounds.max z): both autopilots measure it from
        their home, which PX4 moves by a metre or more for 120 s after takeoff.
        px4_altitude: ground | relative, how ``covplan upload`` writes a PX4 mission's
        heights: ground = AMSL, the vehicle's own ground altitude (GLOBAL_POSITION_INT, read
        before the upload) plus the height; relative = above PX4's home, as the files say.
        px4_heading_height: m, a PX4 mission's takeoff climbs at least this high (within the
        box) and waits there 1.5 s: PX4 flies a mission's headings only once its heading is
        aligned in flight, above 1.5 m; 0 = no such climb.
        px4_alt_acceptance: m, PX4's NAV_MC_ALT_RAD that ``covplan upload`` sets: a waypoint
        is reached within this in height (and acceptance_radius across); None = the
        acceptance_radius, within PX4's 0.05-0.8 m (0.8 is PX4's default, far larger than
        a small mission's height steps; see the README's ``--auto`` section).
    """

    autopilot: str = key("the firmware the missions are written for", "px4", enum=AUTOPILOTS)
    tolerance: float = key("m, the largest deviation of the waypoint path from the smoothed "
                           "trajectory", 0.1, gt=0)
    yaw_tolerance: float = key("deg, the largest deviation of the heading or the camera pitch "
                               "between waypoints", 10.0, gt=0, le=180)
    speed: float | None = key("m/s of the waypoint legs (null: each vehicle's mean speed)", None,
                              gt=0)
    acceptance_radius: float = key("m, a waypoint counts as reached within this distance", 0.3,
                                   gt=0)
    capture: bool = key("a camera capture at the final pose", False)
    stagger: float = key("s, vehicle k (in mission order) starts k * stagger later", 0.0, ge=0)
    fence_margin: float = key("m, the autopilot's altitude fence is this far above the "
                              "planner's box (bounds.max z)", 2.0, ge=0)
    px4_altitude: str = key("how upload writes a PX4 mission's heights: ground (AMSL from the "
                            "vehicle's own ground altitude) or relative (above PX4's home, "
                            "which PX4 moves after takeoff)", "ground", enum=PX4_ALTITUDES)
    px4_heading_height: float = key("m, a PX4 takeoff climbs at least this high (within the "
                                    "box) and waits 1.5 s, so that PX4 aligns its heading in "
                                    "flight and flies the mission's headings; 0: no such climb",
                                    2.0, ge=0)
    px4_alt_acceptance: float | None = key(
        "m, PX4's NAV_MC_ALT_RAD that upload sets: a waypoint counts as reached within this "
        "in height (null: acceptance_radius, within PX4's default 0.8 and its least 0.05)",
        None, ge=0.05, le=200)


def _parse_export(v: _V, raw: Any) -> Export:
    w = "export"
    d = v.mapping(raw, w, ("autopilot", "tolerance", "yaw_tolerance", "speed", "acceptance_radius",
                           "capture", "stagger", "fence_margin", "px4_altitude",
                           "px4_heading_height", "px4_alt_acceptance"))
    return Export(v.choice(d, "autopilot", w, "px4", AUTOPILOTS),
                  v.number(d, "tolerance", w, 0.1, lo=0.0, lo_open=True),
                  v.number(d, "yaw_tolerance", w, 10.0, lo=0.0, lo_open=True, hi=180.0),
                  v.number(d, "speed", w, None, lo=0.0, lo_open=True, optional=True),
                  v.number(d, "acceptance_radius", w, 0.3, lo=0.0, lo_open=True),
                  v.boolean(d, "capture", w, False),
                  v.number(d, "stagger", w, 0.0, lo=0.0),
                  v.number(d, "fence_margin", w, 2.0, lo=0.0),
                  v.choice(d, "px4_altitude", w, "ground", PX4_ALTITUDES),
                  v.number(d, "px4_heading_height", w, 2.0, lo=0.0),
                  v.number(d, "px4_alt_acceptance", w, None, lo=0.05, hi=200.0, optional=True))
