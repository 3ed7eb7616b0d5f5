"""The one module that imports dask: independent runs as tasks of ``dask.distributed``.

- No address: an embedded ``LocalCluster`` of single-threaded worker processes (one per core
  unless told), started here and closed on the way out. Each worker process gets
  ``NUMBA_NUM_THREADS=1`` (and ``OMP_NUM_THREADS=1``) in its environment before it imports
  anything, so the planner's parallel kernels do not fight the other workers for cores.
- An address: a client of an existing scheduler; its workers need covplan installed (the
  task function is imported there by name). ``tls://host:8786`` with a :class:`Tls` identity
  (a CA, a certificate and its key, read by :func:`read_security`): mutual TLS through
  ``distributed.Security`` with ``require_encryption``. Plain ``tcp://`` only on loopback
  unless ``insecure`` (:func:`check_scheduler`, before any connection): whoever reaches an
  unauthenticated scheduler runs arbitrary Python on every worker.
- The data every task shares is scattered once to every worker (``broadcast=True``); each
  task then gets the future, not a copy.
- A task returns only what the client needs of every run; the bulky value (a plan: paths
  of megabytes) stays on its worker, which keeps the best of each group (``keep_best``),
  and the client fetches just the overall best ones at the end (``Session.on``; a value
  lost with its worker is computed again where it runs: the runs are deterministic).
- A task that raises is retried (``retries``); a task whose worker dies is rescheduled by the
  scheduler on another worker (up to its ``allowed-failures``). Results stream back as they
  finish (``as_completed``), each released once read.
- Leaving early (an exception in the consumer, Ctrl-C) cancels every pending task.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import socket
import ssl
import threading
from collections.abc import Callable, Hashable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from covplan.errors import CovplanError, DependencyError, InputError
from covplan.io.files import kind_of, yaml_mapping

RETRIES = 2  # re-runs of a task that raised (a lost worker is the scheduler's to reschedule)
CONNECT_TIMEOUT = 20.0  # s, to reach an existing scheduler
WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


class TaskError(CovplanError):
    """A run failed on a worker after its retries (exit 2); the message is the worker's."""


def _distributed() -> Any:
    try:
        import distributed
    except ImportError as exc:  # pragma: no cover - a dependency of covplan
        raise DependencyError(f"dask.distributed is not installed ({exc}); pip install "
                              "'dask[distributed]'") from None
    return distributed


# ------------------------------------------------------------------ who may talk to whom
SECURITY_KEYS = ("ca", "cert", "key")
DEFAULT_PORT = 8786  # dask's, when an address names none


@dataclass(frozen=True)
class Tls:
    """This client's TLS identity on a cluster, as PEM files.

    ca: the certificate(s) of the cluster's certificate authority: the scheduler's
    certificate must be signed by it (and ours is, for the scheduler to accept us);
    cert: this client's certificate; key: its unencrypted private key. source: the
    security file that named them (for messages), None when given directly."""

    ca: Path
    cert: Path
    key: Path
    source: Path | None = None

    def security(self) -> Any:
        """The ``distributed.Security`` of this identity: TLS on every connection, the
        peer's certificate required and checked against ``ca`` (no host name check: a
        cluster's own CA signs only the cluster's machines)."""
        return _distributed().Security(tls_ca_file=str(self.ca), tls_client_cert=str(self.cert),
                                       tls_client_key=str(self.key), require_encryption=True)


def _no_password() -> bytes:
    raise _EncryptedKey


class _EncryptedKey(Exception):
    pass


