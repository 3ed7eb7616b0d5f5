"""A vehicle's setpoint stream: one thread per vehicle, at ``stream_rate``, for the whole
flight.

Each tick it sends what the vehicle is to do now (``run.target``, set by its pilot, or in the
stream and hold phases the references in force on the common clock), the gimbal's pitch
(at ``gimbal_rate``), a GCS heartbeat and the re-requests of silent telemetry (at 1 Hz), and
logs the references against the measured pose (flight.csv's rows, the tracking error the
supervisor watches). When the flight aborts, a vehicle that was being streamed to gets a hold
where it is now, at the same rate, until its on_abort mode change is acknowledged (the
supervisor's safe action sends them all at once): no autopilot falls into its own
offboard-loss failsafe (PX4's COM_OF_LOSS_T, 1 s by default) before the abort arrives.
"""

from __future__ import annotations

import math
import time

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly.frames import wrap_pi, yaw_ned_to_enu
from covplan.fly.prepare import Preparation
from covplan.fly.state import Fleet, VehicleRun

MAV = mv.MAV
STALE_POSITION = 0.5  # s: a local position older than this is not tracked against


class SetpointStream:
    """The setpoint streams of a fleet: ``run(run)`` is the body of one vehicle's thread."""

    def __init__(self, fleet: Fleet, prep: Preparation) -> None:
        self.fleet = fleet
        self.opt = fleet.opt
        self.prep = prep

    def run(self, run: VehicleRun) -> None:
        dt = 1.0 / self.opt.stream_rate
        k = 0
        nxt = time.monotonic()
        every_s = int(max(1, self.opt.stream_rate))
        gimbal_every = int(max(1, round(self.opt.stream_rate / self.opt.gimbal_rate)))
        while run.phase not in ("done", "aborted") and not self.fleet.closing.is_set():
            if time.monotonic() - nxt > self.opt.stall_time and self.fleet.go.is_set():
                self._wait_clock()  # covplan stalled: the supervisor stops the common clock
            if k % every_s == 0:
                run.link.gcs_heartbeat()
                self.prep.rerequest(run)
            aborting = self.fleet.abort.is_set()
            if aborting and run.abort_hold is None and run.target is not None:
                run.abort_hold = abort_hold(run)
            if run.phase in ("stream", "hold") and not aborting:
                tm = time.monotonic() - self.fleet.t0
                p, v, yaw, a, w, pitch = run.reference(tm, self.fleet.traj.rate)
                run.target = run.to_ned(p, v, yaw, a if self.opt.accel_ff else None, w)
                run.aim(pitch)
                meas = run.position_enu()
                heard = run.link.seen.get(mv.MSG_LOCAL_POSITION_NED, -np.inf)
                if meas is not None and time.monotonic() - heard > STALE_POSITION:
                    meas = None  # not heard lately (a dying link): no error, no row
                    run.error = float("nan")
                if meas is not None:
                    run.error = float(np.linalg.norm(meas - p))
                    if run.phase == "stream":
                        run.errors.append(run.error)
                    yaw_m = float(wrap_pi(run.frame.yaw_to_world(yaw_ned_to_enu(run.link.yaw_ned))))
                    run.rows.append((round(tm, 4), *p, float(wrap_pi(yaw)), pitch, *meas, yaw_m,
                                     run.link.gimbal_pitch))
            send = run.target if not aborting else \
                (None if run.abort_answered else run.abort_hold)
            if send is not None:
                p_ned, v_ned, yaw_ned, a_ned, w_ned = send
                run.link.setpoint(p_ned, v_ned, yaw_ned, a_ned, w_ned)
            if run.pitch_target is not None and k % gimbal_every == 0 and not aborting:
                self._gimbal_send(run, run.pitch_target)
            k += 1
            nxt = max(nxt + dt, time.monotonic() - dt)  # after a stall: no burst to catch up
            time.sleep(max(0.0, nxt - time.monotonic()))

    def _wait_clock(self, most: float = 0.2) -> None:
        """After a stall of covplan (covplan.fly.stalls), up to ``most`` s for the supervisor
        to move the common clock on, so that no reference is sent from the time it skipped."""
        t0, end = self.fleet.t0, time.monotonic() + most
        while self.fleet.t0 == t0 and time.monotonic() < end:
            time.sleep(0.005)

    def _gimbal_send(self, run: VehicleRun, pitch: float) -> None:
        deg = math.degrees(pitch)
        if run.gimbal == "v2":  # pitch, yaw (deg, yaw 0: along the vehicle), rates NaN, flags
            run.link.command_nowait(MAV.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                                    (deg, 0.0, math.nan, math.nan, 0.0, 0.0, 0.0))
        elif run.gimbal == "mount":  # pitch, roll, yaw (deg), ..., mode MAVLINK_TARGETING
            run.link.command_nowait(MAV.MAV_CMD_DO_MOUNT_CONTROL,
                                    (deg, 0.0, 0.0, 0.0, 0.0, 0.0,
                                     float(MAV.MAV_MOUNT_MODE_MAVLINK_TARGETING)))



def abort_hold(run: VehicleRun) -> tuple:
    """The setpoint that holds run where it is now (local NED; its last target's position if
    its own is not known or not a number), still, at its current yaw."""
    p = run.link.pos_ned
    if p is None or not np.all(np.isfinite(p)):
        p = np.asarray(run.target[0], dtype=float)  # type: ignore[index]
    yaw = run.link.yaw_ned if math.isfinite(run.link.yaw_ned) else float(run.target[2])  # type: ignore[index]
    return (np.array(p, dtype=float), np.zeros(3), float(yaw), None, 0.0)
