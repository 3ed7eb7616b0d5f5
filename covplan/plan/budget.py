"""Bounded work: what a plan may cost, checked before any of it is done.

A plan takes at most MAX_STEPS integration steps (duration / dt; the mission parser refuses
more) and records at most MAX_PATH_ROWS path rows (recorded samples x agents: memory and
paths.csv); a run that would record more records every N-th step instead, and says so.
"""

from __future__ import annotations

import math

from covplan.errors import InputError
from covplan.mission import MAX_STEPS, Mission

MAX_PATH_ROWS = 1_000_000  # recorded samples x agents kept for paths.csv (about 150 MB)


def recording(mission: Mission, duration: float | None = None, record_every: int | None = None
              ) -> tuple[int, str | None]:
    """The record interval of a run, checked before any work: ``record_every`` if given,
    else the smallest interval whose recorded paths (samples x agents) stay within
    MAX_PATH_ROWS; and a note saying so when it is not every step.

    Raises InputError (one line) when duration / dt means more than MAX_STEPS steps, or
    when an explicit ``record_every`` would record more than MAX_PATH_ROWS rows."""
    pl = mission.planner
    duration = pl.duration if duration is None else duration
    if not (math.isfinite(duration) and duration > 0):
        raise InputError(f"--duration: expected a number of seconds > 0, got {duration:g}")
    steps = duration / pl.dt
    if steps > MAX_STEPS:
        raise InputError(f"--duration: {duration:g} s at planner.dt {pl.dt:g} s means "
                         f"{steps:.3g} integration steps; expected at most {MAX_STEPS:.0e}")
    n = len(mission.agents) + sum(1 for e in mission.events if e.join is not None)
    steps = int(round(steps))
    need = -(-(steps + 1) * n // MAX_PATH_ROWS)  # smallest interval within the budget
    if record_every is not None:
        if record_every < 1:
            raise InputError(f"--record-every: expected a whole number >= 1, got {record_every}")
        if record_every < need:
            raise InputError(f"--record-every {record_every}: {steps} steps x {n} agents would "
                             f"record {(steps // record_every + 1) * n:,} path rows, over the "
                             f"budget of {MAX_PATH_ROWS:,}; expected --record-every >= {need}")
        return record_every, None
    if need <= 1:
        return 1, None
    return need, (f"recording one step in {need} (--record-every {need}): {steps:,} steps x "
                  f"{n} agents would record more than {MAX_PATH_ROWS:,} path rows")


