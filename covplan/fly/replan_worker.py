"""The re-planning worker: covplan.fly.replan in a process of its own, for the flight's
reconfigurations (covplan.fly.reconfigure). :class:`ReplanContext` is what it re-plans
with; :class:`Replanner` spawns the process and serves one call at a time."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import threading
from dataclasses import dataclass

import numpy as np

from covplan.errors import CovplanError
from covplan.fly.options import FlightError

REPLAN_NICE = 10  # the re-planning process's niceness (lower priority than the flight)


@dataclass(frozen=True)
class ReplanContext:
    """What re-planning in flight needs: the mission, its landmarks (covplan.io.landmarks
    Landmarks), the landmark indices each agent holds when the flight starts (the plan's final
    assignment: the tessellation the team flies to) and covplan.fly.replan.ReplanOptions."""

    mission: object
    landmarks: object
    owners: dict[str, np.ndarray]
    options: object


class Replanner:
    """covplan.fly.replan run in one worker PROCESS (spawned and warmed up when the flight
    starts, calls served one at a time): the planner's compiled kernels hold the interpreter
    lock for whole integration chunks, which in a thread would starve the setpoint streams."""

    def __init__(self, ctx: ReplanContext) -> None:
        import multiprocessing

        mp = multiprocessing.get_context("spawn")
        self.conn, child = mp.Pipe()
        self.proc = mp.Process(target=_worker_main, name="covplan-replan", daemon=True,
                               args=(child, ctx.mission, ctx.landmarks, ctx.options))
        self.proc.start()
        child.close()
        self.lock = threading.Lock()

    def call(self, fn: str, *args: object, **kwargs: object) -> object:
        """The worker's answer to fn(*args, **kwargs); FlightError (one line) when it failed,
        or when the worker is gone (its pipe broken, reset or closed)."""
        with self.lock:
            try:
                self.conn.send((fn, args, kwargs))
                ok, value = self.conn.recv()
            except (EOFError, OSError):  # BrokenPipeError, ConnectionResetError, closed
                code = self.proc.exitcode
                raise FlightError("the re-planning worker process is gone" +
                                  ("" if code is None else f" (exit code {code})")) from None
        if not ok:
            raise FlightError(str(value))
        return value

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.conn.send(None)
        self.proc.join(timeout=2)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout=2)
        self.conn.close()


def _worker_main(conn: object, mission: object, landmarks: object, options: object) -> None:
    """The re-planning process: load the compiled code, then serve calls until None."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the flight's, not ours
    with contextlib.suppress(OSError):
        os.nice(REPLAN_NICE)  # the setpoint streams and the links come first
    from covplan.fly import replan
    from covplan.plan import _numba
    from covplan.plan.planner import warm_up

    # leave a core to the flight's own process
    _numba.set_num_threads(max(1, min(_numba.max_threads(), (os.cpu_count() or 1) - 1)))

    warm_up()
    last = None
    while True:
        try:
            msg = conn.recv()  # type: ignore[attr-defined]
        except EOFError:
            return
        if msg is None:
            return
        fn, args, kwargs = msg
        try:
            if fn == "reconfigure":
                out = replan.reconfigure(mission, landmarks, *args, options=options, **kwargs)
            else:  # retime: of the full result kept here (the flight got it without its plan)
                out = getattr(replan, fn)(last, *args[1:], **kwargs)
            last = out
            # the continued plan stays here: unpickling it in the flight's process would hold
            # the interpreter lock the setpoint threads need
            conn.send((True, dataclasses.replace(out, plan=None)))  # type: ignore[attr-defined]
        except CovplanError as exc:  # reported to the flight, which records it
            conn.send((False, str(exc)))  # type: ignore[attr-defined]
        except Exception as exc:  # a bug: said in one line, with what it was
            conn.send((False, f"the re-planner failed unexpectedly ({type(exc).__name__}: "  # type: ignore[attr-defined]
                              f"{exc})"))
