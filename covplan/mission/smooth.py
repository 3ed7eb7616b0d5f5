"""``smooth:``: the settings of ``covplan smooth``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from covplan.mission.keys import key
from covplan.mission.validate import _V

RATE_RANGE = (10.0, 1000.0)  # Hz: what a vehicle's position controller takes references at
SYNC = ("auto", "always", "never")


@dataclass(frozen=True)
class Smooth:
    """Settings of ``covplan smooth``: speed m/s (norm bound), accel m/s^2, yaw_rate rad/s,
    rate Hz (sampling of the references, within RATE_RANGE), sync auto | always | never (how
    the team is put on one clock: covplan.smooth.smooth.SmoothOptions)."""

    speed: float = key("m/s, bound on the norm of the velocity", 0.5, gt=0)
    accel: float = key("m/s^2, bound on the acceleration", 1.0, gt=0)
    yaw_rate: float = key("rad/s, bound on the yaw rate", 1.0, gt=0)
    rate: float = key("Hz, sampling of the references (what a position controller takes)",
                      200.0, ge=RATE_RANGE[0], le=RATE_RANGE[1])
    sync: str = key("how the team is put on one clock: auto retimes the agents whose paths "
                    "interact with one common time map where retiming each on its own brings "
                    "a pair under rho, always the whole team, never each on its own (departure "
                    "delays)", "auto", enum=SYNC)


def parse_smooth(v: _V, raw: Any) -> Smooth:
    sm = v.mapping(raw, "smooth", ("speed", "accel", "yaw_rate", "rate", "sync"))
    return Smooth(v.number(sm, "speed", "smooth", 0.5, lo=0.0, lo_open=True),
                  v.number(sm, "accel", "smooth", 1.0, lo=0.0, lo_open=True),
                  v.number(sm, "yaw_rate", "smooth", 1.0, lo=0.0, lo_open=True),
                  v.number(sm, "rate", "smooth", 200.0, lo=RATE_RANGE[0], hi=RATE_RANGE[1]),
                  v.choice(sm, "sync", "smooth", "auto", SYNC))
