"""``smooth:``: the settings of ``covplan smooth``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from covplan.mission.keys import key
from covplan.mission.validate import _V


@dataclass(frozen=True)
class Smooth:
    """Settings of ``covplan smooth``: speed m/s (norm bound), accel m/s^2, yaw_rate rad/s,
    rate Hz (sampling of the references)."""

    speed: float = key("m/s, bound on the norm of the velocity", 0.5, gt=0)
    accel: float = key("m/s^2, bound on the acceleration", 1.0, gt=0)
    yaw_rate: float = key("rad/s, bound on the yaw rate", 1.0, gt=0)
    rate: float = key("Hz, sampling of the references", 200.0, gt=0)


def parse_smooth(v: _V, raw: Any) -> Smooth:
    sm = v.mapping(raw, "smooth", ("speed", "accel", "yaw_rate", "rate"))
    return Smooth(v.number(sm, "speed", "smooth", 0.5, lo=0.0, lo_open=True),
                  v.number(sm, "accel", "smooth", 1.0, lo=0.0, lo_open=True),
                  v.number(sm, "yaw_rate", "smooth", 1.0, lo=0.0, lo_open=True),
                  v.number(sm, "rate", "smooth", 200.0, lo=0.0, lo_open=True))
