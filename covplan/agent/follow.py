"""An agent's live references: its vehicle follows the path its own integration of the control
law traces, as it traces it, within the mission's speed, acceleration and yaw-rate limits.

The planned path is a polyline of poses (position m ENU, unit view direction) appended as the
agent integrates. The vehicle's reference moves along it by a generalised arc length
``s = sum |dp| + r |dtheta|`` (m; ``r = speed / yaw_rate`` m/rad, so that a limit ``speed`` on
ds/dt bounds both the vehicle's speed and its turn rate, and an agent that turns on the spot
still turns at ``yaw_rate``), chasing the end of the path known so far: its speed along s at
most ``speed`` and slow enough to stop at that end (``sqrt(2 accel remaining)``), changed by
at most ``accel`` per second. With the integration at real time (time scale 1) and the
planner's ``max_speed`` within ``smooth.speed``, the vehicle flies the plan as it is planned
(the paper's robots move as the algorithm runs), lagging by what the acceleration limit
needs; with a faster integration it flies the same path behind it. Either way the vehicle
flies the planner's own path, never a shortcut between two planned poses (which could cut
the structure or another agent's place), and holds still at the path's end.

Pure numpy: no transport, no MAVLink.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

YAW_HOLD = float(np.sin(np.radians(10.0)))  # |u_xy| under which the heading is held (smooth's)


@dataclass(frozen=True)
class FollowOptions:
    """speed m/s, accel m/s^2, yaw_rate rad/s: the limits of the references (the mission's
    ``smooth`` section); rate Hz of the reference samples; horizon s of references computed
    ahead of the clock (a follower that stalls longer leaves the vehicle holding at the last
    one, still); keep s of past references kept (the flight log's rows look them up);
    min_step m: planned poses closer than this (generalised arc) to the last one kept are
    skipped (an agent creeping within grad_tol at its converged pose adds nothing)."""

    speed: float = 0.5
    accel: float = 1.0
    yaw_rate: float = 1.0
    rate: float = 50.0
    horizon: float = 1.0
    keep: float = 1.0
    min_step: float = 1e-3


class PathFollower:
    """The references of one vehicle along its agent's planned path.

    ``extend(P, U)`` appends planned poses ((K, 3) m ENU, (K, 3) unit); ``window(t0, t)``
    returns the references (trajectories.csv's columns: t, pos, vel, acc, yaw, yaw_rate,
    pitch) from mission time t0 (s, the first sample's time) up to ``t + horizon``, the
    samples before ``t`` as they were computed before (a reference once computed is not
    changed, only continued)."""

    def __init__(self, p0: np.ndarray, u0: np.ndarray, opt: FollowOptions) -> None:
        self.opt = opt
        self.r = opt.speed / opt.yaw_rate if opt.yaw_rate > 0 else 0.0
        self.P = np.asarray(p0, dtype=float).reshape(1, 3).copy()
        self.U = _unit(u0).reshape(1, 3)
        self.S = np.zeros(1)
        self.dt = 1.0 / opt.rate
        # committed samples: mission time, arc, arc speed, arc acceleration
        self.t: list[float] = []
        self.s: list[float] = []
        self.v: list[float] = []
        self.a: list[float] = []
        self._yaw = _yaw_of(self.U[0], 0.0)

    @property
    def known(self) -> float:
        """m: the generalised arc length of the path known so far."""
        return float(self.S[-1])

    def extend(self, P: np.ndarray, U: np.ndarray) -> None:
        P = np.atleast_2d(np.asarray(P, dtype=float))
        U = np.atleast_2d(np.asarray(U, dtype=float))
        U = U / np.maximum(np.linalg.norm(U, axis=1), 1e-12)[:, None]
        keep_p, keep_u, keep_s = [], [], []
        last_p, last_u, last_s = self.P[-1], self.U[-1], self.S[-1]
        for p, u in zip(P, U, strict=True):
            d = float(np.linalg.norm(p - last_p))
            th = math.acos(max(-1.0, min(1.0, float(u @ last_u))))
            ds = d + self.r * th
            if ds < self.opt.min_step:
                continue
            last_p, last_u, last_s = p, u, last_s + ds
            keep_p.append(p)
            keep_u.append(u)
            keep_s.append(last_s)
        if keep_p:
            self.P = np.vstack([self.P, keep_p])
            self.U = np.vstack([self.U, keep_u])
            self.S = np.concatenate([self.S, keep_s])

    def _chase(self, t_from: float, t_to: float) -> None:
        """Commit samples from t_from (or after the last committed one) to t_to."""
        o, dt = self.opt, self.dt
        if not self.t:
            self.t, self.s, self.v, self.a = [t_from], [0.0], [0.0], [0.0]
        s, v = self.s[-1], self.v[-1]
        goal = self.known
        t = self.t[-1]
        while t < t_to - 1e-12:
            brake = math.sqrt(2.0 * o.accel * max(goal - s, 0.0))
            want = min(o.speed, brake)
            nv = min(max(want, v - o.accel * dt), v + o.accel * dt)
            nv = max(nv, 0.0)
            ns = min(s + 0.5 * (v + nv) * dt, goal)
            self.a[-1] = (nv - v) / dt
            s, v = ns, nv
            t += dt
            self.t.append(t)
            self.s.append(s)
            self.v.append(v)
            self.a.append(0.0)

    def caught_up(self) -> bool:
        """The references have reached the end of the path known so far, still."""
        return bool(self.s) and self.s[-1] >= self.known - 1e-9 and self.v[-1] == 0.0

    def window(self, t: float) -> dict[str, np.ndarray]:
        """The references from ``t - keep`` to ``t + horizon`` (mission s). What lies beyond
        ``t`` is recomputed on the path known now, from the state the references had at
        ``t`` (so a longer path lets the vehicle go on; nothing before ``t`` changes)."""
        o = self.opt
        if self.t:
            k = max(1, bisect.bisect_right(self.t, t))
            del self.t[k:], self.s[k:], self.v[k:], self.a[k:]
            first = bisect.bisect_left(self.t, t - o.keep)
            if first:  # forget what lies further back than keep
                del self.t[:first], self.s[:first], self.v[:first], self.a[:first]
        self._chase(t, t + o.horizon)
        # the path behind the references kept is never needed again: dropped (bounded memory)
        k0 = int(np.searchsorted(self.S, self.s[0], side="right")) - 1
        if k0 > 0:
            self.P, self.U, self.S = self.P[k0:], self.U[k0:], self.S[k0:]
        t_arr = np.array(self.t)
        s, v, a = np.array(self.s), np.array(self.v), np.array(self.a)
        pos, tan, U = self._at(s)
        yaw = _yaws(U, self._yaw)
        # the heading the next window continues from (its first samples are these)
        self._yaw = float(yaw[0]) if len(yaw) else self._yaw
        yaw_rate = np.gradient(yaw, self.dt) if len(yaw) > 1 else np.zeros(len(yaw))
        return {"t": t_arr, "pos": pos, "vel": tan * v[:, None], "acc": tan * a[:, None],
                "yaw": yaw, "yaw_rate": yaw_rate,
                "pitch": np.arcsin(np.clip(U[:, 2], -1.0, 1.0))}

    def _at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (m), the position's derivative along s (dimensionless, (n, 3)) and the
        view direction at arcs s."""
        S, P, U = self.S, self.P, self.U
        if len(S) == 1:
            n = len(s)
            return np.repeat(P, n, 0), np.zeros((n, 3)), np.repeat(U, n, 0)
        k = np.clip(np.searchsorted(S, s, side="right") - 1, 0, len(S) - 2)
        seg = S[k + 1] - S[k]
        w = np.clip((s - S[k]) / seg, 0.0, 1.0)[:, None]
        pos = P[k] + w * (P[k + 1] - P[k])
        tan = (P[k + 1] - P[k]) / seg[:, None]
        # the direction turns at a constant rate along a segment (a slerp; a normalised lerp
        # turns faster mid-segment, beyond yaw_rate)
        u0, u1 = U[k], U[k + 1]
        th = np.arccos(np.clip(np.einsum("ij,ij->i", u0, u1), -1.0, 1.0))[:, None]
        big = th > 1e-6
        sth = np.where(big, np.sin(th), 1.0)
        a0 = np.where(big, np.sin((1.0 - w) * th) / sth, 1.0 - w)
        a1 = np.where(big, np.sin(w * th) / sth, w)
        u = a0 * u0 + a1 * u1
        u /= np.maximum(np.linalg.norm(u, axis=1), 1e-12)[:, None]
        return pos, tan, u


def _yaws(U: np.ndarray, prev: float) -> np.ndarray:
    """Headings of view directions U (n, 3), continuous from prev (rad); where the camera
    looks within 10 degrees of straight up or down the last heading is held (smooth's rule)."""
    if not len(U):
        return np.zeros(0)
    raw = np.arctan2(U[:, 1], U[:, 0])
    ok = np.hypot(U[:, 0], U[:, 1]) >= YAW_HOLD
    idx = np.maximum.accumulate(np.where(ok, np.arange(len(U)), -1))
    y = np.concatenate([[prev], np.where(idx >= 0, raw[np.maximum(idx, 0)], prev)])
    y = np.unwrap(y)
    return y[1:]


def _unit(u: np.ndarray) -> np.ndarray:
    u = np.asarray(u, dtype=float)
    n = float(np.linalg.norm(u))
    return u / n if n > 0 else np.array([1.0, 0.0, 0.0])


def _yaw_of(u: np.ndarray, prev: float) -> float:
    """The heading of view direction u (rad), continuous with prev; prev where the camera
    looks within 10 degrees of straight up or down (smooth's rule)."""
    if math.hypot(u[0], u[1]) < YAW_HOLD:
        return prev
    y = math.atan2(u[1], u[0])
    return prev + (y - prev + math.pi) % (2 * math.pi) - math.pi
