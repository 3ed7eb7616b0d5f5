"""World ENU <-> vehicle-local NED (MODEL-NOTES, "Frames and units"). Pure numpy.

ENU (x east, y north, z up) to NED (x north, y east, z down): (x, y, z) -> (y, x, -z).
A heading psi_enu (from +x towards +y) is psi_ned = pi/2 - psi_enu, wrapped to (-pi, pi].
Each vehicle's local frame has its own origin, given in the world ENU frame.
"""

from __future__ import annotations

import numpy as np


def wrap_pi(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to (-pi, pi]."""
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2 * np.pi)
    return float(w) if np.ndim(w) == 0 else w


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """(..., 3) ENU vectors -> NED (also for velocities and accelerations)."""
    v = np.asarray(v, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """(..., 3) NED vectors -> ENU (the map is its own inverse)."""
    return enu_to_ned(v)


def yaw_enu_to_ned(yaw: np.ndarray | float) -> np.ndarray | float:
    return wrap_pi(np.pi / 2 - np.asarray(yaw, dtype=np.float64))


def yaw_ned_to_enu(yaw: np.ndarray | float) -> np.ndarray | float:
    return wrap_pi(np.pi / 2 - np.asarray(yaw, dtype=np.float64))


def world_to_local_ned(p_world: np.ndarray, origin_enu: np.ndarray) -> np.ndarray:
    """World ENU positions -> a vehicle's local NED frame whose origin is ``origin_enu``."""
    return enu_to_ned(np.asarray(p_world) - origin_enu)


def local_ned_to_world(p_ned: np.ndarray, origin_enu: np.ndarray) -> np.ndarray:
    return ned_to_enu(p_ned) + origin_enu
