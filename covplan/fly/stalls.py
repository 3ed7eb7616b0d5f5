"""covplan's own stalls in flight, told from the vehicles' losses.

A vehicle is lost when its link is silent while covplan listens and the others' links are
not. What is covplan's (or the ground's) is a stall, measured, recorded for flight.yaml and
told to the operator once, and never counted towards a vehicle's ``link_timeout``:

- the supervisor's own loop late by more than ``stall_time`` (monotonic clock): the whole
  process did not run (SIGSTOP, a suspended laptop, a machine swapping or overloaded). The
  common clock stops for as long (the references go on where they were), and every link's
  silence is counted again from its end (what the vehicles sent meanwhile may have overflowed
  the sockets' buffers);
- a link's receive thread late by more than ``stall_time`` (covplan.fly.link's ``read_gaps``,
  and a round overdue now): that link's silence is counted from the gap's end;
- every link silent at once (two or more): the ground's network or radio, or covplan; no
  vehicle is lost for it (each link's silence counts again from its end: a vehicle is lost
  when it stays silent while another is heard), and the flight aborts when it lasts
  ``silence_abort``.

During a long stall the vehicles hear no setpoints: PX4 falls into its offboard-loss failsafe
after COM_OF_LOSS_T (commander's failsafe: COM_OBL_RC_ACT's action at once, without RC
NAV_RCL_ACT's, and back to Offboard when the setpoints return; covplan.fly.sim_autopilot
has the source lines), ArduPilot holds in GUIDED after GUID_TIMEOUT. Such a mode change seen
after a stall is the autopilot's failsafe, not the vehicle's loss: the supervisor says so and
aborts the flight.
"""

from __future__ import annotations

import contextlib
import gc
import math
import time
from collections.abc import Iterator

from covplan.fly.link import VehicleLink
from covplan.fly.state import Fleet

