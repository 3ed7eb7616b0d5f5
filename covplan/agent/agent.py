"""One agent of the team as its own process (``covplan agent``): the paper's algorithm run
where the paper runs it. The protocol and its invariant are in the README ("covplan agent
and covplan watch") and in :mod:`covplan.agent.ledger`.

Threads: the main loop integrates the control law, opens exchanges and publishes; Zenoh's
threads deliver poses, registers, membership and offers. One lock guards the model and the
registers; no request is made while it is held (two agents offering to each other at once
each answer the other).
"""

from __future__ import annotations

import dataclasses
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from covplan.agent import ledger
from covplan.agent._zenoh import Bus, BusOptions
from covplan.agent.ledger import WireError, pack, sender, unpack
from covplan.errors import CovplanError, InputError
from covplan.io.landmarks import Landmarks
from covplan.mission import Mission
from covplan.plan.local import AgentModel


@dataclass(frozen=True)
class AgentOptions:
    """Tunables of one agent process.

    time_scale: simulated s per wall s of the integration (1: real time, as flown; tests
    run faster). pose_period, set_period: wall s between publications of the pose and of all
    the registers (on every change of its own, the registers that changed: a delta).
    reply_timeout: s an offer waits for its reply; retries: repeats of an unanswered offer
    (the same exchange id, answered alike).
    settle: s after a peer's token goes before the survivors take its landmarks (the last
    registers in flight arrive meanwhile). start_timeout: s to wait for the mission's agents
    before starting without the missing (their landmarks taken as a departed agent's).
    duration: simulated s after which the agent stops (None: planner.duration).
    exit_certified: stop once the team has been certified for ``linger`` wall s.
    prefix: the Zenoh key prefix of the team (default covplan/<mission name>). ready: with
    a vehicle, whether it is ready to follow the plan (in the air at its start): the team
    integrates only once every member says so (None: no vehicle, ready at once). record: keep
    this agent's planned path (``path``) for its vehicle's references; max_chunk: steps
    integrated at most between two path records. fault_control: take the fault injector's
    partition commands (key <prefix>/faults; tests and benches)."""

    time_scale: float = 1.0
    pose_period: float = 0.05
    set_period: float = 1.0
    reply_timeout: float = 0.5
    retries: int = 2
    settle: float = 0.2
    start_timeout: float = 30.0
    duration: float | None = None
    exit_certified: bool = False
    linger: float = 0.5
    prefix: str | None = None
    bus: BusOptions = field(default_factory=BusOptions)
    ready: Callable[[], bool] | None = None
    fault_control: bool = False
    record: bool = False
    max_chunk: int = 200


def prefix_of(mission: Mission, prefix: str | None) -> str:
    return prefix or f"covplan/{mission.name}"


def digest(reg: np.ndarray) -> int:
    return zlib.crc32(reg.tobytes())


@dataclass
class Peer:
    alive: bool = False
    gone_at: float | None = None  # wall time its token went
    pose_at: float = 0.0
    status: dict = field(default_factory=dict)
    heard_set: bool = False


