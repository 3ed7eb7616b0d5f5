"""ENU <-> NED and heading conversion, pinned by golden values (MODEL-NOTES)."""

from __future__ import annotations

import numpy as np
import pytest

from covplan.fly.frames import (
    enu_to_ned,
    local_ned_to_world,
    ned_to_enu,
    world_to_local_ned,
    wrap_pi,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)

POSITIONS = [  # ENU -> NED
    ((1.0, 2.0, 3.0), (2.0, 1.0, -3.0)),
    ((-4.5, 0.0, 10.0), (0.0, -4.5, -10.0)),
    ((0.0, -7.25, -1.0), (-7.25, 0.0, 1.0)),
]
YAWS = [  # ENU heading (from +x towards +y) -> NED heading (from north towards east)
    (0.0, np.pi / 2),          # facing east
    (np.pi / 2, 0.0),          # facing north
    (np.pi, -np.pi / 2),       # facing west
    (-np.pi / 2, np.pi),       # facing south: wrapped to (-pi, pi], so +pi
    (np.pi / 4, np.pi / 4),    # north-east
    (3 * np.pi / 4, -np.pi / 4),
    (7.0, np.pi / 2 - 7.0 + 2 * np.pi),
]


@pytest.mark.parametrize("enu,ned", POSITIONS)
def test_positions(enu, ned):
    np.testing.assert_allclose(enu_to_ned(np.array(enu)), ned)
    np.testing.assert_allclose(ned_to_enu(np.array(ned)), enu)


@pytest.mark.parametrize("enu,ned", YAWS)
def test_yaws(enu, ned):
    assert yaw_enu_to_ned(enu) == pytest.approx(ned, abs=1e-12)
    assert -np.pi < yaw_enu_to_ned(enu) <= np.pi
    assert wrap_pi(yaw_ned_to_enu(ned) - enu) == pytest.approx(0.0, abs=1e-12)


def test_local_frames_with_an_origin():
    origin = np.array([10.0, -5.0, 0.5])
    p = np.array([12.0, -4.0, 3.5])
    local = world_to_local_ned(p, origin)
    np.testing.assert_allclose(local, [1.0, 2.0, -3.0])
    np.testing.assert_allclose(local_ned_to_world(local, origin), p)
    np.testing.assert_allclose(enu_to_ned(np.array([[1.0, 2, 3], [4, 5, 6]])),
                               [[2, 1, -3], [5, 4, -6]])