def check_tls(tls: Tls) -> None:
    """Every file of ``tls`` readable and what it should be (PEM certificates, the key of the
    certificate), or a one-line InputError naming the file, its key and what was expected."""
    where = f"{tls.source}: " if tls.source is not None else ""
    for name in SECURITY_KEYS:
        f: Path = getattr(tls, name)
        if "\n" in str(f):  # distributed takes a value with a newline as PEM text
            raise InputError(f"{where}{name}: {str(f)!r}: expected a file name")
        if f.is_dir():
            raise InputError(f"{where}{name}: {f} is a folder; expected a PEM file")
        try:
            f.read_bytes()
        except FileNotFoundError:
            raise InputError(f"{where}{name}: {f}: no such file") from None
        except OSError as exc:
            raise InputError(f"{where}{name}: {f}: cannot read ({exc.strerror})") from None
    for name in ("ca", "cert"):
        try:
            ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT).load_verify_locations(
                cafile=str(getattr(tls, name)))
        except ssl.SSLError as exc:
            raise InputError(f"{where}{name}: {getattr(tls, name)}: expected a PEM certificate "
                             f"(-----BEGIN CERTIFICATE-----), found none ({exc.reason})") from None
    try:
        ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT).load_cert_chain(str(tls.cert), str(tls.key),
                                                                password=_no_password)
    except _EncryptedKey:
        raise InputError(f"{where}key: {tls.key}: an encrypted key; expected an unencrypted "
                         "one (a worker cannot ask for a passphrase): keep it readable by its "
                         "owner only instead") from None
    except ssl.SSLError as exc:
        what = ("a private key that does not belong to the certificate "
                f"{tls.cert}" if "MISMATCH" in str(exc) else "no PEM private key")
        raise InputError(f"{where}key: {tls.key}: {what}; expected the unencrypted private key "
                         f"of cert ({exc.reason})") from None


def read_security(path: Path) -> Tls:
    """A security file: a YAML mapping of ``ca``, ``cert`` and ``key`` to PEM files (paths
    relative to the file), checked by :func:`check_tls`."""
    path = Path(path)
    doc = yaml_mapping(path, "security file (ca, cert, key)", SECURITY_KEYS)
    extra = sorted(str(k) for k in doc if k not in SECURITY_KEYS)
    if extra:
        raise InputError(f"{path}: {extra[0]}: unknown key; expected only ca, cert and key")
    files = {}
    for name in SECURITY_KEYS:
        v = doc[name]
        if not isinstance(v, str) or not v.strip():
            raise InputError(f"{path}: {name}: expected the path of a PEM file, got {kind_of(v)}")
        files[name] = path.parent / Path(v).expanduser()
    tls = Tls(files["ca"], files["cert"], files["key"], path)
    check_tls(tls)
    return tls


def _loopback(host: str, port: int) -> bool:
    """Whether every address ``host`` resolves to is this machine's loopback."""
    if host.lower() == "localhost":
        return True
    try:
        ips = [ipaddress.ip_address(host.split("%", 1)[0])]
    except ValueError:
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except (OSError, UnicodeError):
            return False
        ips = [ipaddress.ip_address(str(i[4][0]).split("%", 1)[0]) for i in infos]
    for i, ip in enumerate(ips):
        if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
            ips[i] = ip.ipv4_mapped
    return bool(ips) and all(ip.is_loopback for ip in ips)


def check_scheduler(address: str, tls: Tls | None, insecure: bool = False) -> bool:
    """Refuse, before any connection, a scheduler address covplan must not talk to: anything
    but ``tls://`` or ``tcp://``; ``tls://`` without an identity; an identity with a plain
    ``tcp://`` address; plain ``tcp://`` to a host that is not loopback unless ``insecure``.
    One-line InputErrors that say why. True when the address is accepted only because of
    ``insecure``."""
    from distributed.comm import parse_address, parse_host_port

    try:
        scheme, loc = parse_address(address)
        host, port = parse_host_port(loc, DEFAULT_PORT)
    except ValueError:
        host, scheme = "", ""
    if scheme not in ("tcp", "tls") or not host:
        raise InputError(f"--scheduler: {address!r}: expected the address of a dask scheduler, "
                         "tls://host:port (or tcp://host:port on this machine)")
    if scheme == "tls":
        if tls is None:
            raise InputError(f"--scheduler {address}: a tls:// scheduler needs --security FILE "
                             "(the cluster's CA, this client's certificate and key)")
        return False
    if tls is not None:
        raise InputError(f"--security: the scheduler {address} is plain tcp://; expected its "
                         "tls:// address (TLS is required on every connection)")
    if _loopback(host, port):
        return False
    if not insecure:
        raise InputError(
            f"--scheduler {address}: refused: plain tcp:// to {host}, which is not this "
            "machine's loopback: anyone who can reach that port can run arbitrary Python on "
            "every worker (and read every run); use a tls:// scheduler with --security FILE, "
            "or --insecure on a network where you trust everyone")
    return True


