"""The timing caveat of an uploaded mission: it follows waypoints at a speed, not the TOPPRA
clock the smoothing checked the fleet's separation on, so the separation is checked again here.

Each vehicle is modelled as the autopilot flies its mission: straight up from its launch point,
then straight legs between the waypoints, both at the mission's speed, the hold times (its wait
above the launch point among them), and a vertical descent at ``land_speed``. Every vehicle
starts at t = 0 (``fly --auto`` arms them together). Where two vehicles come closer than rho
the check reports the pair, the time and the place; ``stagger`` (vehicle k waits k * stagger s
longer above its launch point) is the remedy, and the smallest one that restores rho is
suggested.

Arrays: positions (T, 3) m, world frame; times (T,) s on the fleet's clock.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from covplan.export.items import Leg


def timeline(legs: list[Leg], speed: float, home: np.ndarray, land_speed: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Breakpoints (times (B,), positions (B, 3)) of the modelled flight of one vehicle."""
    t = [0.0]
    p = [np.asarray(home, float)]
    for leg in legs:
        if leg.kind == "rtl":
            break  # the autopilot's own return is not modelled
        q = np.asarray(leg.position, float)
        v = land_speed if leg.kind == "land" else speed
        d = float(np.linalg.norm(q - p[-1]))
        if d > 0:
            t.append(t[-1] + d / v)
            p.append(q)
        if leg.hold > 0:
            t.append(t[-1] + leg.hold)
            p.append(q)
    return np.array(t), np.array(p)


def sample(times: np.ndarray, points: np.ndarray, clock: np.ndarray) -> np.ndarray:
    """Positions (T, 3) at the clock's times (held at both ends)."""
    return np.column_stack([np.interp(clock, times, points[:, k]) for k in range(3)])


@dataclass(frozen=True)
class Closeness:
    """An interval where two vehicles are closer than rho: the pair, the interval (s), the
    closest distance (m), when (s) and where (the midpoint, (3,) m world)."""

    a: str
    b: str
    t_from: float
    t_to: float
    distance: float
    t: float
    where: tuple[float, float, float]


@dataclass(frozen=True)
class Separation:
    """The closest approach of any pair along the modelled flights and every interval below rho."""

    min_distance: float
    pair: tuple[str, str] | None
    t: float
    rho: float
    below: list[Closeness]
    durations: dict[str, float]


def check(plans: dict[str, tuple[list[Leg], float, np.ndarray]], rho: float, land_speed: float,
          dt: float) -> Separation:
    """plans: name -> (legs, speed m/s, home (3,) m)."""
    lines = {n: timeline(legs, sp, home, land_speed) for n, (legs, sp, home) in plans.items()}
    durations = {n: float(tl[0][-1]) for n, tl in lines.items()}
    end = max(durations.values(), default=0.0)
    clock = np.arange(0.0, end + dt, dt)
    pos = {n: sample(tl[0], tl[1], clock) for n, tl in lines.items()}
    names = list(plans)
    best, pair, t_best = math.inf, None, 0.0
    below: list[Closeness] = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            d = np.linalg.norm(pos[a] - pos[b], axis=1)
            k = int(np.argmin(d))
            if d[k] < best:
                best, pair, t_best = float(d[k]), (a, b), float(clock[k])
            low = d < rho
            if not low.any():
                continue
            edges = np.flatnonzero(np.diff(np.concatenate([[0], low.astype(int), [0]])))
            for s, e in zip(edges[::2], edges[1::2], strict=True):
                j = s + int(np.argmin(d[s:e]))
                mid = 0.5 * (pos[a][j] + pos[b][j])
                below.append(Closeness(a, b, float(clock[s]), float(clock[e - 1]), float(d[j]),
                                       float(clock[j]), (float(mid[0]), float(mid[1]),
                                                         float(mid[2]))))
    below.sort(key=lambda c: c.t)
    return Separation(best, pair, t_best, rho, below, durations)


def with_delay(legs: list[Leg], delay: float) -> list[Leg]:
    """The legs with the stagger wait above the launch point set to ``delay`` s."""
    out = [legs[0]]
    rest = legs[1:]
    if rest and rest[0].kind == "waypoint" and rest[0].position == legs[0].position \
            and rest[0].hold > 0:
        rest = rest[1:]  # the current wait
    if delay > 0:
        out.append(dataclasses.replace(legs[0], kind="waypoint", speed=None, hold=delay))
    return out + rest


def suggest_stagger(plans: dict[str, tuple[list[Leg], float, np.ndarray]],
                    departures: dict[str, float], rho: float, land_speed: float, dt: float,
                    start: float, step: float = 0.5, limit: float = 120.0) -> float | None:
    """The smallest stagger above ``start`` (s, in ``step``s up to ``limit``) that keeps every
    pair at least rho apart along the modelled flights, vehicle k waiting its departure (s)
    plus k * stagger; None if there is none."""
    names = list(plans)
    s = start + step
    while s <= limit + 1e-9:
        trial = {n: (with_delay(plans[n][0], departures[n] + k * s), *plans[n][1:])
                 for k, n in enumerate(names)}
        if not check(trial, rho, land_speed, dt).below:
            return round(s, 3)
        s += step
    return None
