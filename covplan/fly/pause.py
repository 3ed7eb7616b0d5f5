"""The team's pause while it re-plans in flight: one common time map on the references in
force (pure numpy).

Every member slows down along its own references, stands still at a pose on them, waits
there (the re-planning takes what it takes: seconds of wall time on a loaded ground
station), and then either takes new references that start still at that pose (time-invariant:
they can begin whenever they are ready), or, when the re-planning failed, speeds up again
along its old references, which go on shifted by the pause. The map from wall (mission)
time to the references' own time is the same for every member, so the team passes through
the same poses at the same times as its certified references did: no pair comes closer than
they did (a member's pause alone, or each on its own schedule, would not keep that).

The map (u = (w - t_b) / T on the slowing down, mirrored on the speeding up) has the path
speed s' = 1 - (3u^2 - 2u^3): continuous acceleration at both ends, the path's velocity
scaled by s' and its acceleration by s'^2 plus velocity * s'' (|s''| <= 1.5 / T).
"""

from __future__ import annotations

import math

import numpy as np

COLUMNS = ("t", "pos", "vel", "acc", "yaw", "yaw_rate", "pitch")


def _smooth(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For u in [0, 1]: the integral of h, h = 3u^2 - 2u^3 (in units of T), h, and h' (1/T)."""
    return u**3 - u**4 / 2, 3 * u**2 - 2 * u**3, 6 * u - 6 * u**2


def _speed(src: dict[str, np.ndarray], lo: float, hi: float) -> float:
    """The references' largest speed (m/s) in their own time [lo, hi] (0 outside their span)."""
    t = src["t"]
    k = (t >= lo - 1e-9) & (t <= hi + 1e-9)
    v = [float(np.linalg.norm(src["vel"][k], axis=1).max())] if k.any() else []
    for x in (lo, hi):  # between two samples
        if t[0] <= x <= t[-1]:
            v.append(float(np.linalg.norm([np.interp(x, t, src["vel"][:, i]) for i in range(3)])))
    return max(v, default=0.0)


def stop_time(refs: list[dict[str, np.ndarray]], t_b: float, accel: float, shortest: float
              ) -> float:
    """How long (s) the team takes to stop from t_b: at least ``shortest``, long enough that
    the slowing down adds at most ``accel`` m/s^2 to any member's references (1.5 v / T)."""
    T = max(shortest, 1e-3)
    for _ in range(20):
        v = max((_speed(r, t_b, t_b + T) for r in refs), default=0.0)
        need = 1.5 * v / accel if accel > 0 else 0.0
        if need <= T * (1 + 1e-9):
            return T
        T = need
    return T


def _path_time(w: np.ndarray, t_b: float, T: float, t_go: float | None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The references' own time at wall (mission) times w (s), its rate s' and s'' (1/s)."""
    d = w - t_b
    s = np.empty_like(w)
    ds = np.empty_like(w)
    dds = np.zeros_like(w)
    slow = d < T
    u = np.clip(d[slow] / T, 0.0, 1.0)
    i_h, h, dh = _smooth(u)
    s[slow] = t_b + d[slow] - T * i_h
    ds[slow] = 1.0 - h
    dds[slow] = -dh / T
    s[~slow] = t_b + T / 2
    ds[~slow] = 0.0
    if t_go is not None:
        up = (w >= t_go) & ~slow
        u = np.clip((w[up] - t_go) / T, 0.0, 1.0)
        i_h, h, dh = _smooth(u)
        s[up] = t_b + T / 2 + T * i_h
        ds[up] = h
        dds[up] = dh / T
        on = w >= t_go + T
        s[on] = w[on] - (t_go - t_b)
        ds[on], dds[on] = 1.0, 0.0
    return s, ds, dds


def paused(src: dict[str, np.ndarray], t_b: float, T: float, rate: float,
           t_go: float | None = None) -> dict[str, np.ndarray]:
    """References ``src`` (the columns of smooth.folder.Trajectories.agents, on the mission
    clock, sampled at ``rate`` Hz) from mission time t_b on: slowed down to a stop over T s
    (still at their own time t_b + T/2 from t_b + T), and with ``t_go`` (>= t_b + T) sped up
    again from t_go over T s, going on from their own time t_b + T shifted by t_go - t_b;
    sampled at ``rate`` from t_b. Without t_go they end still, at the stop (a pose to hold)."""
    t = src["t"]
    end = t_b + T if t_go is None else max(t_go + T, float(t[-1]) + (t_go - t_b))
    n = int(math.ceil((end - t_b) * rate - 1e-9)) + 1
    w = t_b + np.arange(n) / rate
    s, ds, dds = _path_time(w, t_b, T, t_go)
    if t_go is None:  # the last sample exactly still at the stop
        s[-1], ds[-1], dds[-1] = t_b + T / 2, 0.0, 0.0
    inside = (s >= t[0] - 1e-9) & (s <= t[-1] + 1e-9)  # outside their span: the pose held

    def col(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            return np.interp(s, t, x)
        return np.stack([np.interp(s, t, x[:, i]) for i in range(x.shape[1])], axis=1)

    vel = col(src["vel"]) * inside[:, None]
    acc = col(src["acc"]) * inside[:, None]
    rate_yaw = col(src["yaw_rate"]) * inside
    return {"t": w, "pos": col(src["pos"]), "vel": vel * ds[:, None],
            "acc": acc * (ds**2)[:, None] + vel * dds[:, None],
            "yaw": col(np.unwrap(np.asarray(src["yaw"], dtype=float))),
            "yaw_rate": rate_yaw * ds, "pitch": col(src["pitch"])}


def shifted(refs: dict[str, np.ndarray], dt: float) -> dict[str, np.ndarray]:
    """The same references dt s later on the mission clock."""
    return {**refs, "t": np.asarray(refs["t"], dtype=float) + dt}


def grid(t: float, t0: float, rate: float) -> float:
    """The first time at or after t (s) on the samples t0 + k / rate."""
    return t0 + math.ceil((t - t0) * rate - 1e-6) / rate


def then(first: dict[str, np.ndarray], after: dict[str, np.ndarray], rate: float
         ) -> dict[str, np.ndarray]:
    """References ``first`` (its last pose held) up to the start of ``after``, then
    ``after``: one evenly sampled set (``after`` starts on first's samples, at or after its
    first time)."""
    t0, t1 = float(first["t"][0]), float(after["t"][0])
    m = int(round((t1 - t0) * rate))
    if m <= 0:
        return dict(after)
    k = np.minimum(np.arange(m), len(first["t"]) - 1)
    held = np.arange(m) >= len(first["t"])  # the last pose, still
    out = {"t": t0 + np.arange(m) / rate}
    for c in COLUMNS[1:]:
        x = np.asarray(first[c], dtype=float)[k].copy()
        if c in ("vel", "acc", "yaw_rate"):
            x[held] = 0.0
        out[c] = x
    out["t"] = np.concatenate([out["t"], np.asarray(after["t"], dtype=float)])
    for c in COLUMNS[1:]:
        out[c] = np.concatenate([out[c], np.asarray(after[c], dtype=float)])
    return out
