"""``footprint:``: the camera footprint of eq. (15), the mission's and an agent's own."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from covplan.mission.keys import key
from covplan.mission.validate import _V, _join


@dataclass(frozen=True)
class Footprint:
    """Camera footprint of eq. (15): f <= 0, closer to 0 is better.

    D: m, optimal viewing distance (> 0). alpha, beta: shape, alpha > beta >= 0.
    gamma: weight of the normal-alignment term (>= 0).
    """

    D: float = key("m, optimal viewing distance", 2.5, gt=0)
    alpha: float = key("shape of the footprint (15); alpha > beta", 0.515, gt=0)
    beta: float = key("shape of the footprint (15); below alpha", 0.485, ge=0)
    gamma: float = key("weight of the normal-alignment term", 1.0, ge=0)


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
