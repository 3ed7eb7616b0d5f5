"""``camera:``: a drone's camera (field of view, audit range, gimbal pitch), mission-wide or an agent's."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from covplan.io.files import kind_of
from covplan.mission.keys import key
from covplan.mission.validate import _V, _join


@dataclass(frozen=True)
class Camera:
    """A drone's camera.

    fov_deg: full field of view, degrees (audits). range: [min, max] m of the audit's
    distance band (None = [0.5 D, 1.5 D]).
    pitch: (min, max) degrees in [-90, 90] that the camera's pitch can take (a gimbal);
    min == max is a fixed camera (the body yaws, the camera does not pitch); None = the
    view direction is free on the whole sphere (the paper's simulation). Pitch is the angle
    of the view direction above the horizontal (positive up).
    """

    fov_deg: float = key("deg, full field of view (audits)", 90.0, gt=0, le=180)
    range: tuple[float, float] | None = key(
        "[min, max] m, the audit's distance band, 0 <= min < max (null: [0.5 D, 1.5 D])", None,
        schema={"type": "array", "minItems": 2, "maxItems": 2,
                "items": {"type": "number", "minimum": 0}})
    pitch: tuple[float, float] | None = key(
        "deg above the horizontal the camera can look: [min, max] (a gimbal), one number (a fixed "
        "camera) or null (free on the whole sphere)", None,
        schema={"anyOf": [
            {"type": "number", "minimum": -90, "maximum": 90},
            {"type": "array", "minItems": 2, "maxItems": 2,
             "items": {"type": "number", "minimum": -90, "maximum": 90}}]})

    def pitch_rad(self) -> tuple[float, float]:
        """(min, max) pitch in rad; (-pi/2, pi/2) when free."""
        if self.pitch is None:
            return (-math.pi / 2, math.pi / 2)
        return (math.radians(self.pitch[0]), math.radians(self.pitch[1]))


CAMERA_KEYS = ("fov_deg", "range", "pitch")
PITCH_TOL_DEG = 0.01  # a fixed camera's start direction must have its pitch within this


def parse_camera(v: _V, raw: Any, where: str, base: Camera) -> Camera:
    """A camera mapping merged over ``base`` (the mission's camera for an agent's)."""
    cam = v.mapping(raw, where, CAMERA_KEYS)
    crange = base.range
    if cam.get("range") is not None:
        r = v.vector(cam["range"], _join(where, "range"), 2)
        if not 0 <= r[0] < r[1]:
            raise v.fail(_join(where, "range"), f"expected 0 <= min < max, got {list(r)}")
        crange = (r[0], r[1])
    pitch = base.pitch
    if "pitch" in cam:
        w = _join(where, "pitch")
        pr = cam["pitch"]
        if pr is None:
            pitch = None
        else:
            if isinstance(pr, (int, float)) and not isinstance(pr, bool):
                lo = hi = v.number(cam, "pitch", where, None, lo=-90.0, hi=90.0)
            elif isinstance(pr, (list, tuple)):
                lo, hi = v.vector(pr, w, 2)
            else:
                raise v.fail(w, f"expected a pitch in degrees or [min, max] degrees, got "
                             f"{kind_of(pr)}")
            if not -90.0 <= lo <= hi <= 90.0:
                raise v.fail(w, f"expected -90 <= min <= max <= 90 degrees, got "
                             f"[{lo:g}, {hi:g}]")
            pitch = (lo, hi)
    fov = v.number(cam, "fov_deg", where, base.fov_deg, lo=0.0, lo_open=True, hi=180.0)
    return Camera(fov, crange, pitch)


def _check_start_pitch(v: _V, where: str, name: str, direction: np.ndarray,
                       cam: Camera) -> None:
    if cam.pitch is None:
        return
    lo, hi = cam.pitch
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, float(direction[2])))))
    if lo - PITCH_TOL_DEG <= pitch <= hi + PITCH_TOL_DEG:
        return
    if lo == hi:
        h = math.hypot(direction[0], direction[1])
        yaw = math.atan2(direction[1], direction[0]) if h > 1e-9 else 0.0
        want = [round(math.cos(math.radians(lo)) * math.cos(yaw), 4),
                round(math.cos(math.radians(lo)) * math.sin(yaw), 4),
                round(math.sin(math.radians(lo)), 4)]
        raise v.fail(_join(where, "direction"),
                     f"agent '{name}' has a fixed camera at pitch {lo:g} deg but starts looking "
                     f"at pitch {pitch:.3g} deg; expected a direction at pitch {lo:g} deg, e.g. "
                     f"{want} (same heading)")
    raise v.fail(_join(where, "direction"),
                 f"agent '{name}' starts looking at pitch {pitch:.3g} deg, outside its camera's "
                 f"pitch limits [{lo:g}, {hi:g}] deg")
