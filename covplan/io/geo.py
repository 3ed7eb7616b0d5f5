"""Geo-referencing: the mission's world frame on Earth and each vehicle's local frame in it.

A mission's world frame is ENU-like: z up, x along ``Geo.heading`` (degrees clockwise from true
north; 90 = east, so the default world frame is ENU at the anchor), y 90 degrees left of x. Its
origin is the WGS84 point ``Geo.lat, Geo.lon`` (degrees) at height ``Geo.alt`` (m).

A vehicle's local frame (what PX4 and ArduPilot report in LOCAL_POSITION_NED, here taken in its
ENU form) has its origin where its estimator set it: GPS_GLOBAL_ORIGIN, or HOME_POSITION as a
fallback, and true east/north/up axes at that point. Converting through geodetic coordinates
(pymap3d, WGS84) is exact at any distance; no flat-earth approximation.

Heights: MAVLink's GPS_GLOBAL_ORIGIN and HOME_POSITION altitudes are AMSL, and so is
``Geo.alt``. pymap3d takes ellipsoidal heights; feeding it AMSL heights on both sides shifts
every point by the same geoid undulation, which cancels in the differences used here (the
geoid's slope over a site of a few km is below a centimetre).

Arrays: points (N, 3) m; lla (N, 3) as (lat deg, lon deg, alt m); yaw rad, counter-clockwise
from the frame's +x axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d

EARTH_RADIUS = 6378137.0  # m, WGS84 semi-major axis (for distance estimates only)


@dataclass(frozen=True)
class Geo:
    """Where the mission's world frame is on Earth.

    lat, lon: deg, WGS84, of the world origin. alt: m AMSL of the world origin (z = 0).
    heading: deg clockwise from true north of the world's +x axis (90: +x is east, ENU).
    """

    lat: float
    lon: float
    alt: float = 0.0
    heading: float = 90.0

    @property
    def x_yaw_enu(self) -> float:
        """rad: the world +x axis's yaw in the anchor's ENU frame (counter-clockwise from east)."""
        return math.radians(90.0 - self.heading)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def world_to_lla(points: np.ndarray, geo: Geo) -> np.ndarray:
    """World points (N, 3) m -> (N, 3) lat deg, lon deg, alt m."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    enu = p @ _rot_z(geo.x_yaw_enu).T
    lat, lon, alt = pymap3d.enu2geodetic(enu[:, 0], enu[:, 1], enu[:, 2], geo.lat, geo.lon, geo.alt)
    return np.column_stack([lat, lon, alt])


def lla_to_world(lla: np.ndarray, geo: Geo) -> np.ndarray:
    """(N, 3) lat deg, lon deg, alt m -> world points (N, 3) m."""
    g = np.atleast_2d(np.asarray(lla, dtype=float))
    e, n, u = pymap3d.geodetic2enu(g[:, 0], g[:, 1], g[:, 2], geo.lat, geo.lon, geo.alt)
    enu = np.column_stack([e, n, u])
    return enu @ _rot_z(geo.x_yaw_enu)  # the inverse rotation: R^T applied row-wise


@dataclass(frozen=True)
class LocalFrame:
    """A vehicle's local ENU frame in the mission's world frame.

    ``origin``: (3,) m, where the local origin is in the world frame; ``yaw``: rad, the rotation
    of the local axes from the world axes about z (a local ENU frame in a world frame whose +x
    points at ``heading`` has yaw = radians(heading - 90)). A motion-capture frame is a pure
    offset (yaw 0). For a geo-referenced vehicle, use :func:`geo_local_frame`, which is exact
    at the vehicle's origin and differs from the exact conversion by the meridians' convergence
    elsewhere (about 1.6e-7 rad per metre of separation: < 1 mm over a 100 m site).
    """

    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) m -> local ENU (..., 3) m."""
        p = np.asarray(points, dtype=float) - np.asarray(self.origin)
        return p @ _rot_z(-self.yaw).T

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Local ENU points (..., 3) m -> world (..., 3) m."""
        return np.asarray(points, dtype=float) @ _rot_z(self.yaw).T + np.asarray(self.origin)

    def vec_to_local(self, v: np.ndarray) -> np.ndarray:
        """A world vector (velocity, acceleration; ..., 3) in local axes."""
        return np.asarray(v, dtype=float) @ _rot_z(-self.yaw).T

    def vec_to_world(self, v: np.ndarray) -> np.ndarray:
        return np.asarray(v, dtype=float) @ _rot_z(self.yaw).T

    def yaw_to_local(self, yaw: np.ndarray | float) -> np.ndarray | float:
        return yaw - self.yaw

    def yaw_to_world(self, yaw: np.ndarray | float) -> np.ndarray | float:
        return yaw + self.yaw


def geo_local_frame(geo: Geo, origin_lla: tuple[float, float, float]) -> LocalFrame:
    """The local frame of a vehicle whose estimator origin is ``origin_lla`` (lat deg, lon deg,
    alt m AMSL), in the world frame anchored by ``geo``."""
    o = lla_to_world(np.array([origin_lla]), geo)[0]
    return LocalFrame((float(o[0]), float(o[1]), float(o[2])), math.radians(geo.heading - 90.0))


def distance_m(a_lla: tuple[float, float, float], b_lla: tuple[float, float, float]) -> float:
    """Straight-line distance between two geodetic points, m (WGS84)."""
    e, n, u = pymap3d.geodetic2enu(b_lla[0], b_lla[1], b_lla[2], a_lla[0], a_lla[1], a_lla[2])
    return float(math.sqrt(e * e + n * n + u * u))