def _chain(exc: BaseException) -> str:
    """The messages of an exception and its causes, upper case."""
    seen: set[int] = set()
    e: BaseException | None = exc
    text = ""
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        text += f" {type(e).__name__}: {e}".upper()
        e = e.__cause__ or e.__context__
    return text


def _refusal(text: str, tls: Tls) -> str | None:
    """Which certificate an (upper case) TLS error says was refused, if it says."""
    if "CERTIFICATE_VERIFY_FAILED" in text:
        return f"the scheduler's certificate is not signed by ca {tls.ca}"
    if any(w in text for w in ("UNKNOWN_CA", "BAD_CERTIFICATE", "CERTIFICATE_REQUIRED",
                               "CERTIFICATE_UNKNOWN", "CERTIFICATE UNKNOWN")):
        return f"the scheduler refused our certificate {tls.cert} (not signed by its CA)"
    if "WRONG_VERSION_NUMBER" in text or "RECORD_LAYER_FAILURE" in text:
        return "the other end does not speak TLS"
    return None


PROBE_TIMEOUT = 10.0  # s, of the handshake that tells why a TLS connection failed


def _tls_probe(address: str, tls: Tls) -> str | None:
    """After a failed TLS connection to ``address``: one handshake of our own, nothing sent
    after it, to tell which side refused which certificate (dask's own connection writes
    at once, and a refusal then races with the scheduler closing: the alert may be lost).
    None when it cannot tell (the scheduler took us, or is not there)."""
    from distributed.comm import parse_address, parse_host_port

    host, port = parse_host_port(parse_address(address)[1], DEFAULT_PORT)
    ctx = ssl.create_default_context(ssl.Purpose.SERVER_AUTH, cafile=str(tls.ca))
    ctx.check_hostname = False  # as distributed: the CA is the cluster's own
    ctx.verify_flags &= ~ssl.VERIFY_X509_STRICT
    ctx.load_cert_chain(str(tls.cert), str(tls.key))
    closed = (f"the scheduler closed the connection after the handshake, as it does with a "
              f"certificate not signed by its CA ({tls.cert})")
    try:
        with socket.create_connection((host, port), timeout=PROBE_TIMEOUT) as raw, \
                ctx.wrap_socket(raw) as s:
            try:
                got = s.recv(1)  # a scheduler that takes us sends its greeting first
            except ssl.SSLError as exc:
                return _refusal(_chain(exc), tls) or closed
            except OSError:
                return closed
            return closed if got == b"" else None
    except ssl.SSLError as exc:
        return _refusal(_chain(exc), tls)
    except OSError:
        return None


def _tls_refusal(exc: BaseException, tls: Tls, address: str) -> str | None:
    """What a failed TLS connection says about the certificates, if it does."""
    text = _chain(exc)
    said = _refusal(text, tls)
    if said is None and ("SSL" in text or "TLS" in text):
        said = _tls_probe(address, tls)
    return said


# The terminal's Ctrl-C goes to the whole foreground process group, the embedded workers
# too. The client handles it (it cancels the pending runs and fetches the best plans from
# the workers before it closes the cluster), so its workers ignore it; closing the cluster
# ends them. Python source as a dask preload: it runs in each worker process's main thread.
IGNORE_SIGINT = "import signal\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n"


