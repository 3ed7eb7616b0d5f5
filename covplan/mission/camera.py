"""``camera:``: a drone's camera (field of view, audit range, gimbal pitch), mission-wide or an agent's."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from covplan.io.files import kind_of
from covplan.mission.keys import key
from covplan.mission.validate import _V, _join


@dataclass(frozen=True)
class Camera:
    """A drone's camera.

    fov_deg: full field of view, degrees (the audit's, and the camera footprint's); in the
        mission a number (a cone) or [h, v] (a rectangular sensor: fov_deg = h, fov_v_deg =
        v, on a level camera's axes, covplan.plan.model.camera_axes).
    range: [min, max] m of the distance band (None = [0.5 D, 1.5 D]).
    gsd_mm, image_px: a required ground sampling distance (mm per pixel) and the image
        width (pixels across fov_deg): the band's far end is lowered to where it is met
        (gsd_mm needs image_px; image_px alone changes nothing).
    max_incidence_deg: the largest angle, deg, between the line of sight and a landmark's
        outward normal (90 = the surface only has to face the camera).
    pitch: (min, max) degrees in [-90, 90] that the camera's pitch can take (a gimbal);
    min == max is a fixed camera (the body yaws, the camera does not pitch); None = the
    view direction is free on the whole sphere (the paper's simulation). Pitch is the angle
    of the view direction above the horizontal (positive up).
    """

    fov_deg: float = key(
        "deg, full field of view of the audit and the camera footprint: a number (a cone) or "
        "[h, v] (a rectangular sensor on a level camera's axes)", 90.0,
        schema={"anyOf": [
            {"type": "number", "exclusiveMinimum": 0, "maximum": 180},
            {"type": "array", "minItems": 2, "maxItems": 2,
             "items": {"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 180}}]})
    range: tuple[float, float] | None = key(
        "[min, max] m, the distance band, 0 <= min < max (null: [0.5 D, 1.5 D])", None,
        schema={"type": "array", "minItems": 2, "maxItems": 2,
                "items": {"type": "number", "minimum": 0}})
    pitch: tuple[float, float] | None = key(
        "deg above the horizontal the camera can look: [min, max] (a gimbal), one number (a fixed "
        "camera) or null (free on the whole sphere)", None,
        schema={"anyOf": [
            {"type": "number", "minimum": -90, "maximum": 90},
            {"type": "array", "minItems": 2, "maxItems": 2,
             "items": {"type": "number", "minimum": -90, "maximum": 90}}]})
    gsd_mm: float | None = key(
        "mm per pixel, a required ground sampling distance (with image_px): the band's far end "
        "becomes gsd image_px / (2 tan(fov / 2)) where that is nearer", None, gt=0)
    image_px: int | None = key("pixels across fov_deg, the image width (with gsd_mm)", None,
                               ge=1)
    max_incidence_deg: float = key(
        "deg, the largest angle between the line of sight and a landmark's outward normal "
        "(90: facing the camera is enough)", 90.0, gt=0, le=90)
    fov_v_deg: float | None = key("deg, the height of a rectangular field of view (fov_deg: "
                                  "[h, v])", None, yaml=False)
    # a ground sampling distance needs the image width
    SCHEMA: ClassVar[dict[str, Any]] = {
        "if": {"properties": {"gsd_mm": {"type": "number"}}, "required": ["gsd_mm"]},
        "then": {"properties": {"image_px": {"type": "integer"}}, "required": ["image_px"]}}

    def band(self, D: float) -> tuple[float, float]:
        """(near, far) m: ``range`` (None = [0.5 D, 1.5 D]) with its far end lowered to
        ``gsd_far`` when a ground sampling distance is required."""
        near, far = self.range if self.range is not None else (0.5 * D, 1.5 * D)
        if self.gsd_mm is not None and self.image_px is not None:
            far = min(far, self.gsd_far())
        return near, far

    def gsd_far(self) -> float:
        """m, the farthest distance at which one pixel covers gsd_mm:
        gsd image_px / (2 tan(fov / 2))."""
        assert self.gsd_mm is not None and self.image_px is not None
        return (self.gsd_mm / 1000.0 * self.image_px
                / (2.0 * math.tan(math.radians(self.fov_deg) / 2)))

    def pitch_rad(self) -> tuple[float, float]:
        """(min, max) pitch in rad; (-pi/2, pi/2) when free."""
        if self.pitch is None:
            return (-math.pi / 2, math.pi / 2)
        return (math.radians(self.pitch[0]), math.radians(self.pitch[1]))


CAMERA_KEYS = ("fov_deg", "range", "pitch", "gsd_mm", "image_px", "max_incidence_deg")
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
    fov_v = base.fov_v_deg
    if isinstance(cam.get("fov_deg"), (list, tuple)):
        fh, fv = v.vector(cam["fov_deg"], _join(where, "fov_deg"), 2)
        if not (0 < fh < 180 and 0 < fv < 180):
            raise v.fail(_join(where, "fov_deg"),
                         f"expected [h, v] degrees each in (0, 180), got [{fh:g}, {fv:g}]")
        fov, fov_v = fh, fv
    else:
        fov = v.number(cam, "fov_deg", where, base.fov_deg, lo=0.0, lo_open=True, hi=180.0)
        if "fov_deg" in cam:
            fov_v = None
    gsd = v.number(cam, "gsd_mm", where, base.gsd_mm, lo=0.0, lo_open=True, optional=True)
    px = v.number(cam, "image_px", where, base.image_px, lo=1, integer=True, optional=True)
    if gsd is not None and px is None:
        raise v.fail(_join(where, "image_px"),
                     "expected image_px with gsd_mm (the far limit needs the image width)")
    if gsd is not None and fov >= 180.0:
        raise v.fail(_join(where, "fov_deg"), "expected a field of view below 180 deg with gsd_mm")
    inc = v.number(cam, "max_incidence_deg", where, base.max_incidence_deg, lo=0.0,
                   lo_open=True, hi=90.0)
    out = Camera(fov, crange, pitch, gsd, px, inc, fov_v)
    if gsd is not None and crange is not None and out.gsd_far() <= crange[0]:
        raise v.fail(_join(where, "gsd_mm"),
                     f"expected a ground sampling distance reached beyond range min "
                     f"({crange[0]:g} m), got one reached only within {out.gsd_far():.3g} m")
    return out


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
