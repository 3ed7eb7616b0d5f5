"""``smooth:``: the settings of ``covplan smooth``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from covplan.mission.validate import _V

RATE_RANGE = (10.0, 1000.0)  # Hz: what a vehicle's position controller takes references at
SYNC = ("auto", "always", "never")


@dataclass(frozen=True)
class Smooth:
    """Settings of ``covplan smooth``: speed m/s (norm bound), accel m/s^2, yaw_rate rad/s,
    rate Hz (sampling of the references, within RATE_RANGE), sync auto | always | never (how
    the team is put on one clock: covplan.smooth.smooth.SmoothOptions)."""

    speed: float = 0.5
    accel: float = 1.0
    yaw_rate: float = 1.0
    rate: float = 200.0
    sync: str = "auto"


def parse_smooth(v: _V, raw: Any) -> Smooth:
    sm = v.mapping(raw, "smooth", ("speed", "accel", "yaw_rate", "rate", "sync"))
    return Smooth(v.number(sm, "speed", "smooth", 0.5, lo=0.0, lo_open=True),
                  v.number(sm, "accel", "smooth", 1.0, lo=0.0, lo_open=True),
                  v.number(sm, "yaw_rate", "smooth", 1.0, lo=0.0, lo_open=True),
                  v.number(sm, "rate", "smooth", 200.0, lo=RATE_RANGE[0], hi=RATE_RANGE[1]),
                  v.choice(sm, "sync", "smooth", "auto", SYNC))
