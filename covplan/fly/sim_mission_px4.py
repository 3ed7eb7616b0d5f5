"""The built-in fleet's PX4 navigator beside its mission (a mixin of
:class:`covplan.fly.sim_mission.SimMission`, cut out of it to keep the class small): the
heading alignment in flight, the home altitude correction after takeoff and the altitude
fence, as PX4 02e73e3b6f has them (source lines at each)."""
from __future__ import annotations

from typing import Any

from covplan.io import mavitems as mi

HOME_CORRECTION_WINDOW = 120.0  # s after takeoff (HomePosition.hpp:58)
RELATIVE = (mi.FRAME_GLOBAL_RELATIVE_ALT, mi.FRAME_GLOBAL_RELATIVE_ALT_INT)
MAG_ALIGN_HEIGHT = 1.5  # m above the ground: PX4's in-flight heading alignment (mag_control.cpp)
NAV_MC_ALT_RAD = 0.8  # m, PX4's default multicopter altitude acceptance (navigator_params.c)


class Px4Navigator:
    """Needs from its host: ``v`` (the vehicle), ``px4``, ``opt`` (home_jumps), ``params``,
    ``leg`` (the active leg: its item, a, b) and ``yaw_t`` (the heading asked for)."""

    v: Any
    px4: bool
    opt: Any
    params: dict[str, float]
    leg: dict[str, Any] | None
    yaw_t: float | None

    def _px4_state(self) -> None:
        self.takeoff_t: float | None = None  # when it left the ground (the home correction)
        self.home_z0 = 0.0  # NED z of home at takeoff
        self.jumps_done = 0
        self.fence_breached = False
        self.aligned_at: float | None = None  # when its heading was aligned in flight

    def _yaw(self) -> float | None:
        """The heading the mission asks for now: PX4 flies it only with a heading good for
        control (FlightTaskAuto.cpp:470-477), 1 s after its in-flight alignment above 1.5 m
        (ekf.h:247-256, mag_control.cpp:370-386); before, it keeps the heading it has."""
        if self.px4 and (self.aligned_at is None or self.v.now() - self.aligned_at < 1.0):
            return None
        return self.yaw_t

    def _home_and_fence(self) -> None:
        """PX4's heading alignment in flight, its home altitude correction after takeoff and
        its altitude fence."""
        v = self.v
        if not v.armed:
            self.takeoff_t, self.jumps_done, self.fence_breached = None, 0, False
            self.aligned_at = None
            return
        t = v.now()
        if self.aligned_at is None and -float(v.p[2]) > MAG_ALIGN_HEIGHT:
            self.aligned_at = t
            v.note("heading aligned in flight")
        if self.takeoff_t is None:
            if v.landed:
                return
            self.takeoff_t, self.home_z0 = t, float(v.home[2])
        since = t - self.takeoff_t
        jumps = self.opt.home_jumps
        while self.jumps_done < len(jumps) and jumps[self.jumps_done][0] <= since:
            if since < HOME_CORRECTION_WINDOW:
                moved = self.home_z0 - jumps[self.jumps_done][1] - float(v.home[2])
                v.home[2] += moved
                v.note(f"home altitude {jumps[self.jumps_done][1]:+g} m")
                leg = self.leg
                if leg is not None and leg["item"].frame in RELATIVE:
                    # the current setpoint follows a relative item's new altitude
                    # (MissionBase::updateMissionAltAfterHomeChanged, mission_base.cpp:1460-1484)
                    leg["a"][2] += moved
                    leg["b"][2] += moved
            self.jumps_done += 1
        limit = float(self.params.get("GF_MAX_VER_DIST", 0.0))
        above = float(v.home[2] - v.p[2])
        if limit > 0 and above >= limit and not self.fence_breached:
            self.fence_breached = True
            v.statustext("Geofence: exceeding maximum altitude above Home")
            v.enter("LOITER")  # GF_ACTION 2: Hold
        elif above < limit:
            self.fence_breached = False
