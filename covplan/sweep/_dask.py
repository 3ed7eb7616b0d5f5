"""The one module that imports dask: independent runs as tasks of ``dask.distributed``.

- No address: an embedded ``LocalCluster`` of single-threaded worker processes (one per core
  unless told), started here and closed on the way out. Each worker process gets
  ``NUMBA_NUM_THREADS=1`` (and ``OMP_NUM_THREADS=1``) in its environment before it imports
  anything, so the planner's parallel kernels do not fight the other workers for cores.
- An address (``tcp://host:8786``): a client of an existing scheduler; its workers need
  covplan installed (the task function is imported there by name).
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
import os
import threading
from collections.abc import Callable, Hashable, Iterator, Sequence
from typing import Any

from covplan.errors import CovplanError, DependencyError, InputError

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


# The terminal's Ctrl-C goes to the whole foreground process group, the embedded workers
# too. The client handles it (it cancels the pending runs and fetches the best plans from
# the workers before it closes the cluster), so its workers ignore it; closing the cluster
# ends them. Python source as a dask preload: it runs in each worker process's main thread.
IGNORE_SIGINT = "import signal\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n"


@contextlib.contextmanager
def client(scheduler: str | None, workers: int | None,
           warm: Callable[[], Any] | None = None) -> Iterator[Any]:
    """A dask client: of an embedded LocalCluster (``workers`` processes, default one per
    core) when ``scheduler`` is None, else of the scheduler at that address. ``warm`` runs
    once on every worker before the client is handed out (imports, compiled kernels), so
    no run pays for it."""
    dd = _distributed()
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
            try:
                c = dd.Client(scheduler, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as exc:
                raise InputError(f"--scheduler: cannot reach a dask scheduler at {scheduler} "
                                 f"({exc}); expected e.g. tcp://host:8786 of a running "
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
