"""``footprint:``: the sensor's footprint (eq. (15), or the camera footprint), the mission's
and an agent's own."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from covplan.mission.keys import key
from covplan.mission.validate import _V, _join

FOOTPRINT_MODELS = ("paper", "camera")


@dataclass(frozen=True)
class Footprint:
    """The sensor's footprint.

    model: paper (eq. (15): f <= 0, closer to 0 is better) | camera (a smooth footprint of
        the agent's ``camera``, high and flat where a landmark is photographed well: in the
        field of view, in the distance band, at an incidence within max_incidence_deg; see
        the README's model notes).
    D: m, optimal viewing distance (> 0); for camera, the stand-off its attraction pulls to.
    alpha, beta: shape of (15), alpha > beta >= 0. gamma: weight of (15)'s normal-alignment
        term (>= 0). (Unused by camera.)
    transition_deg: deg, camera only: half-width of the smooth edge of the view and incidence
        angles (the footprint's view factor is 1 that far inside the camera's limits, 1/2 on
        them, 0 that far outside).
    transition: m, camera only: the same for the distance band; None = 0.1 D.
    attraction: camera only, dimensionless (> 0): weight of the pull towards landmarks out
        of view (it acts only on landmarks out of view, so it never outweighs one in view).
    """

    D: float = key("m, optimal viewing distance (camera: the stand-off the attraction pulls to)",
                   2.5, gt=0)
    alpha: float = key("shape of the footprint (15); alpha > beta", 0.515, gt=0)
    beta: float = key("shape of the footprint (15); below alpha", 0.485, ge=0)
    gamma: float = key("weight of the normal-alignment term", 1.0, ge=0)
    model: str = key("paper: eq. (15); camera: the camera footprint of the agent's camera "
                     "(README: model notes)", "paper", enum=FOOTPRINT_MODELS)
    transition_deg: float = key("deg, camera footprint: half-width of the smooth edge of the "
                                "view and incidence angles", 3.0, gt=0, le=30)
    transition: float | None = key("m, camera footprint: half-width of the distance band's "
                                   "smooth edge (null: 0.1 D)", None, gt=0)
    attraction: float = key("camera footprint: weight of the pull towards landmarks out of "
                            "view", 0.1, gt=0)

    def transition_m(self) -> float:
        """m, the band's transition half-width."""
        return 0.1 * self.D if self.transition is None else self.transition


FOOTPRINT_KEYS = ("D", "alpha", "beta", "gamma", "model", "transition_deg", "transition",
                  "attraction")


def parse_footprint(v: _V, raw: Any, where: str, base: Footprint) -> Footprint:
    d = v.mapping(raw, where, FOOTPRINT_KEYS)
    model = v.choice(d, "model", where, base.model, FOOTPRINT_MODELS)
    D = v.number(d, "D", where, base.D, lo=0.0, lo_open=True)
    alpha = v.number(d, "alpha", where, base.alpha, lo=0.0, lo_open=True)
    beta = v.number(d, "beta", where, base.beta, lo=0.0)
    gamma = v.number(d, "gamma", where, base.gamma, lo=0.0)
    if not alpha > beta:
        raise v.fail(_join(where, "beta"),
                     f"expected alpha > beta >= 0 so that (15) stays bounded, got alpha={alpha:g}, "
                     f"beta={beta:g}")
    tdeg = v.number(d, "transition_deg", where, base.transition_deg, lo=0.0, lo_open=True,
                    hi=30.0)
    trans = v.number(d, "transition", where, base.transition, lo=0.0, lo_open=True,
                     optional=True)
    attr = v.number(d, "attraction", where, base.attraction, lo=0.0, lo_open=True)
    return Footprint(D, alpha, beta, gamma, model, tdeg, trans, attr)


def check_camera_footprint(v: _V, where: str, fp: Footprint, cam: Any) -> None:
    """A camera footprint needs room for its smooth edges inside the camera's limits: the
    band wider than four transitions, half the field of view and the largest incidence more
    than a transition_deg from 0 and 180 deg. ``where``: the footprint's key path; ``cam``:
    a covplan.mission.camera.Camera (not imported: the sections of one layer do not import
    each other)."""
    if fp.model != "camera":
        return
    near, far = cam.band(fp.D)
    w = fp.transition_m()
    if far - near <= 4 * w:
        raise v.fail(_join(where, "transition"),
                     f"expected the camera's distance band [{near:.4g}, {far:.4g}] m wider than 4 "
                     f"transitions, got transition {w:g} m (lower it, or widen camera.range)")
    for full in (cam.fov_deg,) if cam.fov_v_deg is None else (cam.fov_deg, cam.fov_v_deg):
        half = full / 2
        if not fp.transition_deg < half <= 90 - fp.transition_deg:
            raise v.fail(_join(where, "transition_deg"),
                         f"expected half the field of view ({half:g} deg) between "
                         f"transition_deg and 90 - transition_deg, got transition_deg "
                         f"{fp.transition_deg:g}")
    if not fp.transition_deg < cam.max_incidence_deg:
        raise v.fail(_join(where, "transition_deg"),
                     f"expected transition_deg below camera.max_incidence_deg "
                     f"({cam.max_incidence_deg:g}), got {fp.transition_deg:g}")
    if not math.isfinite(far):
        raise v.fail(_join(where, "model"), "expected a camera with a far limit")