AFTER = 2.5  # s after a stall in which a mode the autopilot took is its offboard-loss failsafe
ROUND = 0.05  # s: the supervisor's own sleep between two rounds (not part of a stall)
SLACK = 0.02  # s: the common clock is stopped this much less than the stall (never backwards)


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """The flight's threads never wait on a full garbage collection of what was alive before
    it (the interpreter, numpy, numba's compiler objects, open3d, the plan; a test runner's
    own heap): that is collected once, before anything is connected, and frozen (the
    collector's permanent generation) until the flight ends. A full collection walks every
    tracked object with the interpreter lock held: 0.2 s of CPU in a process that planned
    first, 0.9 s of wall time at a load of 9 on two cores, which no setpoint stream, receive
    thread or watchdog survives (PX4 leaves Offboard after COM_OF_LOSS_T, 1 s). Objects the
    flight makes are collected as usual."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def covered(windows: list[tuple[float, float]], lo: float, hi: float) -> float:
    """How much of [lo, hi] (s) the union of windows (from, to) covers (s)."""
    total, reach = 0.0, lo
    for a, b in sorted((max(a, lo), min(b, hi)) for a, b in windows):
        if b <= max(a, reach):
            continue
        total += b - max(a, reach)
        reach = b
    return total


class StallWatch:
    """The stalls of one flight: ``tick`` once per supervisor round; ``records`` for
    flight.yaml (t: mission s when it began, None before the common clock; duration s; what)."""

    def __init__(self, fleet: Fleet) -> None:
        self.fleet = fleet
        self.opt = fleet.opt
        self.deaf: list[tuple[float, float]] = []  # covplan's process did not run (monotonic s)
        self.quiet: list[tuple[float, float]] = []  # every link silent at once (monotonic s)
        self.records: list[dict] = []
        self.last_end = -math.inf  # when the latest stall ended (monotonic s)
        self.silent_since: float | None = None  # every link silent at once, from then
        self._last: float | None = None
        self._seen: set[tuple[float, float]] = set()  # read_gaps already looked at

    def _record(self, start: float, end: float, what: str, t0: float, ours: bool = True) -> None:
        t = round(start - t0, 3) if self.fleet.go.is_set() else None
        d = end - start
        at = "" if t is None else f" at {t:.1f} s"
        said = f"covplan stalled for {d:.1f} s{at} ({what})" if ours else \
            f"{what} for {d:.1f} s{at} (the ground's network or radio, or covplan)"
        self.records.append({"t": t, "duration": round(d, 3), "what": what,
                             "message": f"{said}; no vehicle was counted lost for it"})
        self.fleet.events.append(self.records[-1]["message"])
        self.last_end = max(self.last_end, end)

    def tick(self, now: float, links: list[VehicleLink]) -> None:
        """The supervisor's round at monotonic ``now``: its own lateness, the receive
        threads' gaps, every link silent (``links``: of the vehicles still watched)."""
        o, t0 = self.opt, self.fleet.t0
        if self._last is not None and now - self._last > o.stall_time:
            self.deaf.append((self._last, now))
            self._record(self._last + ROUND, now, "the process did not run", t0)
            if self.fleet.go.is_set():  # the common clock stops: the references go on from there
                self.fleet.t0 += max(0.0, now - self._last - ROUND - SLACK)
        self._last = now
        for link in links:
            for a, b in list(link.read_gaps):
                if (a, b) not in self._seen and covered(self.deaf, a, b) < 0.5 * (b - a):
                    self._record(a, b, f"the receive thread of '{link.name}' did not run", t0)
                self._seen.add((a, b))
        silences = [self.silence(k, now) for k in links if k.last_hb >= 0]
        if len(silences) >= 2 and min(silences) > o.link_timeout:
            if self.silent_since is None:
                self.silent_since = now - min(silences)
        elif self.silent_since is not None:
            self._record(self.silent_since, now, f"every link ({len(links)}) silent at once",
                         t0, ours=False)
            self.quiet.append((self.silent_since, now))
            self.silent_since = None

    def silence(self, link: VehicleLink, now: float | None = None) -> float:
        """How long (s) nothing has come from the vehicle while covplan listened and another
        link was heard: from the last message of the pinned vehicle (its 1 Hz heartbeat, or
        any of its telemetry: a link whose positions arrive is alive, however late a loaded
        autopilot's heartbeat), or from the end of a stall of covplan's after it (what came
        meanwhile may have overflowed the socket: the link's clock starts again) or of a time
        when every link was silent; nothing while its receive thread is overdue."""
        now = time.monotonic() if now is None else now
        if link.last_hb < 0:
            return math.inf
        heard = max([link.last_hb, *list(link.seen.values())])
        since = max([heard, *(b for _, b in self.deaf + self.quiet + list(link.read_gaps))])
        if now - link.read_at > self.opt.stall_time:  # its receive thread is overdue now
            now = link.read_at
        return max(0.0, now - since)

    def all_silent(self, now: float) -> float:
        """s every link has been silent at once (0 when not)."""
        return 0.0 if self.silent_since is None else now - self.silent_since

    def starving(self, now: float, least: float) -> dict | None:
        """The stall just before now (within AFTER s, or going on) that kept the setpoints
        from the vehicles for at least ``least`` s (an autopilot's offboard-loss time): covplan's
        process not running, or every link silent. A receive thread's gap never is: the
        setpoint streams ran meanwhile."""
        if self.silent_since is not None:
            d = now - self.silent_since
            return {"duration": d, "what": "every link silent"} if d >= least else None
        for rec in reversed(self.records):
            if rec["what"].startswith("the receive thread"):
                continue
            return rec if now - self.last_end <= AFTER and rec["duration"] >= least else None
        return None

    def recent(self, now: float) -> dict | None:
        """The stall just before now (within AFTER s, or going on), if any."""
        if self.silent_since is not None:
            return {"duration": now - self.silent_since, "what": "every link silent"}
        if self.records and now - self.last_end <= AFTER:
            return self.records[-1]
        return None
