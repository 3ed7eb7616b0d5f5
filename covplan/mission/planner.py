"""``planner:``: the settings of ``covplan plan`` and of its exchanges (Algorithm 1)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from covplan.io.files import kind_of
from covplan.mission.keys import key
from covplan.mission.validate import _V

PARTNER_POLICIES = ("border", "round-robin", "random", "nearest")
INITIAL_ASSIGNMENTS = ("best", "nearest", "first")
MAX_STEPS = 1e8  # integration steps (duration / dt) a plan may take: bounded work


@dataclass(frozen=True)
class Exchange:
    """When and with whom agents exchange landmarks (Algorithm 1).

    speed_below: m/s, an agent slower than this may open an exchange.
    min_interval: s, least time between two exchanges opened by the same agent.
    max_interval: s, an agent opens one at the latest after this (Assumption 1).
    partner: who an agent talks to at an exchange. Every policy meets each reachable
        partner within a bounded time (Assumption 1 of the paper: the way the communication
        times are generated is otherwise irrelevant to Theorem 1).
        border (default): round-robin among the partners that would take some of the
        agent's landmarks now (vis better by more than the tolerance: its neighbours across
        a Voronoi border); every ``round_robin_every``-th exchange, and whenever no partner
        would take anything, the reachable partner it has not met for the longest time. A
        pair therefore
        meets at least every round_robin_every x (N - 1) exchanges of the agent, i.e. within
        round_robin_every x (N - 1) x max_interval seconds.
        round-robin: by index over all reachable partners (each every N - 1 exchanges).
        random (seeded) / nearest (nearest first): cycle through all before repeating one.
    range: m, only agents within this distance can talk; None = unlimited.
    min_gain: the tolerance of an exchange, in units of vis (m^2, as f of eq. 15): a
        landmark moves only when the partner's vis exceeds the owner's by more than
        min_gain + min_gain_rel * |owner's vis|. In the mission, ``min_gain: 0.01`` sets the
        absolute part and ``min_gain: "0.1%"`` the relative one (the other is then 0).
        Every move raises Cov by more than the tolerance, so a team can only make finitely
        many moves: the run converges in finite time. The certificate's condition 1 is
        held to the same tolerance.
    min_gain_rel: the relative part (a fraction, 0.001 = 0.1 %).
    round_robin_every: exchanges (a whole number >= 1), border policy only: every this
        many exchanges an agent opens, one goes to the partner it has not met for the
        longest time whatever the borders say (1: always that one). It sets the Assumption-1 bound above.
    """

    speed_below: float = key("m/s, an agent slower than this may open an exchange", 0.05, gt=0)
    min_interval: float = key("s, least time between two exchanges opened by one agent", 1.0,
                              ge=0)
    max_interval: float = key("s, an agent opens one at the latest after this (Assumption 1); "
                              "at least min_interval (default: max(5, min_interval))", 5.0, gt=0)
    partner: str = key("whom an agent talks to: border (neighbours across a Voronoi border, and "
                       "every round_robin_every-th the longest unmet), round-robin, random "
                       "(seeded), nearest", "border", enum=PARTNER_POLICIES)
    range: float | None = key("m, only agents within this distance can talk (null: unlimited)",
                              None, gt=0)
    min_gain: float = key(
        "the tolerance of an exchange: a number >= 0 in units of vis (m^2, absolute) or a "
        "percentage \"P%\" with 0 <= P < 100 of the owner's vis (relative)", 0.01,
        schema={"anyOf": [{"type": "number", "minimum": 0},
                          {"type": "string", "pattern": r"^\s*\+?(\d{1,2}(\.\d*)?|\.\d+)\s*%\s*$"}]})
    min_gain_rel: float = key("the relative part of min_gain (a fraction)", 0.0, yaml=False)
    round_robin_every: int = key("exchanges, border policy only: every this many an agent "
                                 "opens, one goes to the partner unmet the longest", 4, ge=1,
                                 le=10_000)


@dataclass(frozen=True)
class Bounds:
    """Keep-in box for agent positions, m, ENU."""

    min: tuple[float, float, float] = key("[x, y, z] m, ENU, the box's low corner",
                                          required=True)
    max: tuple[float, float, float] = key("[x, y, z] m, ENU, the box's high corner, above min "
                                          "on every axis", required=True)


@dataclass(frozen=True)
class Planner:
    """Settings of ``covplan plan``.

    duration: s, simulated time limit. dt: s, integration step.
    max_speed: m/s, saturation of the linear velocity (7).
    max_turn_rate: rad/s, saturation of the angular velocity (8).
    gain_v: 1/s, k_v of (7) applied to the gradient divided by the landmark count.
    gain_w: 1/(m s), k_w of (8), same normalisation.
    turn_below: rad/s, an agent turning slower than this counts as still.
    grad_tol: per-landmark gradient norm (m for p, m^2 for u) under which an agent counts
        as at a local maximum in the Voronoi certificate.
    seed: seed of every random choice (random partner policy).
    initial_assignment: best | nearest | first.
    bounds: optional keep-in box.
    line_of_sight: ownership is visibility-aware: a landmark is only handed to an agent
        that can see it (faces it, ray unobstructed by the structure); see the planner.
    """

    duration: float = key("s, simulated time limit", 100.0, gt=0)
    dt: float = key("s, integration step, at most duration (and duration / dt <= 1e8 steps)",
                    0.01, gt=0)
    max_speed: float = key("m/s, saturation of the linear velocity (7)", 0.5, gt=0)
    max_turn_rate: float = key("rad/s, saturation of the angular velocity (8)", 1.0, gt=0)
    gain_v: float = key("1/s, k_v of (7), on the gradient divided by the landmark count", 1.0,
                        gt=0)
    gain_w: float = key("1/(m s), k_w of (8), same normalisation", 1.0, gt=0)
    turn_below: float = key("rad/s, an agent turning slower than this counts as still", 0.05,
                            gt=0)
    grad_tol: float = key("per-landmark gradient norm under which an agent counts as at a local "
                          "maximum (the Voronoi certificate)", 0.01, gt=0)
    seed: int = key("seed of every random choice (the random partner policy)", 0, ge=0,
                    le=2**32 - 1)
    initial_assignment: str = key("how landmarks are first shared: best, nearest or first",
                                  "best", enum=INITIAL_ASSIGNMENTS)
    bounds: Bounds | None = key("keep-in box for agent positions, m, ENU (null: none)", None)
    exchange: Exchange = key("when and with whom agents exchange landmarks (Algorithm 1)",
                             factory=Exchange)
    line_of_sight: bool = key("a landmark is only handed to an agent that can see it (faces it, "
                              "ray unobstructed by the structure)", False)


def _parse_planner(v: _V, raw: Any) -> Planner:
    w = "planner"
    d = v.mapping(raw, w, ("duration", "dt", "max_speed", "max_turn_rate", "gain_v", "gain_w",
                           "turn_below", "grad_tol", "seed", "initial_assignment", "bounds",
                           "exchange", "line_of_sight"))
    ed = v.mapping(d.get("exchange"), "planner.exchange",
                   ("speed_below", "min_interval", "max_interval", "partner", "range",
                    "min_gain", "round_robin_every"))
    we = "planner.exchange"
    min_iv = v.number(ed, "min_interval", we, 1.0, lo=0.0)
    max_iv = v.number(ed, "max_interval", we, max(5.0, min_iv), lo=0.0, lo_open=True)
    if max_iv < min_iv:
        raise v.fail(f"{we}.max_interval",
                     f"expected max_interval >= min_interval ({min_iv:g}), got {max_iv:g}")
    exchange = Exchange(
        v.number(ed, "speed_below", we, 0.05, lo=0.0, lo_open=True), min_iv, max_iv,
        v.choice(ed, "partner", we, Exchange.partner, PARTNER_POLICIES),
        v.number(ed, "range", we, None, lo=0.0, lo_open=True, optional=True),
        *_parse_min_gain(v, ed.get("min_gain", Exchange.min_gain), f"{we}.min_gain"),
        v.number(ed, "round_robin_every", we, Exchange.round_robin_every, lo=1, hi=10_000,
                 integer=True))
    bounds = None
    if d.get("bounds") is not None:
        bd = v.mapping(d["bounds"], "planner.bounds", ("min", "max"), required=("min", "max"))
        lo = v.vector(bd["min"], "planner.bounds.min")
        hi = v.vector(bd["max"], "planner.bounds.max")
        if not all(a < b for a, b in zip(lo, hi, strict=True)):
            raise v.fail("planner.bounds", f"expected min < max on every axis, got {list(lo)} and "
                         f"{list(hi)}")
        bounds = Bounds(lo, hi)  # type: ignore[arg-type]
    duration = v.number(d, "duration", w, 100.0, lo=0.0, lo_open=True)
    dt = v.number(d, "dt", w, 0.01, lo=0.0, lo_open=True)
    if dt > duration:
        raise v.fail("planner.dt", f"expected dt <= duration ({duration:g}), got {dt:g}")
    steps = duration / dt
    if steps > MAX_STEPS:
        raise v.fail("planner.dt", f"duration {duration:g} s / dt {dt:g} s means {steps:.3g} integration "
                     f"steps; expected at most {MAX_STEPS:.0e} (raise dt or shorten duration)")
    return Planner(
        duration, dt,
        v.number(d, "max_speed", w, 0.5, lo=0.0, lo_open=True),
        v.number(d, "max_turn_rate", w, 1.0, lo=0.0, lo_open=True),
        v.number(d, "gain_v", w, 1.0, lo=0.0, lo_open=True),
        v.number(d, "gain_w", w, 1.0, lo=0.0, lo_open=True),
        v.number(d, "turn_below", w, 0.05, lo=0.0, lo_open=True),
        v.number(d, "grad_tol", w, 0.01, lo=0.0, lo_open=True),
        v.number(d, "seed", w, 0, lo=0, hi=2**32 - 1, integer=True),
        v.choice(d, "initial_assignment", w, "best", INITIAL_ASSIGNMENTS),
        bounds, exchange, v.boolean(d, "line_of_sight", w, False))


def _parse_min_gain(v: _V, raw: Any, where: str) -> tuple[float, float]:
    """(absolute, relative) tolerance from a number (absolute) or a string "P%" (relative)."""
    if isinstance(raw, str) and raw.strip().endswith("%"):
        try:
            pct = float(raw.strip()[:-1])
        except ValueError:
            pct = math.nan
        if not math.isfinite(pct) or not 0 <= pct < 100:
            raise v.fail(where, f"expected a percentage between 0% and 100%, got {raw!r}")
        return 0.0, pct / 100.0
    if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw) \
            or raw < 0:
        raise v.fail(where, f"expected a number >= 0 (absolute, units of vis) or a percentage "
                     f"such as \"0.1%\" (relative), got {kind_of(raw)}")
    return float(raw), 0.0
