"""Eclipse Zenoh behind one small module: covplan's agents and observer talk through a
:class:`Bus` (put / subscribe, request / reply, liveliness tokens) and nothing else of the
library. Peer mode with explicit endpoints (no broker, no multicast scouting), optional
user/password authentication, and a fault injector (loss, delay) on everything this process
sends and every reply it receives, and partitions (on command, :meth:`Bus.partition`), for
tests and benches."""

from __future__ import annotations

import contextlib
import json
import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from covplan.errors import InputError


@dataclass(frozen=True)
class Faults:
    """A fault injector on this process's side of the transport: ``loss`` the probability
    (0..1) that a message it sends (a put, a request) or a reply it receives is dropped;
    ``delay`` s added before each is sent (on a timer: order between messages may change);
    ``seed`` of the draws."""

    loss: float = 0.0
    delay: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class BusOptions:
    """Where and how a process joins the team's Zenoh network.

    listen: endpoints this process listens on (e.g. ``tcp/127.0.0.1:7447``); connect:
    endpoints of peers it connects to (retried until they are up). user/password: Zenoh's
    user/password authentication, checked against ``dictionary`` (a file of ``user:password``
    lines; every member must hold the same one); None: open. lease: s, the transport lease,
    after which a silent peer (and its liveliness token) is dropped. faults: the injector.
    name: this process's name in the team (sent with every message, so that a partition can
    cut it off; None: the ground, never cut off). fault_key: the key on which this process
    takes partition commands (None: it takes none)."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    user: str | None = None
    password: str | None = None
    dictionary: Path | None = None
    lease: float = 3.0
    faults: Faults = field(default_factory=Faults)
    name: str | None = None
    fault_key: str | None = None


def _config(opt: BusOptions):  # type: ignore[no-untyped-def]
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("listen/endpoints", json.dumps(list(opt.listen)))
    # a process's own endpoint in the team's list is not a peer
    c.insert_json5("connect/endpoints", json.dumps([e for e in opt.connect
                                                    if e not in opt.listen]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/link/tx/lease", str(int(opt.lease * 1000)))
    c.insert_json5("transport/link/tx/keep_alive", "4")
    if opt.user is not None:
        if opt.dictionary is None or not Path(opt.dictionary).is_file():
            raise InputError(f"{opt.dictionary}: no such credentials dictionary; expected a file "
                             "of user:password lines")
        c.insert_json5("transport/auth/usrpwd", json.dumps(
            {"user": opt.user, "password": opt.password or "",
             "dictionary_file": str(opt.dictionary)}))
    return c


class Bus:
    """A Zenoh session. Callbacks run on Zenoh's threads: keep them short."""

    def __init__(self, opt: BusOptions) -> None:
        import zenoh

        self.opt = opt
        self._rng = random.Random(opt.faults.seed)
        self._lock = threading.Lock()
        try:
            self.session = zenoh.open(_config(opt))
        except zenoh.ZError as exc:
            raise InputError(f"zenoh: cannot open a session on {', '.join(opt.listen) or '-'}: "
                             f"{exc}") from None
        self._keep: list = []
        #: messages and bytes this process sent (puts, requests, replies)
        self.sent_messages = 0
        self.sent_bytes = 0
        #: the same by kind: the key's last segment (pose, set, ...), request, reply
        self.sent_by_kind: dict[str, list[int]] = {}
        self._me = (opt.name or "").encode() or None
        # the partition: names cut off until the monotonic time; liveliness as really heard
        self._cut: frozenset[str] = frozenset()
        self._cut_until = 0.0
        self._tokens: dict[str, bool] = {}
        self._alive_handlers: list[Callable[[str, bool], None]] = []
        if opt.fault_key:
            self._keep.append(self.session.declare_subscriber(opt.fault_key, self._on_fault))

    # -- the fault injector
    def _lost(self) -> bool:
        if self.opt.faults.loss <= 0:
            return False
        with self._lock:
            return self._rng.random() < self.opt.faults.loss

    def _count(self, n: int, kind: str) -> None:
        with self._lock:
            self.sent_messages += 1
            self.sent_bytes += n
            c = self.sent_by_kind.setdefault(kind, [0, 0])
            c[0] += 1
            c[1] += n

    # -- publish / subscribe
    def put(self, key: str, payload: bytes) -> None:
        self._count(len(payload), key.rsplit("/", 1)[-1])
        if self._lost():
            return
        if self.opt.faults.delay > 0:
            threading.Timer(self.opt.faults.delay, self._put_now, (key, payload)).start()
        else:
            self._put_now(key, payload)

    def _put_now(self, key: str, payload: bytes) -> None:
        with contextlib.suppress(Exception):  # a put after close (a delayed one): dropped
            self.session.put(key, payload, attachment=self._me)

    # -- the partition
    def cut_off(self, name: str | None) -> bool:
        """A message from (or a reply of) ``name`` is dropped now: a partition between us."""
        return name is not None and name in self._cut and time.monotonic() < self._cut_until

    @staticmethod
    def _origin(att) -> str | None:  # type: ignore[no-untyped-def]
        return None if att is None else att.to_bytes().decode(errors="replace")

    def partition(self, groups: list[list[str]], duration: float) -> None:
        """Cut this process off from every name outside its own group for ``duration`` s: all
        that comes from them is dropped, and their liveliness tokens go after the lease (as
        a real partition's would), and come back at the end if still there. A process in no
        group (the ground) is not cut off."""
        mine = next((set(g) for g in groups if self.opt.name in g), None)
        if mine is None:
            return
        with self._lock:
            self._cut = frozenset(n for g in groups for n in g if n not in mine)
            self._cut_until = time.monotonic() + duration
            cut = self._cut
        if duration > self.opt.lease:
            threading.Timer(self.opt.lease, self._tell, (cut, False)).start()
        threading.Timer(duration, self._tell, (cut, None)).start()

    def _tell(self, names: frozenset[str], alive: bool | None) -> None:
        """The tokens of names to the liveliness handlers: gone (alive False), or as they
        really are now (None: at the partition's end)."""
        with self._lock:
            keys = [(k, on if alive is None else alive) for k, on in self._tokens.items()
                    if k.rsplit("/", 1)[-1] in names and (on or alive is None)]
            handlers = list(self._alive_handlers)
        for k, on in keys:
            for h in handlers:
                with contextlib.suppress(Exception):  # a handler after close
                    h(k, on)

    def _on_fault(self, s) -> None:  # type: ignore[no-untyped-def]
        try:
            cmd = json.loads(s.payload.to_bytes())
            groups = [[str(n) for n in g] for g in cmd["groups"]]
            duration = float(cmd["duration"])
        except (ValueError, KeyError, TypeError):
            return
        self.partition(groups, duration)

    def command_partition(self, key: str, groups: list[list[str]], duration: float) -> None:
        """Tell every process taking fault commands on ``key`` to start this partition."""
        self.session.put(key, json.dumps({"groups": groups, "duration": duration}))

    def subscribe(self, key: str, handler: Callable[[str, bytes], None]) -> None:
        def cb(s) -> None:  # type: ignore[no-untyped-def]
            if self.cut_off(self._origin(s.attachment)):
                return
            handler(str(s.key_expr), s.payload.to_bytes())

        self._keep.append(self.session.declare_subscriber(key, cb))

    # -- request / reply
    def serve(self, key: str, handler: Callable[[str, bytes], bytes | None]) -> None:
        """A queryable on key: handler(key, request) -> reply (None: no reply)."""
        def cb(q) -> None:  # type: ignore[no-untyped-def]
            if self.cut_off(self._origin(q.attachment)):
                return  # never heard: the request times out
            req = q.payload.to_bytes() if q.payload is not None else b""
            rep = handler(str(q.key_expr), req)
            if rep is not None:
                self._count(len(rep), "reply")
                if not self._lost():
                    q.reply(q.key_expr, rep, attachment=self._me)

        self._keep.append(self.session.declare_queryable(key, cb))

    def request(self, key: str, payload: bytes, timeout: float) -> bytes | None:
        """One request to the queryable on key; its reply, or None if none came in time
        (lost either way, or nobody serves key)."""
        self._count(len(payload), "request")
        if self._lost():
            time.sleep(timeout)
            return None
        if self.opt.faults.delay > 0:
            time.sleep(self.opt.faults.delay)
        import zenoh

        try:
            replies = self.session.get(key, payload=payload, timeout=timeout,
                                       target=zenoh.QueryTarget.ALL, attachment=self._me)
            for r in replies:
                if r.ok is not None:
                    if self._lost() or self.cut_off(self._origin(r.ok.attachment)):
                        continue
                    return r.ok.payload.to_bytes()
        except zenoh.ZError:
            return None
        return None

    # -- membership
    def token(self, key: str) -> None:
        """Declare a liveliness token (it goes when this process's session goes)."""
        self._keep.append(self.session.liveliness().declare_token(key))

    def watch_liveliness(self, key: str, handler: Callable[[str, bool], None]) -> None:
        """handler(key, alive) for every token matching key, the present ones first."""
        def cb(s) -> None:  # type: ignore[no-untyped-def]
            import zenoh

            k, alive = str(s.key_expr), s.kind == zenoh.SampleKind.PUT
            with self._lock:
                self._tokens[k] = alive
            if self.cut_off(k.rsplit("/", 1)[-1]):
                return  # told as it is then at the partition's end
            handler(k, alive)

        with self._lock:
            self._alive_handlers.append(handler)
        self._keep.append(self.session.liveliness().declare_subscriber(key, cb, history=True))

    def close(self) -> None:
        for k in self._keep:
            with contextlib.suppress(Exception):  # closing anyway
                k.undeclare()
        self._keep.clear()
        with contextlib.suppress(Exception):
            self.session.close()
