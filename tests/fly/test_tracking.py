"""Tracking on PX4: what the stream feeds forward (covplan.fly.stream) against the built-in
PX4 flavour's controller (covplan.fly.sim_vehicle: PX4's PositionControl on SIH's airframe,
first-order drag included), driven step by step without a link."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from covplan.fly.sim_vehicle import PX4_PARAMS, SimOptions, SimVehicle
from covplan.fly.stream import (
    FeedForward,
    PositionClock,
    feed_forward,
    feed_forward_of,
    rejoin,
    rejoin_time,
)


def trapezoid(t: float, speed: float = 0.5, accel: float = 1.0, span: float = 6.0) -> tuple[
        float, float, float]:
    """Position (m), velocity (m/s), acceleration (m/s^2) along a line at time t (s): from
    rest to ``speed`` at ``accel``, on, and back to rest at ``span``."""
    ta = speed / accel
    length = speed * (span - ta)
    if t <= 0:
        return 0.0, 0.0, 0.0
    if t < ta:
        return 0.5 * accel * t * t, accel * t, accel
    if t < span - ta:
        return 0.5 * accel * ta * ta + speed * (t - ta), speed, 0.0
    if t < span:
        r = span - t
        return length - 0.5 * accel * r * r, accel * r, -accel
    return length, 0.0, 0.0


def line_error(ff: FeedForward, dt: float = 0.01, params: tuple = (),
               lag: float = 0.08) -> tuple[float, float, float]:
    """The built-in PX4 vehicle in OFFBOARD following :func:`trapezoid` along +x (NED north),
    position, velocity and the acceleration through ``ff`` (ff.lead ahead) fed forward, for
    9 s: the largest along-track error (m), the error 3 s after the references stopped and
    the largest error from the start of the deceleration on."""
    v = SimVehicle("t", 1, "127.0.0.1:9", SimOptions(params=params, lag=lag))
    try:
        v.armed, v.mode = True, "OFFBOARD"
        v.p[:] = (0.0, 0.0, -1.5)
        errors = []
        for k in range(int(9.0 / dt)):
            x, vx, _ = trapezoid(k * dt)
            _, vx_l, ax_l = trapezoid(k * dt + ff.lead)
            with v.lock:
                v.sp_pos = np.array([x, 0.0, -1.5])
                v.sp_vel = np.array([vx, 0.0, 0.0])
                v.sp_acc = feed_forward(np.array([vx_l, 0.0, 0.0]), np.array([ax_l, 0.0, 0.0]),
                                        ff)
                v.sp_yaw, v.sp_time = 0.0, v.now()
            v.step(dt)
            errors.append(x - v.p[0])
        e = np.abs(errors)
        return float(e.max()), float(np.linalg.norm(v.p - v.sp_pos)), float(e[550:].max())
    finally:
        v.conn.close()


def test_the_built_in_px4_trails_as_sih_does_and_the_drag_fed_forward_removes_it():
    # SIH's drag (SIH_KDV 1 N/(m/s), SIH_MASS 1 kg) at 0.5 m/s is 0.5 m/s^2 that only the
    # velocity integrator takes up (over ~5 s): ~0.2 m behind, and as far ahead once stopped,
    # as PX4 SITL SIH was (issue 27)
    lag, final, _ = line_error(FeedForward())
    assert 0.15 < lag < 0.3 and final > 0.1, (lag, final)
    ff = feed_forward_of("px4", PX4_PARAMS, None)
    assert ff == FeedForward(1.0, 0.2, 0.0)
    lag_ff, final_ff, _ = line_error(ff)
    assert lag_ff < 0.03 and final_ff < 0.01, (lag_ff, final_ff)
    # the D gain alone does not do it; the drag alone nearly does
    assert line_error(FeedForward(0.0, 0.2, 0.0))[0] > 0.15
    assert lag_ff < line_error(FeedForward(1.0, 0.0, 0.0))[0] < 0.06
    # an airframe without SIH's parameters: the drag is the option's, else none
    assert feed_forward_of("px4", {"MPC_XY_VEL_D_ACC": 0.2}, None) == FeedForward(0.0, 0.2, 0.0)
    assert feed_forward_of("px4", {}, 0.7) == FeedForward(0.7, 0.0, 0.0)
    assert feed_forward_of("ardupilot", PX4_PARAMS, None) == FeedForward()
    # PX4's attitude loop (SIH: MC_ROLL_P = MC_PITCH_P = 4): the acceleration 0.25 s ahead;
    # with the built-in vehicle's attitude 0.25 s late too, the lead halves the error of the
    # deceleration and the stop (where the acceleration changes while it moves; the first
    # acceleration from rest cannot be led)
    assert feed_forward_of("px4", {"MC_ROLL_P": 4.0, "MC_PITCH_P": 4.0}, None).lead == 0.25
    late, _, late_stop = line_error(ff, lag=0.25)
    sim = SimVehicle("t", 1, "127.0.0.1:9", SimOptions(lag=0.25))
    sim.conn.close()
    assert sim.params["MC_ROLL_P"] == 4.0
    ff_lead = feed_forward_of("px4", sim.params, None)
    assert ff_lead == FeedForward(1.0, 0.2, 0.0, 0.25)
    led, _, led_stop = line_error(ff_lead, lag=0.25)
    assert led_stop < 0.6 * late_stop and led < 0.1, (led, late, led_stop, late_stop)
    # twice the drag: more lag without it, none with it
    lag2, _, _ = line_error(FeedForward(), params=(("SIH_KDV", 2.0),))
    assert lag2 > 1.5 * lag, (lag2, lag)
    ff2 = feed_forward_of("px4", {**PX4_PARAMS, "SIH_KDV": 2.0}, None)
    assert line_error(ff2, params=(("SIH_KDV", 2.0),))[0] < 0.03


def test_feed_forward_scales_the_acceleration_by_the_d_gain_and_adds_the_drag():
    ff = FeedForward(drag=0.5, kd_xy=0.2, kd_z=0.1)
    out = feed_forward(np.array([1.0, -2.0, 0.4]), np.array([1.0, 1.0, 1.0]), ff)
    assert np.allclose(out, [1.2 + 0.5, 1.2 - 1.0, 1.1 + 0.2])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-0.6, 0.6), min_size=3, max_size=3),
       st.floats(0.2, 3.0), st.floats(0.2, 3.0))
def test_a_rejoin_starts_at_the_offset_ends_on_the_references_and_is_consistent(off, shortest,
                                                                                 accel):
    off = np.array(off)
    dur = rejoin_time(off, shortest, accel)
    assert dur >= shortest
    dp, dv, da = rejoin(off, 0.0, dur)
    assert np.allclose(dp, off) and np.allclose(dv, 0) and np.allclose(da, 0)
    for s in (dur, dur + 1.0):
        assert all(np.allclose(x, 0) for x in rejoin(off, s, dur))
    ts = np.linspace(0, dur, 401)
    P, V, A = (np.array([rejoin(off, t, dur)[i] for t in ts]) for i in range(3))
    h = ts[1] - ts[0]
    assert np.allclose(np.gradient(P, h, axis=0), V, atol=1e-3 * (1 + np.abs(off).max()))
    assert np.allclose(np.gradient(V, h, axis=0)[2:-2], A[2:-2],
                       atol=1e-2 * (1 + np.abs(off).max()))
    assert np.linalg.norm(A, axis=1).max() <= accel * (1 + 1e-3) + 1e-9
    speeds = np.linalg.norm(V, axis=1)
    assert speeds.max() <= 1.875 * np.linalg.norm(off) / dur + 1e-9
    assert math.isclose(float(np.linalg.norm(P[-1])), 0.0, abs_tol=1e-9)


class _Pos:
    """A LOCAL_POSITION_NED as the link hands it to its listeners."""

    def __init__(self, boot_ms: int, x: float) -> None:
        self.time_boot_ms, self.x, self.y, self.z = boot_ms, x, 0.0, -1.0

    def get_type(self) -> str:
        return "LOCAL_POSITION_NED"


def test_positions_are_timed_by_the_vehicle_clock_through_the_least_delayed_message():
    c = PositionClock()
    c.feed(_Pos(1000, 0.0), now=50.030)  # 30 ms late
    assert c.sample is not None and abs(c.sample[0] - 50.030) < 1e-9
    c.feed(_Pos(1020, 0.1), now=50.025)  # 10 ms less late: the offset is 49.005 s from now on
    c.feed(_Pos(1040, 0.2), now=50.300)  # 255 ms late (a stalled receiver): measured at 50.045
    assert abs(c.sample[0] - 50.045) < 1e-9 and c.sample[1][0] == 0.2
    c.feed(_Pos(1040, 0.3), now=50.310)  # a clock that does not advance: its receive time
    assert abs(c.sample[0] - 50.310) < 1e-9
    c.feed(_Pos(10, 0.4), now=60.0)  # the vehicle rebooted: a new offset
    assert abs(c.sample[0] - 60.0) < 1e-9
    c.feed(object.__new__(type("Att", (), {"get_type": lambda self: "ATTITUDE"})))
    assert c.sample[1][0] == 0.4


def test_the_drag_and_the_stall_thresholds_are_mission_keys(tmp_path):
    """fly.drag (the fleet's), fly.vehicles.NAME.drag (its own, which wins), fly.stall_time
    and fly.silence_abort reach the flight's options and the feed-forward."""
    import yaml

    from covplan.fly.options import FlyOptions
    from covplan.fly.state import VehicleRun
    from covplan.fly.stream import drag_of
    from covplan.mission import load_mission

    raw = {"agents": [{"name": "a", "position": [0, 0, 1]}, {"name": "b", "position": [3, 0, 1]}],
           "fly": {"drag": 0.4, "stall_time": 0.3, "silence_abort": 6,
                   "vehicles": {"a": {"connection": "udpin:127.0.0.1:14540", "drag": 1.2},
                                "b": {"connection": "udpin:127.0.0.1:14541"}}}}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(raw))
    m = load_mission(tmp_path / "m.yaml")
    opt = FlyOptions.from_mission(m.fly)
    assert (opt.drag, opt.stall_time, opt.silence_abort) == (0.4, 0.3, 6.0)
    runs = {n: VehicleRun(n, None, m.fly.vehicles[n], {}) for n in ("a", "b")}  # type: ignore[arg-type]
    assert drag_of(runs["a"], opt.drag) == 1.2 and drag_of(runs["b"], opt.drag) == 0.4
    assert feed_forward_of("px4", PX4_PARAMS, drag_of(runs["a"], opt.drag)).drag == 1.2
    assert FlyOptions().stall_time == 0.5 and FlyOptions().silence_abort == 10.0
    assert FlyOptions().drag is None  # SIH's own from its parameters
