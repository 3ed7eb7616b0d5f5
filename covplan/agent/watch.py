"""The ground side of ``covplan agent`` teams (``covplan watch``): it only observes and
commands. It hears every agent's pose and registers over Zenoh, merges the registers as
the agents do (so its owner of each landmark is the team's), checks the ownership at every
sample, and ends with a plan folder of what it saw (``covplan report`` reads it). Of agents
that fly it hears their flight messages too, and ends with the flight folder of ``covplan
fly`` beside that plan folder (:mod:`covplan.agent.record`)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from covplan.agent import ledger
from covplan.agent._zenoh import Bus, BusOptions
from covplan.agent.agent import digest, prefix_of
from covplan.agent.ledger import WireError, pack, sender, unpack
from covplan.agent.record import ROW, Heard
from covplan.io.landmarks import Landmarks
from covplan.mission import Mission
from covplan.plan.local import AgentModel, observed_result
from covplan.plan.planner import ExchangeRecord, OwnerChange, PlanResult


@dataclass(frozen=True)
class WatchOptions:
    """sample_period: wall s between samples (a path record and an ownership check each).
    grace: s a departed agent may still hold landmarks (the agents' lease + settle, + 1 s)
    before the sample counts them as held by no one. linger: wall s the team must stay
    certified before ``certified`` is reported."""

    sample_period: float = 0.1
    grace: float = 2.2
    linger: float = 0.5
    prefix: str | None = None
    bus: BusOptions = field(default_factory=BusOptions)


@dataclass
class Member:
    alive: bool = False
    seen: bool = False
    gone_at: float | None = None
    status: dict = field(default_factory=dict)
    reg: np.ndarray | None = None
    pose_at: float = 0.0
    flight: Heard | None = None  # what was heard of its vehicle's flight (agents that fly)


@dataclass(frozen=True)
class Sample:
    """One ownership check: t s (the team's time), landmarks held by a departed agent past
    the grace ("by no one"), landmarks two live agents each claim in their own latest
    registers (hand-overs in flight), present agents."""

    t: float
    wall: float
    dead_held: int
    doubles: int
    present: int


class Observer:
    def __init__(self, mission: Mission, lm: Landmarks, opt: WatchOptions) -> None:
        self.mission, self.lm, self.opt = mission, lm, opt
        model = AgentModel(mission, lm, mission.agents[0].name)
        self.names = model.names
        self.n = len(self.names)
        self.start_P = model.P.copy()
        self.start_U = model.U.copy()
        self.pfx = prefix_of(mission, opt.prefix)
        self.reg = ledger.initial(model.initial_owner)
        self.members = [Member() for _ in self.names]
        self.lock = threading.Lock()
        self.exchanges: list[ExchangeRecord] = []
        self.changes: list[OwnerChange] = []
        self.samples: list[Sample] = []
        self.rows: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.t = 0.0
        self.wall0 = time.monotonic()
        self.bus: Bus | None = None
        self.certified_since: float | None = None
        self.events: list[str] = []

    def start(self) -> None:
        bus = self.bus = Bus(self.opt.bus)
        bus.subscribe(f"{self.pfx}/*/pose", self.on_pose)
        bus.subscribe(f"{self.pfx}/*/set", self.on_set)
        bus.subscribe(f"{self.pfx}/*/exchange", self.on_exchange)
        bus.subscribe(f"{self.pfx}/*/flight", self.on_flight)
        bus.watch_liveliness(f"{self.pfx}/alive/*", self.on_alive)

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()

    def _heard(self, data: bytes) -> tuple[int, dict, list[np.ndarray]] | None:
        """A peer's message decoded, with its sender's index; None for a message that does not
        decode or whose sender is not one of the team's agents."""
        try:
            h, arrays = unpack(data)
        except WireError:
            return None
        k = sender(h, self.n)
        return None if k is None else (k, h, arrays)

    def on_pose(self, key: str, data: bytes) -> None:
        got = self._heard(data)
        if got is None:
            return
        k, h, _ = got
        with self.lock:
            self.members[k].status = h
            self.members[k].pose_at = time.monotonic()

    def on_set(self, key: str, data: bytes) -> None:
        try:
            h, full, idx, vals = ledger.read_set(data, len(self.reg))
        except (WireError, ValueError):
            return
        k = sender(h, self.n)
        if k is None:
            return
        with self.lock:
            mb = self.members[k]
            if full:
                mb.reg = vals.copy()
            elif mb.reg is not None:  # its own registers only grow: a delta is their new values
                ledger.merge_at(mb.reg, idx, vals)
            before = ledger.holder(self.reg[idx])
            ch = ledger.merge_at(self.reg, idx, vals)
            if ch.any():
                after = ledger.holder(self.reg[idx])
                moved = np.flatnonzero(ch & (before != after))
                self.changes += [OwnerChange(self.t, int(idx[q]), self.names[int(before[q])],
                                             self.names[int(after[q])]) for q in moved]

    def on_exchange(self, key: str, data: bytes) -> None:
        got = self._heard(data)
        if got is None:
            return
        k, h, _ = got
        j = h.get("j")
        if not isinstance(j, int) or not 0 <= j < self.n:
            return
        with self.lock:
            self.exchanges.append(ExchangeRecord(float(h.get("t", 0.0)), self.names[k],
                                                 self.names[j], int(h.get("moved", 0))))

    def on_flight(self, key: str, data: bytes) -> None:
        """A flying agent's flight message: its log's rows since the last, phase, status."""
        got = self._heard(data)
        if got is None:
            return
        k, h, arrays = got
        if len(arrays) != 2 or any(a.dtype != np.float64 for a in arrays) or \
                arrays[0].size % ROW:
            return
        with self.lock:
            mb = self.members[k]
            if mb.flight is None:
                mb.flight = Heard()
            mb.flight.add(h, arrays[0].reshape(-1, ROW), arrays[1])

    def flew(self) -> bool:
        """Some agent flies a vehicle (its flight messages were heard)."""
        with self.lock:
            return any(m.flight is not None for m in self.members)

    def flight_runs(self, end_reason: str) -> list:
        """The runs of the vehicles heard (covplan.fly.state.VehicleRun), in mission order."""
        from covplan.agent.record import vehicle_run

        with self.lock:
            return [vehicle_run(self.names[k], m.flight, m.alive, bool(m.status.get("bye")),
                                end_reason)
                    for k, m in enumerate(self.members) if m.flight is not None]

    def on_alive(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        if name not in self.names:
            return
        k = self.names.index(name)
        with self.lock:
            m = self.members[k]
            m.alive = alive
            m.seen = m.seen or alive
            m.gone_at = None if alive else time.monotonic()
            self.events.append(f"{name} {'joined' if alive else 'left'}")

    # -- commands
    def command(self, cmd: str, name: str | None = None) -> None:
        assert self.bus is not None
        self.bus.put(f"{self.pfx}/command", pack({"cmd": cmd, "name": name}))

    def partition(self, groups: list[list[str]], duration: float) -> None:
        """The fault injector: split the team (agents run with fault control) into groups
        that cannot hear each other for ``duration`` s; the ground still hears everyone."""
        unknown = [n for g in groups for n in g if n not in self.names]
        if unknown:
            raise ValueError(f"partition: no agent {', '.join(unknown)}")
        assert self.bus is not None
        self.bus.command_partition(f"{self.pfx}/faults", groups, duration)
        with self.lock:
            self.events.append(f"partition {' | '.join(','.join(g) for g in groups)} for "
                               f"{duration:g} s")

    # -- samples
    def sample(self) -> Sample:
        now = time.monotonic()
        with self.lock:
            P, U = self.start_P.copy(), self.start_U.copy()
            cov = np.full(self.n, np.nan)
            # an agent that ended on the team's certificate still holds its landmarks there
            present = np.array([m.alive or bool(m.status.get("done")) for m in self.members])
            for k, m in enumerate(self.members):
                s = m.status
                if "p" in s:
                    P[k], U[k] = s["p"], s["u"]
                    self.t = max(self.t, float(s.get("t", 0.0)))
                    if present[k]:
                        cov[k] = float(s.get("cov", np.nan))
            if self.rows:
                last = self.rows[-1]
                keep = ~present
                P[keep], U[keep] = last[1][keep], last[2][keep]
            hold = ledger.holder(self.reg)
            dead = [k for k, m in enumerate(self.members) if not present[k] and m.seen and
                    m.gone_at is not None and now - m.gone_at > self.opt.grace]
            dead_held = int(np.isin(hold, dead).sum())
            claims = np.zeros(len(self.reg), dtype=np.int64)
            for k, m in enumerate(self.members):
                if m.alive and m.reg is not None:
                    claims += ledger.holder(m.reg) == k
            doubles = int((claims > 1).sum())
            self.rows.append((self.t, P, U, present, cov))
            smp = Sample(self.t, now - self.wall0, dead_held, doubles, int(present.sum()))
            self.samples.append(smp)
        return smp

    def all_gone(self) -> bool:
        """Every agent seen has left (and one was seen)."""
        with self.lock:
            return any(m.seen for m in self.members) and not any(m.alive for m in self.members)

    def team_certified(self) -> bool:
        """Every live agent certifies itself on the registers the observer holds too."""
        now = time.monotonic()
        with self.lock:
            alive = [m for m in self.members if m.alive]
            d = digest(self.reg)
            if any(m.status.get("done") and m.status.get("digest") == d for m in self.members):
                return True  # an agent saw the team certified on these registers and ended
            ok = bool(alive) and all(m.status.get("cert") and m.status.get("digest") == d and
                                     now - m.pose_at < 1.0 for m in alive)
        if not ok:
            self.certified_since = None
            return False
        if self.certified_since is None:
            self.certified_since = now
        return now - self.certified_since >= self.opt.linger

    def table(self) -> list[dict]:
        """One row per agent for the live display."""
        with self.lock:
            counts = np.bincount(ledger.holder(self.reg), minlength=self.n)
            rows = []
            for k, m in enumerate(self.members):
                s = m.status
                rows.append({"agent": self.names[k],
                             "state": "alive" if m.alive else ("gone" if m.seen else "-"),
                             "p": s.get("p"), "cov": s.get("cov"), "owns": int(counts[k]),
                             "exchanges": s.get("exchanges", 0), "moved": s.get("moved", 0),
                             "cert": bool(s.get("cert")) if m.alive else None,
                             "t": s.get("t")})
            return rows

    def result(self, reason: str) -> PlanResult:
        """The plan result of what was observed (certificate re-checked on the last poses)."""
        with self.lock:
            rows = list(self.rows)
            last = max((k for k, r in enumerate(rows) if r[3].any()), default=len(rows) - 1)
            rows = rows[:last + 1]  # up to the last sample with anyone present
            owner = ledger.holder(self.reg).astype(np.int64)
            ex, ch = list(self.exchanges), list(self.changes)
        t = np.array([r[0] for r in rows])
        t = np.maximum.accumulate(t)
        P = np.stack([r[1] for r in rows])
        U = np.stack([r[2] for r in rows])
        pr = np.stack([r[3] for r in rows])
        cov = np.stack([r[4] for r in rows])
        return observed_result(self.mission, self.lm, self.names, t, P, U, pr, cov, owner, ex,
                               ch, reason)

    def ownership_csv(self) -> str:
        lines = ["t,wall,present,dead_held,doubles"]
        lines += [f"{s.t:.4f},{s.wall:.4f},{s.present},{s.dead_held},{s.doubles}"
                  for s in self.samples]
        return "\n".join(lines) + "\n"