@contextlib.contextmanager
def client(scheduler: str | None, workers: int | None,
           warm: Callable[[], Any] | None = None, tls: Tls | None = None,
           insecure: bool = False) -> Iterator[Any]:
    """A dask client: of an embedded LocalCluster (``workers`` processes, default one per
    core) when ``scheduler`` is None, else of the scheduler at that address (checked by
    :func:`check_scheduler`; over TLS with ``tls``). ``warm`` runs once on every worker
    before the client is handed out (imports, compiled kernels), so no run pays for it."""
    dd = _distributed()
    if scheduler is not None:
        check_scheduler(scheduler, tls, insecure)
        if tls is not None:
            check_tls(tls)
    elif tls is not None:
        raise InputError("--security: needs --scheduler tls://host:port (the embedded "
                         "cluster runs on this machine only)")
    import dask

    # no dashboard (a CLI run does not look at it); its HTTP server takes any free port, so
    # two sweeps on one machine do not fight over 8787. The embedded scheduler hands each
    # single-threaded worker one run at a time (saturation 1.0; dask's 1.1 queues a second
    # one on a worker while another may fall idle at the end of a sweep). Its workers do not
    # sample their task's stack every 10 ms for dask's profiler (no dashboard shows it): that
    # took the event loop 4-6% of a core, which two workers on two cores take from planning.
    with dask.config.set({"distributed.scheduler.dashboard.enabled": False,
                          "distributed.scheduler.worker-saturation": 1.0,
                          "distributed.worker.profile.enabled": False,
                          "logging.distributed": "error"}), contextlib.ExitStack() as stack:
        if scheduler is None:
            n = workers or os.cpu_count() or 1
            cluster = stack.enter_context(dd.LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                env=WORKER_ENV, silence_logs=50, preload=[IGNORE_SIGINT]))
            c = stack.enter_context(dd.Client(cluster))
        else:
            security = tls.security() if tls is not None else None
            try:
                c = dd.Client(scheduler, timeout=CONNECT_TIMEOUT, security=security)
            except (OSError, TimeoutError) as exc:
                refusal = _tls_refusal(exc, tls, scheduler) if tls is not None else None
                if refusal is not None:
                    raise InputError(f"--scheduler {scheduler}: TLS refused: {refusal}") from None
                raise InputError(f"--scheduler: cannot reach a dask scheduler at {scheduler} "
                                 f"({exc}); expected e.g. tls://host:8786 of a running "
                                 "`dask scheduler`") from None
            stack.enter_context(c)
            if workers is not None:
                c.wait_for_workers(workers, timeout=CONNECT_TIMEOUT)
        if warm is not None:
            c.run(warm)
        yield c


def describe(c: Any) -> str:
    """One line: where the tasks run."""
    info = c.scheduler_info()
    ws = info.get("workers", {})
    threads = sum(w.get("nthreads", 0) for w in ws.values())
    return f"{len(ws)} workers ({threads} threads) at {info.get('address', '?')}"


