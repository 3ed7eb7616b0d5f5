"""Eclipse Zenoh behind one small module: covplan's agents and observer talk through a
:class:`Bus` (put / subscribe, request / reply, liveliness tokens) and nothing else of the
library. Peer mode with explicit endpoints (no broker, no multicast scouting), optional
user/password authentication, and a fault injector (loss, delay) on everything this process
sends and every reply it receives, for tests and benches."""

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
    after which a silent peer (and its liveliness token) is dropped. faults: the injector."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    user: str | None = None
    password: str | None = None
    dictionary: Path | None = None
    lease: float = 3.0
    faults: Faults = field(default_factory=Faults)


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

    # -- the fault injector
    def _lost(self) -> bool:
        if self.opt.faults.loss <= 0:
            return False
        with self._lock:
            return self._rng.random() < self.opt.faults.loss

    def _count(self, n: int) -> None:
        with self._lock:
            self.sent_messages += 1
            self.sent_bytes += n

    # -- publish / subscribe
    def put(self, key: str, payload: bytes) -> None:
        self._count(len(payload))
        if self._lost():
            return
        if self.opt.faults.delay > 0:
            threading.Timer(self.opt.faults.delay, self._put_now, (key, payload)).start()
        else:
            self._put_now(key, payload)

    def _put_now(self, key: str, payload: bytes) -> None:
        with contextlib.suppress(Exception):  # a put after close (a delayed one): dropped
            self.session.put(key, payload)

    def subscribe(self, key: str, handler: Callable[[str, bytes], None]) -> None:
        def cb(s) -> None:  # type: ignore[no-untyped-def]
            handler(str(s.key_expr), s.payload.to_bytes())

        self._keep.append(self.session.declare_subscriber(key, cb))

    # -- request / reply
    def serve(self, key: str, handler: Callable[[str, bytes], bytes | None]) -> None:
        """A queryable on key: handler(key, request) -> reply (None: no reply)."""
        def cb(q) -> None:  # type: ignore[no-untyped-def]
            req = q.payload.to_bytes() if q.payload is not None else b""
            rep = handler(str(q.key_expr), req)
            if rep is not None:
                self._count(len(rep))
                if not self._lost():
                    q.reply(q.key_expr, rep)

        self._keep.append(self.session.declare_queryable(key, cb))

    def request(self, key: str, payload: bytes, timeout: float) -> bytes | None:
        """One request to the queryable on key; its reply, or None if none came in time
        (lost either way, or nobody serves key)."""
        self._count(len(payload))
        if self._lost():
            time.sleep(timeout)
            return None
        if self.opt.faults.delay > 0:
            time.sleep(self.opt.faults.delay)
        import zenoh

        try:
            replies = self.session.get(key, payload=payload, timeout=timeout,
                                       target=zenoh.QueryTarget.ALL)
            for r in replies:
                if r.ok is not None:
                    if self._lost():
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

            handler(str(s.key_expr), s.kind == zenoh.SampleKind.PUT)

        self._keep.append(self.session.liveliness().declare_subscriber(key, cb, history=True))

    def close(self) -> None:
        for k in self._keep:
            with contextlib.suppress(Exception):  # closing anyway
                k.undeclare()
        self._keep.clear()
        with contextlib.suppress(Exception):
            self.session.close()
