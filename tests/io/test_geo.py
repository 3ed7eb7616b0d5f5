"""Geo-referencing: the world frame on Earth and vehicles' local frames in it (pymap3d, WGS84)."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from covplan.io.geo import Geo, LocalFrame, distance_m, geo_local_frame, lla_to_world, world_to_lla

ZURICH = Geo(47.3769, 8.5417, 408.0)


def test_default_heading_is_enu():
    lla = world_to_lla(np.array([[100.0, 0.0, 0.0], [0.0, 100.0, 0.0], [0.0, 0.0, 10.0]]), ZURICH)
    assert lla[0, 1] > ZURICH.lon and abs(lla[0, 0] - ZURICH.lat) < 1e-6  # +x is east
    assert lla[1, 0] > ZURICH.lat and abs(lla[1, 1] - ZURICH.lon) < 1e-6  # +y is north
    assert lla[2, 2] == pytest.approx(418.0, abs=1e-6)
    # 100 m east at 47.38 N is about 100 / (R cos(lat)) rad of longitude
    dlon = math.radians(lla[0, 1] - ZURICH.lon) * 6378137.0 * math.cos(math.radians(ZURICH.lat))
    assert dlon == pytest.approx(100.0, rel=5e-3)


def test_heading_turns_the_world_axes():
    north_up = Geo(ZURICH.lat, ZURICH.lon, ZURICH.alt, heading=0.0)  # +x is north
    lla = world_to_lla(np.array([[50.0, 0.0, 0.0], [0.0, 50.0, 0.0]]), north_up)
    assert lla[0, 0] > ZURICH.lat and abs(lla[0, 1] - ZURICH.lon) < 1e-7
    assert lla[1, 1] < ZURICH.lon  # +y is 90 deg left of north: west


@settings(max_examples=40, deadline=None)
@given(st.floats(-60, 60), st.floats(-179, 179), st.floats(0, 359.9),
       st.lists(st.floats(-500, 500), min_size=3, max_size=3))
def test_world_lla_round_trip(lat, lon, heading, p):
    geo = Geo(lat, lon, 100.0, heading)
    back = lla_to_world(world_to_lla(np.array([p]), geo), geo)
    assert np.allclose(back[0], p, atol=1e-6)


def test_local_frame_of_a_vehicle_booted_elsewhere_matches_the_exact_conversion():
    geo = Geo(ZURICH.lat, ZURICH.lon, ZURICH.alt, heading=30.0)
    # the vehicle's EKF origin: 40 m from the world origin, 2 m higher
    origin_lla = tuple(world_to_lla(np.array([[25.0, -31.0, 2.0]]), geo)[0])
    frame = geo_local_frame(geo, origin_lla)
    pts = np.array([[0.0, 0.0, 0.0], [80.0, 60.0, 12.0], [-120.0, 40.0, 5.0]])
    lla = world_to_lla(pts, geo)
    exact = np.column_stack(pymap3d.geodetic2enu(lla[:, 0], lla[:, 1], lla[:, 2], *origin_lla))
    assert np.abs(frame.to_local(pts) - exact).max() < 2e-3  # m, over a 150 m site
    assert np.allclose(frame.to_world(frame.to_local(pts)), pts)
    # a world heading along +x is 90 - 30 = 60 deg in ENU
    assert frame.yaw_to_local(0.0) == pytest.approx(math.radians(60.0))
    assert np.allclose(frame.vec_to_local(np.array([1.0, 0.0, 0.0])),
                       [math.cos(math.radians(60)), math.sin(math.radians(60)), 0.0])


def test_offset_frame_is_a_translation():
    f = LocalFrame((1.0, 2.0, 0.5))
    assert np.allclose(f.to_local(np.array([1.0, 2.0, 0.5])), 0.0)
    assert f.yaw_to_world(0.3) == pytest.approx(0.3)


def test_distance():
    a = (ZURICH.lat, ZURICH.lon, 400.0)
    b = tuple(world_to_lla(np.array([[30.0, 40.0, 0.0]]), Geo(*a))[0])
    assert distance_m(a, b) == pytest.approx(50.0, abs=1e-3)
