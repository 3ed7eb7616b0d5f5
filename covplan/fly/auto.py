"""``covplan fly --auto``: fly the missions already uploaded to the vehicles, not a stream.

Per vehicle, in parallel: wait for its heartbeat, download its mission (it must have one),
then PX4: a mission whose heights are AMSL (``export.px4_altitude: ground``) is refused when the
vehicle's ground altitude moved by more than ``fly.ground_tolerance`` since the upload;
MISSION mode (custom main 4, sub 4), and when every vehicle is ready, arm: PX4 flies
its mission when armed in MISSION. ArduPilot Copter: GUIDED, and when every vehicle is ready,
arm (ArduPilot does not arm in AUTO), AUTO (mode 3), MAV_CMD_MISSION_START. The autopilot
flies the mission on its own; we follow MISSION_CURRENT / MISSION_ITEM_REACHED and log the
measured poses against the smoothed references on the common clock (informative only: a
mission follows waypoints at a speed, not that clock, so no tracking-error abort). The final
pose is where the vehicle held its last waypoint: the per-axis median of its measured position
(LOCAL_POSITION_NED, the autopilot's own estimate: the only position covplan has) over the
second half of that waypoint's hold (:func:`final_pose`), which ends when the autopilot
reports the item reached or makes the next one current; the final error is that pose's
distance from the last reference. The flight's supervisor (covplan.fly.supervisor) still sends
everybody to ``on_abort`` on a lost vehicle, a mode taken away, a refusal or Ctrl-C.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly.fly import Flight
from covplan.fly.mission_protocol import MissionClient, MissionError, vehicle_ground
from covplan.fly.options import Abort, FlightError, FlyOptions
from covplan.fly.pilot import Pilot
from covplan.fly.state import VehicleRun
from covplan.io import mavitems as mi

MAV = mv.MAV
MISSION_CURRENT_HZ = 2.0  # asked of ArduPilot, which streams it only when asked
MISSION_TIMEOUT = 900.0  # s, the longest a mission may take before we give up waiting


SETTLED_SHARE = 0.5  # the share of the final hold, at its end, that the final pose is taken over


def final_pose(t: np.ndarray, pos: np.ndarray, t_end: float, hold: float) -> np.ndarray | None:
    """Where a vehicle held its final waypoint: the per-axis median of ``pos`` (shape (n, 3),
    m, world ENU) over the samples whose time ``t`` (shape (n,), s, any one clock) is within
    the hold's settled end, ``t_end - SETTLED_SHARE * hold <= t <= t_end``; for a hold of 0 s
    (or no sample in it) the last sample at or before ``t_end``; None without one.

    Both autopilots report a waypoint reached when its hold is over, not on arrival: PX4
    counts the hold (param 1) from the moment the vehicle comes within the item's acceptance
    radius (param 2), within NAV_MC_ALT_RAD in height and at its heading
    (navigator/mission_block.cpp:373-427), and only then returns "reached" (:505), publishes
    seq_reached and goes on to the next item (mission_base.cpp:336-346, :585-590,
    mavlink_mission.cpp:524-531); ArduCopter reports it once the delay is over
    (mode_auto.cpp:2230-2254). So the hold is the ``hold`` s before the report. Its first part
    is still the arrival: PX4 starts it 0.3 m out (the exported radius) while its own smoothed
    setpoint still creeps in (low-noise SIH: trajectory_setpoint 0.24 m from the waypoint when
    the hold began, 0.01 m at its end), hence only the hold's last ``SETTLED_SHARE``. A median,
    not the last sample: an estimate that wanders about the hold point (PX4 on stock SIH:
    0.15-0.8 m, from its EKF's velocity error) is judged by where it held, not by the one
    instant the next item began."""
    t = np.asarray(t, dtype=float)
    pos = np.asarray(pos, dtype=float).reshape(-1, 3)
    before = t <= t_end
    if not before.any():
        return None
    inside = before & (t >= t_end - SETTLED_SHARE * hold)
    if hold <= 0 or not inside.any():
        return pos[np.flatnonzero(before)[-1]].copy()
    return np.median(pos[inside], axis=0)


class AutoPilot(Pilot):
    """A pilot that starts the vehicle's uploaded mission instead of streaming setpoints."""

    def _fly(self, run: VehicleRun) -> None:
        o = self.opt
        link = run.link
        self.prep.prepare(run, o.ready_timeout)  # telemetry, estimator, frame (as Flight does)
        if link.autopilot == "ardupilot":
            self._ask_mission_current(run)
        run.prepared = True
        self._wait_fleet()  # nobody arms before every vehicle is prepared, or if one is refused
        run.gimbal = "none"  # the mission's own gimbal items aim the camera, not a stream
        client = MissionClient(link, o.gcs_sysid)
        try:
            items = client.download(mi.MISSION_TYPE_MISSION)
        except MissionError as exc:
            raise FlightError(str(exc)) from None
        px4 = link.autopilot == "px4"
        first = 0 if px4 else 1  # ArduPilot's seq 0 is home
        navs = [k for k in range(first, len(items)) if items[k].command in mi.NAV_COMMANDS]
        if not navs:
            raise FlightError(f"vehicle '{run.name}': has no mission (upload one with `covplan "
                              "upload`)")
        waypoints = [k for k in navs if items[k].command == mi.NAV_WAYPOINT]
        hold_seq = waypoints[-1] if waypoints else navs[-1]
        hold = float(items[hold_seq].params[0]) if waypoints else 0.0
        self._check_ground(run, items[hold_seq])
        ends_on_ground = any(items[k].command in (mi.NAV_LAND, mi.NAV_RETURN_TO_LAUNCH)
                             for k in navs if k > hold_seq)
        deadline = time.monotonic() + o.arm_timeout
        run.phase = "arming"
        self._set_mode(run, "MISSION" if px4 else "GUIDED", deadline)
        run.phase = "ready"
        while not self.fleet.go.is_set():
            if self.fleet.abort.is_set():
                raise Abort()
            time.sleep(0.01)
        deadline = time.monotonic() + o.arm_timeout
        self._command(run, MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arming", deadline)
        run.status = "flying"
        if not px4:
            self._set_mode(run, "AUTO", deadline)
            self._command(run, mi.MISSION_START, (0.0, 0.0), "mission start", deadline)
        run.expect_mode = "MISSION" if px4 else "AUTO"
        run.phase = "stream"  # logged against the references, as a stream would be

        flown = [False]
        # (monotonic s, world ENU m): the measured positions of the last hold + 1 s
        samples: collections.deque[tuple[float, np.ndarray]] = collections.deque()
        ends = [math.nan]  # monotonic s: when the final hold ended

        def past_hold() -> bool:
            flown[0] = flown[0] or link.landed_state == MAV.MAV_LANDED_STATE_IN_AIR
            now = time.monotonic()
            meas = run.position_enu()
            if meas is not None:
                samples.append((now, meas))
                while samples[0][0] < now - hold - 1.0:
                    samples.popleft()
            # the final hold is over once the autopilot reports its item reached (both do so
            # at the end of the hold: see final_pose) or makes a later item current
            if hold_seq in client.reached_at or client.current > hold_seq:
                ends[0] = min(client.reached_at.get(hold_seq, now), now)
                return True
            if flown[0] and link.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND \
                    and not link.armed:
                # down before its final pose (PX4's land detector, a failsafe, a pilot): the
                # mission did not complete, whatever the autopilot's mode still says
                raise FlightError(f"vehicle '{run.name}' landed and disarmed at item "
                                  f"{client.current}, before its final hold (item {hold_seq})"
                                  f"{run.texts()}")
            return False
        self._wait(past_hold, MISSION_TIMEOUT,
                   f"the mission past its final hold (item {hold_seq})", run)
        if samples:
            ts = np.array([s[0] for s in samples])
            pose = final_pose(ts, np.array([s[1] for s in samples]), ends[0], hold)
            if pose is not None:
                run.final_error = float(np.linalg.norm(pose - run.ref["pos"][-1]))
        run.phase = "finish"
        run.expect_mode = ""
        run.mode_seen = False
        if ends_on_ground:
            self._wait(lambda: not link.armed, o.finish_timeout + MISSION_TIMEOUT / 10,
                       "landing and disarm", run)
        run.status = "completed"
        run.phase = "done"


    def _ask_mission_current(self, run: VehicleRun) -> None:
        """ArduCopter sends MISSION_CURRENT only as part of its EXTENDED_STATUS stream group
        (GCS_MAVLink_Parameters.cpp:239-248), whose default rate on a Copter is 0
        (:59-69), and as the answer to MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT
        (GCS_Common.cpp:755-765, :4957); so ask for it as fly asks for its telemetry
        (MAV_CMD_SET_MESSAGE_INTERVAL, GCS_Common.cpp:3159-3213, else REQUEST_DATA_STREAM
        EXTENDED_STATUS)."""
        self.prep.request(run, {mv.MSG_MISSION_CURRENT: MISSION_CURRENT_HZ})

    def _check_ground(self, run: VehicleRun, final: mi.MavItem) -> None:
        """A mission uploaded with AMSL heights (``export.px4_altitude: ground``) was put on the
        vehicle's ground altitude of then: refuse to arm when the vehicle's estimate of it has
        moved by more than ``fly.ground_tolerance`` since (every height would be off by as
        much). The ground of then is the final hold's altitude less its reference height."""
        if final.frame not in (mi.FRAME_GLOBAL, mi.FRAME_GLOBAL_INT):
            return
        then = float(final.z) - float(run.ref["pos"][-1][2])
        try:
            now = vehicle_ground(run.link, timeout=self.opt.connect_timeout)
        except MissionError as exc:
            raise FlightError(str(exc)) from None
        if abs(now - then) > self.opt.ground_tolerance:
            raise FlightError(f"vehicle '{run.name}': its ground altitude is {now:.2f} m AMSL, "
                              f"{now - then:+.2f} m from the {then:.2f} m its mission's heights "
                              f"were uploaded on (fly.ground_tolerance "
                              f"{self.opt.ground_tolerance:g} m): upload again")


class AutoFlight(Flight):
    """A Flight whose pilots start the uploaded missions instead of streaming setpoints."""

    pilot_class = AutoPilot

    def __init__(self, traj: object, connections: dict[str, str], opt: FlyOptions,
                 *args: object, **kwargs: object) -> None:
        """Flight's arguments; the tracking-error abort is off (max_error: infinite)."""
        opt = dataclasses.replace(opt, max_error=math.inf)
        super().__init__(traj, connections, opt, *args, **kwargs)  # type: ignore[arg-type]
