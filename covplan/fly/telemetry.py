"""Telemetry that cannot steer: the positions a vehicle link takes for poses, and the rest pose.

Without signing, anyone who can send datagrams from the vehicle's address can put positions
on its link. :class:`PositionGate` (one per link) keeps a local position only if it is one
the vehicle can have moved to since the last one kept: a position farther from it than
``max_speed`` m/s times the time between them plus ``slack`` m is a fault (counted, logged,
not a pose). When no position has been kept for ``lost_after`` s while faults come in, the
vehicle's position is lost for good (NaN: the supervisor's "position not a number"). The gate
is open (every position kept) until :meth:`PositionGate.configure` arms it, once the estimator
is ready: an estimator that settles may jump before then.

:func:`rest_pose` takes the pose where a landed vehicle rests from several seconds of the
positions kept: their median, refused when the samples disagree with each other (a spread
beyond ``rest_spread`` m, or a fault among them) or the median with the height of the
vehicle's home position (HOME_POSITION's local z) by more than ``home_tolerance`` m.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)
HISTORY = 4096  # positions kept for the rest pose (80 s at 50 Hz)


class PositionGate:
    """Which LOCAL_POSITION_NED positions of one vehicle are poses (see the module)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.max_speed: float | None = None  # m/s; None: open (every position kept)
        self.slack = 0.0  # m
        self.lost_after = math.inf  # s
        self.last: tuple[float, np.ndarray] | None = None  # (monotonic s, NED m) last kept
        self.history: deque[tuple[float, np.ndarray]] = deque(maxlen=HISTORY)
        self.faults = 0  # positions refused as jumps
        self.fault_times: deque[float] = deque(maxlen=HISTORY)
        self.lost = False
        self.lock = threading.Lock()

    def configure(self, max_speed: float, slack: float, lost_after: float) -> None:
        """Arm the gate: max_speed m/s, slack m, lost_after s (see the module)."""
        with self.lock:
            self.max_speed, self.slack, self.lost_after = max_speed, slack, lost_after

    def admit(self, p: np.ndarray, t: float) -> np.ndarray | None:
        """The position to keep for ``p`` (local NED m) heard at monotonic time ``t`` s:
        ``p`` itself, NaN once the position is lost, or None for a fault (keep the old one).
        A position that is not a number is passed on (a failed estimator is seen so) and
        never becomes the reference of the next."""
        with self.lock:
            if self.lost:
                return np.full(3, np.nan)
            if not np.all(np.isfinite(p)):
                return p
            if self.max_speed is not None and self.last is not None:
                t0, p0 = self.last
                if float(np.linalg.norm(p - p0)) > self.max_speed * max(t - t0, 0.0) + self.slack:
                    self.faults += 1
                    self.fault_times.append(t)
                    if self.faults == 1:
                        log.warning("vehicle '%s': a position %.2f m from the last one %.2f s "
                                    "later (faster than fly.max_speed %g m/s): a fault, not "
                                    "used", self.name, float(np.linalg.norm(p - p0)), t - t0,
                                    self.max_speed)
                    if t - t0 > self.lost_after:
                        self.lost = True
                        log.warning("vehicle '%s': no consistent position for %.1f s: its "
                                    "position is lost", self.name, t - t0)
                        return np.full(3, np.nan)
                    return None
            self.last = (t, p)
            self.history.append((t, p))
            return p

    def since(self, t: float) -> tuple[np.ndarray, int]:
        """The positions kept since monotonic time t (n x 3, NED m) and the faults since."""
        with self.lock:
            kept = [p for s, p in self.history if s >= t]
            faults = sum(1 for s in self.fault_times if s >= t)
        return (np.array(kept) if kept else np.zeros((0, 3))), faults


@dataclass(frozen=True)
class RestPose:
    """A rest pose: ``ned`` (m, the median of the samples), how many samples, their
    ``spread`` (m, the largest distance of one from the median) and why it is refused ('')."""

    ned: np.ndarray
    samples: int
    spread: float
    refused: str = ""


MIN_SAMPLES = 5


def rest_pose(name: str, samples: np.ndarray, faults: int, seconds: float,
              home_z: float | None, spread_tol: float, home_tol: float) -> RestPose:
    """The rest pose of vehicle ``name`` from ``samples`` (n x 3, local NED m) kept over
    ``seconds`` s with ``faults`` jumps refused meanwhile; ``home_z``: its home's local NED z
    (m; None: no HOME_POSITION). Refused (``refused`` says why, naming the mission key) when
    there are fewer than MIN_SAMPLES, any fault, a spread beyond spread_tol m, or a median
    height more than home_tol m from the home's. A sample that is not a number makes the
    median NaN (the caller refuses it as such)."""
    n = len(samples)
    if n == 0:
        return RestPose(np.full(3, np.nan), 0, math.nan,
                        f"vehicle '{name}': rest pose refused: no position while it rests "
                        f"({seconds:g} s, fly.rest_time)")
    med = np.median(samples, axis=0)
    spread = float(np.linalg.norm(samples - med, axis=1).max())
    why = ""
    if n < MIN_SAMPLES:
        why = (f"only {n} positions in {seconds:g} s (fly.rest_time): too few to tell where "
               "it rests")
    elif faults:
        why = (f"{faults} of its positions in {seconds:g} s jumped faster than it can move "
               "(fly.max_speed): another sender on its link?")
    elif not spread <= spread_tol:
        why = (f"its positions disagree with each other by up to {spread:.2f} m in "
               f"{seconds:g} s (fly.rest_spread {spread_tol:g} m): is it still, or is "
               "another sender on its link?")
    elif home_z is not None and not abs(float(med[2]) - home_z) <= home_tol:
        why = (f"it rests {home_z - float(med[2]):+.2f} m above its home position's height "
               f"(HOME_POSITION; fly.home_tolerance {home_tol:g} m): another sender on its "
               "link, or a home set elsewhere?")
    return RestPose(med, n, spread, f"vehicle '{name}': rest pose refused: {why}" if why
                    else "")