class Session:
    """The tasks of one sweep on a client: ``shared`` scattered once to every worker, tasks
    named ``<key>-...`` so that two sweeps on one scheduler never share results.

    Whatever a task keeps on its worker (:func:`keep_best`) stays there until the session
    closes, which drops it on every worker (:func:`forget`)."""

    def __init__(self, c: Any, shared: Any, key: str) -> None:
        self.c = c
        self.key = key
        self.shared = c.scatter(shared, broadcast=True, hash=False)

    def map(self, fn: Callable[..., Any], args: Sequence[Any], priorities: Sequence[int]
            ) -> Iterator[tuple[int, Any]]:
        """Run ``fn(args[k], shared, key)`` for every k; yield ``(k, result)`` as each
        finishes. A higher priority starts first (the scheduler hands a free worker the
        highest-priority pending task). Leaving early cancels the pending tasks."""
        dd = _distributed()
        futures = [self.c.submit(fn, a, self.shared, self.key, key=f"{self.key}-{k}",
                                 retries=RETRIES, pure=False, priority=p)
                   for k, (a, p) in enumerate(zip(args, priorities, strict=True))]
        index = {f.key: k for k, f in enumerate(futures)}
        pending = set(futures)
        try:
            for fut in dd.as_completed(futures):
                pending.discard(fut)
                k = index[fut.key]
                if fut.status == "error":
                    exc = fut.exception()
                    raise TaskError(f"run {k} failed on its worker: {type(exc).__name__}: {exc}")
                result = fut.result()
                fut.release()
                yield k, result
        finally:
            if pending:
                self.c.cancel(list(pending), force=True)

    def take(self, wanted: Sequence[tuple[Hashable, Hashable, str]]) -> list[Any]:
        """For each ``(group, ident, worker)``: the value that worker keeps for ``group``
        if it is ``ident``'s (see :func:`keep_best`), else None (that worker is gone, or
        kept another). Read on each worker's event loop, not as a task: no wait for a run
        the worker may still be busy with."""
        alive = set(self.c.scheduler_info()["workers"])
        out: list[Any] = [None] * len(wanted)
        by_worker: dict[str, list[int]] = {}
        for k, (_, _, w) in enumerate(wanted):
            if w in alive:
                by_worker.setdefault(w, []).append(k)
        for w, ks in by_worker.items():
            got = self.c.run(take_if, self.key, [wanted[k][:2] for k in ks], workers=[w],
                             on_error="return").get(w)
            if isinstance(got, list):
                for k, value in zip(ks, got, strict=True):
                    out[k] = value
        return out

    def on(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, str]]) -> list[Any]:
        """``fn(arg, shared, key)`` as a task for each ``(arg, worker)``, preferably on that
        worker (any other when it is gone); the results in order."""
        futures = [self.c.submit(fn, a, self.shared, self.key, key=f"{self.key}-on-{k}",
                                 workers=[w], allow_other_workers=True, retries=RETRIES,
                                 pure=False, priority=1_000_000)
                   for k, (a, w) in enumerate(calls)]
        try:
            return list(self.c.gather(futures))
        finally:
            self.c.cancel(futures, force=True)

    def close(self) -> None:
        with contextlib.suppress(Exception):  # a worker that is gone holds nothing
            self.c.run(forget, self.key, on_error="ignore")
        del self.shared


@contextlib.contextmanager
def session(c: Any, shared: Any, key: str) -> Iterator[Session]:
    s = Session(c, shared, key)
    try:
        yield s
    finally:
        s.close()


# ------------------------------------------------------------------ worker-local state
# A worker process keeps, per (session key, group), the best value its own tasks produced:
# the client then fetches only the overall best of each group (Session.on) instead of
# receiving every value. Module state of the worker process; a lock for multi-threaded
# workers.

_KEPT: dict[tuple[str, Hashable], tuple[Any, Any]] = {}
_LOCK = threading.Lock()


def keep_best(key: str, group: Hashable, ident: Hashable, score: Any, value: Any) -> None:
    """Keep ``value`` (of ``ident``) for ``(key, group)`` on this worker if ``score`` beats
    the score of the one kept."""
    with _LOCK:
        old = _KEPT.get((key, group))
        if old is None or score > old[0]:
            _KEPT[(key, group)] = (score, (ident, value))


def take_if(key: str, wanted: Sequence[tuple[Hashable, Hashable]]) -> list[Any]:
    """For each ``(group, ident)``: the value this worker keeps for ``(key, group)`` if it
    is ``ident``'s (removed), else None."""
    out = []
    with _LOCK:
        for group, ident in wanted:
            kept = _KEPT.get((key, group))
            if kept is None or kept[1][0] != ident:
                out.append(None)
            else:
                del _KEPT[(key, group)]
                out.append(kept[1][1])
    return out


def forget(key: str) -> int:
    """Drop everything kept for session ``key`` on this worker; how many entries."""
    with _LOCK:
        gone = [k for k in _KEPT if k[0] == key]
        for k in gone:
            del _KEPT[k]
    return len(gone)


def worker_name() -> str:
    """The address of the worker running the calling task ("local" outside a worker)."""
    dd = _distributed()
    try:
        return str(dd.get_worker().address)
    except ValueError:
        return "local"
