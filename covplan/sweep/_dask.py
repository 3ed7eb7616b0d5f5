"""The one module that imports dask: independent runs as tasks of ``dask.distributed``.

- No address: an embedded ``LocalCluster`` of single-threaded worker processes (one per core
  unless told), started here and closed on the way out. Each worker process gets
  ``NUMBA_NUM_THREADS=1`` (and ``OMP_NUM_THREADS=1``) in its environment before it imports
  anything, so the planner's parallel kernels do not fight the other workers for cores.
- An address (``tcp://host:8786``): a client of an existing scheduler; its workers need
  covplan installed (the task function is imported there by name).
- The data every task shares is scattered once to every worker (``broadcast=True``); each
  task then gets the future, not a copy.
- A task that raises is retried (``retries``); a task whose worker dies is rescheduled by the
  scheduler on another worker (up to its ``allowed-failures``). Results stream back as they
  finish (``as_completed``), each released once read.
- Leaving early (an exception in the consumer, Ctrl-C) cancels every pending task.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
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


@contextlib.contextmanager
def client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """A dask client: of an embedded LocalCluster (``workers`` processes, default one per
    core) when ``scheduler`` is None, else of the scheduler at that address."""
    dd = _distributed()
    import dask

    # no dashboard (a CLI run does not look at it); its HTTP server takes any free port, so
    # two sweeps on one machine do not fight over 8787
    with dask.config.set({"distributed.scheduler.dashboard.enabled": False,
                          "logging.distributed": "error"}):
        if scheduler is None:
            n = workers or os.cpu_count() or 1
            with contextlib.ExitStack() as stack:
                cluster = stack.enter_context(dd.LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                    env=WORKER_ENV, silence_logs=50))
                c = stack.enter_context(dd.Client(cluster))
                yield c
        else:
            try:
                c = dd.Client(scheduler, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as exc:
                raise InputError(f"--scheduler: cannot reach a dask scheduler at {scheduler} "
                                 f"({exc}); expected e.g. tcp://host:8786 of a running "
                                 "`dask scheduler`") from None
            with c:
                if workers is not None:
                    c.wait_for_workers(workers, timeout=CONNECT_TIMEOUT)
                yield c


def describe(c: Any) -> str:
    """One line: where the tasks run."""
    info = c.scheduler_info()
    ws = info.get("workers", {})
    threads = sum(w.get("nthreads", 0) for w in ws.values())
    return f"{len(ws)} workers ({threads} threads) at {info.get('address', '?')}"


def run_tasks(c: Any, fn: Callable[..., Any], args: Sequence[Any], shared: Any, key: str
              ) -> Iterator[tuple[int, Any]]:
    """Run ``fn(args[k], shared)`` for every k on the cluster; yield ``(k, result)`` as each
    finishes. ``shared`` is scattered once to every worker. ``key`` names the tasks
    (``<key>-<k>``) so that two sweeps on one scheduler never share results."""
    dd = _distributed()
    shared_f = c.scatter(shared, broadcast=True, hash=False)
    futures = [c.submit(fn, a, shared_f, key=f"{key}-{k}", retries=RETRIES, pure=False)
               for k, a in enumerate(args)]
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
            c.cancel(list(pending), force=True)
        del shared_f


def worker_name() -> str:
    """The address of the worker running the calling task ("local" outside a worker)."""
    dd = _distributed()
    try:
        return str(dd.get_worker().address)
    except ValueError:
        return "local"
