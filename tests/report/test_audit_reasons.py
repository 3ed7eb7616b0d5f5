"""The audit says why a landmark is unseen: each counted once, under its first failing test."""

from __future__ import annotations

import numpy as np

from covplan.mission import Camera as MissionCamera
from covplan.report.audit import REASONS, audit_camera, seen_mask, unseen_reasons


def test_each_unseen_landmark_has_its_first_failing_reason():
    cam = audit_camera(MissionCamera(fov_deg=60, max_incidence_deg=60), D=4.0)  # band [2, 6]
    assert (cam.range_min, cam.range_max, cam.max_incidence_deg) == (2.0, 6.0, 60.0)
    p, u = np.zeros(3), np.array([1.0, 0, 0])
    back = np.array([-1.0, 0, 0])  # outward normal facing the camera at +x landmarks
    LP = np.array([[4.0, 0, 0],      # seen
                   [-4.0, 0, 0],     # behind the camera: out of view (and facing away)
                   [1.0, 0, 0],      # too near
                   [9.0, 0, 0],      # too far
                   [4.0, 0, 0],      # facing away
                   [4.0, 0, 0],      # incidence 70 deg > 60
                   [4.0, 3.0, 0]])   # 36.9 deg off the axis > 30: out of view
    s70 = np.array([-np.cos(np.radians(70)), np.sin(np.radians(70)), 0])
    LN = np.array([back, back, back, back, -back, s70, back])
    seen, why = seen_mask(p, u, LP, LN, cam, None, 0.05)
    assert seen.tolist() == [True, False, False, False, False, False, False]
    counts = unseen_reasons(seen, why)
    assert list(counts) == list(REASONS)
    assert counts == {"out_of_view": 2, "too_near": 1, "too_far": 1, "facing_away": 2,
                      "occluded": 0}
    mine = np.array([True, True, False, False, False, False, False])
    assert unseen_reasons(seen, why, mine) == {"out_of_view": 1, "too_near": 0, "too_far": 0,
                                               "facing_away": 0, "occluded": 0}
    # facing only (the default) keeps the old rule: the 70-degree landmark is seen
    seen90, _ = seen_mask(p, u, LP, LN, audit_camera(MissionCamera(fov_deg=60), 4.0), None,
                          0.05)
    assert seen90.tolist() == [True, False, False, False, False, True, False]
    # a required ground sampling distance lowers the far end: 3 mm/px over 2000 px, 60 deg
    gsd = audit_camera(MissionCamera(fov_deg=60, gsd_mm=3.0, image_px=2000), 4.0)
    assert abs(gsd.range_max - 3.0 / np.tan(np.radians(30))) < 1e-12  # 5.2 m < 6 m