class Agent:
    """Agent ``name`` of ``mission`` on ``lm``; ``run()`` until stopped."""

    def __init__(self, mission: Mission, lm: Landmarks, name: str, opt: AgentOptions,
                 say: Callable[[str], None] = lambda s: None) -> None:
        self.mission, self.opt, self.say = mission, opt, say
        self.model = AgentModel(mission, lm, name)
        self.lm = lm
        self.names = self.model.names
        self.me = self.model.me
        self.n = len(self.names)
        self.pfx = prefix_of(mission, opt.prefix)
        self.reg = ledger.initial(self.model.initial_owner)
        self.published = self.reg.copy()  # the registers as of the last set message
        self.lock = threading.RLock()
        self.peers = [Peer() for _ in self.names]
        self.peers[self.me].alive = True
        self.xid = 0
        self.served: dict[tuple[int, int], bytes] = {}  # (initiator, xid) -> the reply
        self.acks: dict[int, int] = {}  # initiator -> last exchange id served
        self.doubt: dict[int, tuple[float, np.ndarray]] = {}  # xid -> (since, landmarks)
        self.dirty = True
        self.stop = threading.Event()
        self.stop_reason = ""
        self.done = False  # the team is certified and this agent ends (exit_certified)
        self.exchanges = 0
        self.moved = 0
        self.claimed = 0
        self.duration = mission.planner.duration if opt.duration is None else opt.duration
        self.bus: Bus | None = None
        self.cert = (False, False, 0.0)
        self.cert_valid = False  # self.cert holds for the current landmarks and pose
        self.cert_wall = 0.0
        self.certified_since: float | None = None
        #: set once every mission agent was heard (the vehicle may take off)
        self.heard = threading.Event()
        self.failure: BaseException | None = None  # what ended run() with an error
        #: this agent's planned path as integrated: (t s, position m ENU, unit direction)
        self.path: list[tuple[float, np.ndarray, np.ndarray]] = []
        if opt.record:
            self._record()
        self.bye = False  # it ends on purpose (its peers need not count it silent)
        #: wall time (time.monotonic()) the team began to integrate (every vehicle ready)
        self.started: float | None = None
        #: called once the loop has ended, before the goodbye (the bus still open): an agent
        #: that flies sends its flight's last state there (covplan.agent.flight)
        self.before_bye: Callable[[], None] | None = None

    def _record(self) -> None:
        m = self.model
        self.path.append((m.t, m.P[m.me].copy(), m.U[m.me].copy()))

    # -- keys
    def key(self, who: int | str, what: str) -> str:
        name = who if isinstance(who, str) else self.names[who]
        return f"{self.pfx}/{name}/{what}"

    # -- the registers
    def _sync_mine(self) -> None:
        """Take this agent's landmarks from the registers (lock held)."""
        mine = np.flatnonzero(ledger.holder(self.reg) == self.me)
        if not np.array_equal(mine, self.model.mine):
            self.model.set_mine(mine)
            self.model.st.quiet[self.me] = False
            self.cert_valid = False
            self.dirty = True

    # -- incoming
    def on_pose(self, key: str, data: bytes) -> None:
        try:
            h, _ = unpack(data)
        except WireError:
            return
        k = sender(h, self.n)
        if k is None or k == self.me:
            return
        with self.lock:
            self.model.set_pose(k, np.asarray(h["p"], float), np.asarray(h["u"], float))
            self.peers[k].pose_at = time.monotonic()
            self.peers[k].status = h

    def on_set(self, key: str, data: bytes) -> None:
        try:
            h, full, idx, vals = ledger.read_set(data, len(self.reg))
        except (WireError, ValueError):
            return
        k = sender(h, self.n)
        if k is None or k == self.me:
            return
        with self.lock:
            if full:
                self.peers[k].heard_set = True
            if ledger.merge_at(self.reg, idx, vals).any():
                self._sync_mine()
            if full:  # only a full state says everything the peer wrote for what it acks
                served = int(h.get("acks", {}).get(str(self.me), -1))
                for x in [x for x in self.doubt if x <= served]:
                    del self.doubt[x]

    def on_alive(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        if name not in self.names or name == self.names[self.me]:
            return
        k = self.names.index(name)
        with self.lock:
            p = self.peers[k]
            p.alive = alive
            p.gone_at = None if alive else time.monotonic()
            self.model.set_present(np.array([q.alive for q in self.peers]))
            if not alive:  # its offers will never be answered: what was in doubt is ours
                self.doubt.clear()
        self.say(f"{name} {'joined' if alive else 'left'}")

    def on_command(self, key: str, data: bytes) -> None:
        try:
            h, _ = unpack(data)
        except WireError:
            return
        cmd = h.get("cmd")
        if cmd == "abort" or cmd == "stop" or (cmd == "remove" and
                                               h.get("name") == self.names[self.me]):
            self.stop_reason = f"{cmd} from the ground"
            self.stop.set()

    def on_offer(self, key: str, data: bytes) -> bytes | None:
        """An exchange a peer opened with this agent (Algorithm 1, the partner's side)."""
        try:
            h, (idx, regs, vi) = unpack(data)
            frm, xid = int(h["i"]), int(h["xid"])
        except (WireError, KeyError, ValueError, TypeError):
            return None
        with self.lock:
            if (frm, xid) in self.served:
                return self.served[(frm, xid)]
            idx = idx.astype(np.int64)
            self.model.set_pose(frm, np.asarray(h["p"], float), np.asarray(h["u"], float))
            # an offer of a landmark the initiator no longer holds, as far as we know, is stale
            ok = (ledger.holder(regs) == frm) & (self.reg[idx] <= regs)
            take = np.zeros(len(idx), dtype=bool)
            if ok.any():
                take[ok] = self.model.accept(idx[ok], vi[ok])
            new = ledger.handed(regs[take], self.me)
            if take.any():
                np.maximum.at(self.reg, idx[take], new)
                self._sync_mine()
            self.acks[frm] = max(self.acks.get(frm, -1), xid)
            rep = pack({"i": self.me, "xid": xid}, idx[take].astype(np.int32), new)
            self.served[(frm, xid)] = rep
            if len(self.served) > 256:
                self.served.pop(next(iter(self.served)))
            msg = self._set_message()
        # the registers go out before the reply: whoever hears the initiator's new registers
        # has had the chance to hear ours first
        assert self.bus is not None
        self.bus.put(self.key(self.me, "set"), msg)
        return rep

    # -- outgoing
    def _set_message(self, full: bool = False) -> bytes:
        """The registers that changed since the last message (a delta), or all of them
        (full: every set_period s; a lost delta heals there). Lock held."""
        self.dirty = False
        h = {"i": self.me, "acks": {str(k): v for k, v in self.acks.items()}, "t": self.model.t}
        msg = ledger.set_message(h, self.reg, None if full else self.published)
        np.copyto(self.published, self.reg)
        return msg

    def publish_set(self, full: bool = False) -> None:
        with self.lock:
            msg = self._set_message(full)
        assert self.bus is not None
        self.bus.put(self.key(self.me, "set"), msg)

    def publish_pose(self) -> None:
        with self.lock:
            m = self.model
            v, w = m.speed()
            st, gap_ok, gap = self.cert
            h = {"i": self.me, "t": m.t, "p": m.P[m.me].tolist(), "u": m.U[m.me].tolist(),
                 "cov": m.cov(), "n": int(len(m.mine)), "v": v if np.isfinite(v) else None,
                 "w": w if np.isfinite(w) else None, "still": m.still(), "quiet": m.quiet(),
                 "stationary": st, "gap_ok": gap_ok, "gap": gap, "cert": self._self_certified(),
                 "digest": digest(self.reg), "exchanges": self.exchanges, "moved": self.moved,
                 "claimed": self.claimed, "done": self.done, "bye": self.bye,
                 "ready": self.ready_now()}
        assert self.bus is not None
        self.bus.put(self.key(self.me, "pose"), pack(h))

    def _self_certified(self) -> bool:
        st, gap_ok, _ = self.cert
        return bool(self.model.still() and self.model.quiet() and st and gap_ok
                    and not self.doubt and self.cert_valid)

    def exchange(self) -> None:
        """Open an exchange (Algorithm 1, the initiator's side) with the policy's partner."""
        with self.lock:
            m = self.model
            j, _nobody = m.partner()
            if j is None:
                m.last_ex[m.me] = m.step
                return
            held = {int(x) for d in self.doubt.values() for x in d[1]}
            idx = np.array([x for x in m.mine if int(x) not in held], dtype=np.int64)
            vi = m.vis(m.me, idx) if len(idx) else np.zeros(0)
            self.xid += 1
            xid = self.xid
            req = pack({"i": self.me, "xid": xid, "p": m.P[m.me].tolist(),
                        "u": m.U[m.me].tolist(), "t": m.t}, idx.astype(np.int32),
                       self.reg[idx], vi)
        assert self.bus is not None
        rep = None
        for _ in range(1 + self.opt.retries):
            rep = self.bus.request(self.key(j, "offer"), req, self.opt.reply_timeout)
            if rep is not None or self.stop.is_set():
                break
        with self.lock:
            moved = 0
            if rep is None:
                self.doubt[xid] = (time.monotonic(), idx)
                m.exchanged(j, 0)
                m.st.quiet[m.me, j] = False
            else:
                try:
                    _h, (taken, new) = unpack(rep)
                except (WireError, ValueError):
                    taken, new = np.zeros(0, np.int32), np.zeros(0, np.int64)
                taken = taken.astype(np.int64)
                if len(taken):
                    np.maximum.at(self.reg, taken, new)
                    self._sync_mine()
                moved = len(taken)
                m.exchanged(j, moved)
            self.exchanges += 1
            self.moved += moved
            t = m.t
        self.bus.put(self.key(self.me, "exchange"),
                     pack({"i": self.me, "j": j, "t": t, "moved": moved, "ok": rep is not None}))
        if moved:
            self.publish_set()

    def claim(self) -> None:
        """Take the landmarks of departed agents by the hand-over rule every survivor computes
        alike: each goes to the present agent of largest vis at the last poses heard; a
        landmark nobody has taken a second after (views that differed) goes to the first
        present agent in mission order."""
        now = time.monotonic()
        with self.lock:
            gone = [k for k, p in enumerate(self.peers) if not p.alive and k != self.me]
            hold = ledger.holder(self.reg)
            take = np.zeros(0, dtype=np.int64)
            for k in gone:
                p = self.peers[k]
                if p.gone_at is None or p.status.get("done"):
                    continue  # never here (a joiner not yet started), or left at the end
                since = now - p.gone_at
                if since < self.opt.settle:
                    continue
                idx = np.flatnonzero(hold == k)
                if not len(idx):
                    continue
                who = self.model.claimants(idx)
                mine = idx[who == self.me]
                first = int(np.flatnonzero(self.model.present)[0])
                if since > self.opt.settle + 1.0 and first == self.me:
                    mine = idx
                take = np.concatenate([take, mine])
            if len(take):
                self.reg[take] = ledger.handed(self.reg[take], self.me)
                self.claimed += len(take)
                self._sync_mine()
        if len(take):
            self.say(f"took {len(take)} landmarks of departed agents")
            self.publish_set()

    # -- the loop
    def start(self) -> None:
        bus = self.bus = Bus(dataclasses.replace(
            self.opt.bus, name=self.names[self.me],
            fault_key=f"{self.pfx}/faults" if self.opt.fault_control else None))
        bus.subscribe(f"{self.pfx}/*/pose", self.on_pose)
        bus.subscribe(f"{self.pfx}/*/set", self.on_set)
        bus.subscribe(f"{self.pfx}/command", self.on_command)
        bus.serve(self.key(self.me, "offer"), self.on_offer)
        bus.watch_liveliness(f"{self.pfx}/alive/*", self.on_alive)
        bus.token(f"{self.pfx}/alive/{self.names[self.me]}")

    def wait_team(self) -> None:
        """Wait for the mission's agents (a joiner: for the registers of every member)."""
        t0 = time.monotonic()
        members = range(len(self.mission.agents))
        while not self.stop.is_set():
            self.publish_pose()
            with self.lock:
                if self.model.joiner:
                    alive = [k for k, p in enumerate(self.peers) if p.alive and k != self.me]
                    ready = bool(alive) and all(self.peers[k].heard_set for k in alive)
                else:
                    ready = all(self.peers[k].alive for k in members)
            if ready:
                return
            if time.monotonic() - t0 > self.opt.start_timeout:
                with self.lock:
                    alive = [self.names[k] for k, p in enumerate(self.peers) if p.alive]
                if len(alive) <= 1 and self.n > 1:
                    raise CovplanError(
                        f"agent {self.names[self.me]}: no peer reached in "
                        f"{self.opt.start_timeout:g} s on {', '.join(self.opt.bus.connect) or '-'}"
                        " (down, or refused: check the credentials)")
                with self.lock:  # start without the missing; they count as departed
                    for k in members:
                        if not self.peers[k].alive:
                            self.peers[k].gone_at = time.monotonic() - self.opt.settle
                return
            time.sleep(0.05)

    def ready_now(self) -> bool:
        return self.opt.ready is None or bool(self.opt.ready())

    def wait_ready(self) -> None:
        """Until this agent's vehicle and every present peer's is ready to follow the plan
        (agents without a vehicle are ready at once)."""
        while not self.stop.is_set():
            self.publish_pose()
            with self.lock:
                peers = all(p.status.get("ready", True) for k, p in enumerate(self.peers)
                            if p.alive and k != self.me)
            if peers and self.ready_now():
                return
            time.sleep(0.05)

    def warm(self) -> None:
        """Load the compiled kernels once on a model of its own, before the vehicle takes off:
        the first calls hold the interpreter for seconds (numba loading its cache), and no
        setpoint would go out meanwhile (PX4 leaves offboard after 1 s without one)."""
        w = AgentModel(self.mission, self.lm, self.names[self.me])
        w.advance(1)
        w.certificate()
        w.partner()
        if len(w.mine):
            w.accept(w.mine[:1], w.vis(w.me, w.mine[:1]))
            w.claimants(w.mine[:1])
        w.still()
        w.quiet()
        w.cov()

    def lost_team(self) -> bool:
        """This agent cannot hear its team: every peer it had is gone, at least one of them
        without saying so (died, or silent past the lease: a partition, a radio)."""
        with self.lock:
            others = [p for k, p in enumerate(self.peers) if k != self.me]
            if not others or any(p.alive for p in others):
                return False
            return any(p.gone_at is not None and not (p.status.get("done") or
                                                      p.status.get("bye")) for p in others)

    def run(self) -> str:
        """Run until stopped; returns why it stopped (an error is also left in failure)."""
        try:
            self.start()
            self.wait_team()
            if self.opt.ready is not None:
                self.warm()
            self.heard.set()
            self.wait_ready()
            self.started = time.monotonic()
            self._loop()
        except BaseException as exc:
            self.failure = exc
            raise
        finally:
            self.bye = True
            self.stop.set()  # also when the loop ended by itself (certified, duration): its
            # flight (covplan.agent.flight) takes that as the agent's end on purpose
            if self.bus is not None:
                if self.before_bye is not None:
                    try:
                        self.before_bye()
                    except Exception as exc:  # noqa: BLE001 - the goodbye goes out anyway
                        self.say(f"sending the flight's last state failed: {exc}")
                if not self.failure:
                    for _ in range(2):  # say goodbye: not a silent loss
                        self.publish_pose()
                        time.sleep(self.opt.pose_period)
                self.bus.close()
        return self.stop_reason

    def _loop(self) -> None:
        m, opt = self.model, self.opt
        t0 = time.monotonic()
        step0 = m.step
        next_pose = next_set = 0.0
        end_step = int(round(self.duration / m.dt))
        while not self.stop.is_set():
            now = time.monotonic()
            target = min(end_step, step0 + int(opt.time_scale * (now - t0) / m.dt))
            due = False
            if m.step < target:
                with self.lock:
                    _done, due = m.advance(min(target - m.step, opt.max_chunk))
                    if opt.record:
                        self._record()
            if due:
                self.exchange()
            self.claim()
            with self.lock:
                if not (m.still() and m.quiet()):
                    self.cert_valid = False
                elif not self.cert_valid or now - self.cert_wall > 0.5:
                    # the certificate of the pose now (the agent still creeps within grad_tol)
                    self.cert = m.certificate()
                    self.cert_valid = True
                    self.cert_wall = now
                for x in [x for x, (since, _) in self.doubt.items() if now - since > 10.0]:
                    del self.doubt[x]  # nobody answered or acknowledged in 10 s: ours
            if now >= next_pose:
                self.publish_pose()
                next_pose = now + opt.pose_period
            if now >= next_set:
                self.publish_set(full=True)
                next_set = now + opt.set_period
            elif self.dirty:
                self.publish_set()
            if self.team_certified():
                if self.certified_since is None:
                    self.certified_since = now
                if opt.exit_certified and (now - self.certified_since >= opt.linger or
                                           self.peer_done()):
                    self.stop_reason = f"team certified at t={m.t:.2f} s"
                    self.done = True
                    for _ in range(3):  # peers that hear it end too, and take nothing
                        self.publish_pose()  # (three times: one may be lost)
                        time.sleep(opt.pose_period)
                    break
            else:
                self.certified_since = None
            if m.step >= end_step and not due:
                if m.step == end_step and not getattr(self, "_said_end", False):
                    self._said_end = True
                    self.say(f"duration {self.duration:g} s reached; holding")
                if opt.exit_certified:
                    self.stop_reason = f"duration {self.duration:g} s reached"
                    break
            if m.step >= target:
                time.sleep(0.005)

    def peer_done(self) -> bool:
        with self.lock:
            return any(p.status.get("done") for p in self.peers)

    def team_certified(self) -> bool:
        """Every present agent certifies itself, all on the same registers, freshly heard."""
        with self.lock:
            if not self._self_certified():
                return False
            d = digest(self.reg)
            now = time.monotonic()
            for k, p in enumerate(self.peers):
                if k == self.me or not p.alive:
                    continue
                s = p.status
                if s.get("done") and s.get("digest") == d:
                    continue  # it certified this very state and ended
                if not s.get("cert") or s.get("digest") != d or now - p.pose_at > 1.0:
                    return False
            return True


def check_options(opt: AgentOptions) -> None:
    if opt.time_scale <= 0:
        raise InputError(f"--time-scale: {opt.time_scale:g}; expected > 0")
