"""A vehicle's setpoint stream: one thread per vehicle, at ``stream_rate``, for the whole
flight.

Each tick it sends what the vehicle is to do now (``run.target``, set by its pilot, or in the
stream and hold phases the references in force on the common clock), the gimbal's pitch
(at ``gimbal_rate``), a GCS heartbeat and the re-requests of silent telemetry (at 1 Hz), and
logs the references against the measured pose (flight.csv's rows, the tracking error the
supervisor watches: each position reported against the references at the time it was
measured, LOCAL_POSITION_NED's time_boot_ms on the ground's clock, :class:`PositionClock`).

What is sent makes up for what PX4's position controller does with it (PositionControl.cpp,
mc_pos_control): it holds each setpoint until the next one (time_boot_ms is ignored,
mavlink_receiver.cpp stamps it on arrival), so the references are taken half a stream period
ahead; its velocity loop subtracts MPC_XY_VEL_D_ACC / MPC_Z_VEL_D_ACC times the measured
acceleration, and the airframe's drag (SIH: SIH_KDV / SIH_MASS, first order) is not in the
references at all, so the acceleration fed forward is (1 + kd) a + drag v (:func:`feed_forward`;
without it the velocity loop's integrator alone takes the drag up, over ~5 s, and the vehicle
trails its references by about drag v / (MPC_XY_P MPC_XY_VEL_P_ACC)), taken 1 / MC_ROLL_P
ahead: the thrust's direction follows the acceleration through the attitude loop, a P loop
on the angle (MC_ROLL_P 4: 0.25 s late). The offset a member still
has from its start when the clock starts is fed forward too (:func:`rejoin`): the setpoints
begin where it is and join its references smoothly, position, velocity and acceleration,
rather than leaving PX4 a step to take up.

When the flight aborts, a vehicle that was being streamed to gets a hold
where it is now, at the same rate, until its on_abort mode change is acknowledged (the
supervisor's safe action sends them all at once): no autopilot falls into its own
offboard-loss failsafe (PX4's COM_OF_LOSS_T, 1 s by default) before the abort arrives.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly.frames import ned_to_enu, wrap_pi, yaw_ned_to_enu
from covplan.fly.prepare import Preparation
from covplan.fly.state import Fleet, VehicleRun, ref_at

MAV = mv.MAV
STALE_POSITION = 0.5  # s: a local position older than this is not tracked against
MAX_LEAD = 0.5  # s: the acceleration's lead at most (an attitude P gain of 2 or less)
# PX4's parameters read before arming (pilot.py): the feed-forward's, and COM_OF_LOSS_T (its
# offboard-loss time: a stall of covplan shorter than that is not the cause of its failsafe)
FF_PARAMS = ("MPC_XY_VEL_D_ACC", "MPC_Z_VEL_D_ACC", "SIH_KDV", "SIH_MASS", "MC_ROLL_P",
             "MC_PITCH_P", "COM_OF_LOSS_T")


@dataclass(frozen=True)
class FeedForward:
    """What the acceleration feed-forward makes up for: drag 1/s, the airframe's linear drag
    per unit mass (acceleration = -drag * velocity); kd_xy, kd_z s (MPC_XY_VEL_D_ACC,
    MPC_Z_VEL_D_ACC: the velocity loop's D gain on the measured acceleration); lead s: the
    acceleration is the references' this much ahead, as the thrust's direction follows it
    through the attitude loop (1 / MC_ROLL_P, MC_PITCH_P: a P loop on the angle)."""

    drag: float = 0.0
    kd_xy: float = 0.0
    kd_z: float = 0.0
    lead: float = 0.0


class PositionClock:
    """A vehicle's LOCAL_POSITION_NED on the ground's clock (a listener of its link): each
    position with the time it was measured (monotonic s), its time_boot_ms plus the clocks'
    offset, taken as the smallest (receive time - time_boot_ms) seen, i.e. the least delayed
    message; a vehicle clock that goes back (a reboot) starts the offset again, one that
    does not advance (an autopilot that sends 0) gives the receive time."""

    def __init__(self) -> None:
        self.offset = math.inf
        self.boot = -math.inf
        self.sample: tuple[float, np.ndarray] | None = None  # (s, local NED m)

    def feed(self, msg: object, now: float | None = None) -> None:
        if msg.get_type() != "LOCAL_POSITION_NED":  # type: ignore[attr-defined]
            return
        now = time.monotonic() if now is None else now
        boot = float(msg.time_boot_ms) / 1000.0  # type: ignore[attr-defined]
        p = np.array([msg.x, msg.y, msg.z], dtype=float)  # type: ignore[attr-defined]
        if boot < self.boot:
            self.offset = math.inf
        fresh = boot > self.boot
        self.boot = boot
        self.offset = min(self.offset, now - boot)
        self.sample = (boot + self.offset if fresh else now, p)


def feed_forward_of(autopilot: str, params: dict[str, float], drag: float | None) -> FeedForward:
    """The feed-forward of a vehicle from its parameters: PX4's D gains; the drag given
    (fly drag option), else SIH's SIH_KDV / SIH_MASS when the vehicle has them, else 0."""
    if autopilot != "px4":
        return FeedForward(0.0 if drag is None else drag)
    if drag is None:
        kdv, mass = params.get("SIH_KDV"), params.get("SIH_MASS")
        ok = kdv is not None and mass is not None and math.isfinite(kdv) and \
            math.isfinite(mass) and mass > 0 and kdv >= 0
        drag = float(kdv) / float(mass) if ok else 0.0  # type: ignore[arg-type]
    kd = [params.get(n, 0.0) for n in ("MPC_XY_VEL_D_ACC", "MPC_Z_VEL_D_ACC")]
    kd = [float(k) if math.isfinite(k) and k >= 0 else 0.0 for k in kd]
    gains = [float(params[n]) for n in ("MC_ROLL_P", "MC_PITCH_P") if n in params]
    gains = [g for g in gains if math.isfinite(g) and g > 0]
    lead = 1.0 / (sum(gains) / len(gains)) if gains else 0.0
    return FeedForward(float(drag), kd[0], kd[1], min(lead, MAX_LEAD))


def drag_of(run: VehicleRun, drag: float | None) -> float | None:
    """The drag (1/s) to feed forward for run: its vehicle's own (fly.vehicles.NAME.drag),
    else the fleet's ``drag`` (fly.drag; None: from the vehicle's parameters)."""
    own = getattr(run.spec, "drag", None)
    return drag if own is None else float(own)


def feed_forward(v: np.ndarray, a: np.ndarray, ff: FeedForward) -> np.ndarray:
    """The acceleration to send (m/s^2, any frame whose z is vertical, shape (3,)) for the
    reference velocity v (m/s) and acceleration a (m/s^2): (1 + kd) a + drag v."""
    kd = np.array([ff.kd_xy, ff.kd_xy, ff.kd_z])
    return (1.0 + kd) * np.asarray(a, dtype=float) + ff.drag * np.asarray(v, dtype=float)


def rejoin(offset: np.ndarray, s: float, duration: float) -> tuple[np.ndarray, np.ndarray,
                                                                      np.ndarray]:
    """Position, velocity and acceleration (m, m/s, m/s^2, shape (3,) each, the offset's
    frame) added to the references s seconds into a rejoin of ``duration`` s that starts
    ``offset`` m off them: a quintic from offset to 0, still at both ends."""
    off = np.asarray(offset, dtype=float)
    if duration <= 0 or s >= duration:
        return np.zeros(3), np.zeros(3), np.zeros(3)
    u = max(s, 0.0) / duration
    sig = 10 * u**3 - 15 * u**4 + 6 * u**5
    dsig = (30 * u**2 - 60 * u**3 + 30 * u**4) / duration
    ddsig = (60 * u - 180 * u**2 + 120 * u**3) / duration**2
    return off * (1.0 - sig), -off * dsig, -off * ddsig


def rejoin_time(offset: np.ndarray, shortest: float, accel: float) -> float:
    """The rejoin's duration (s): at least ``shortest``, long enough that its acceleration
    stays within ``accel`` m/s^2 (a quintic's peak is 5.77 |offset| / T^2)."""
    d = float(np.linalg.norm(offset))
    return max(shortest, math.sqrt(10 / math.sqrt(3) * d / accel) if accel > 0 else 0.0)


class SetpointStream:
    """The setpoint streams of a fleet: ``run(run)`` is the body of one vehicle's thread."""

    def __init__(self, fleet: Fleet, prep: Preparation) -> None:
        self.fleet = fleet
        self.opt = fleet.opt
        self.prep = prep
        self.ff: dict[str, FeedForward] = {}
        self._heard: dict[str, float] = {}  # when the position of each run's last row came
        self.clocks: dict[str, PositionClock] = {}
        # a member's rejoin: (offset m world ENU, mission time it starts s, duration s)
        self.rejoins: dict[str, tuple[np.ndarray, float, float]] = {}

    def run(self, run: VehicleRun) -> None:
        clock = self.clocks[run.name] = PositionClock()
        run.link.listeners.append(clock.feed)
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
                self._stream_tick(run, time.monotonic() - self.fleet.t0 + 0.5 * dt)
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

    def _stream_tick(self, run: VehicleRun, ts: float) -> None:
        """The setpoint for mission time ts (s: half a stream period ahead, as PX4 holds it
        until the next one), and the row of the position last heard."""
        rate = self.fleet.traj.rate
        p, v, yaw, _, w, pitch = run.reference(ts, rate)
        ff = self.ff.get(run.name)
        if ff is None:
            ff = self.ff[run.name] = feed_forward_of(run.link.autopilot, run.link.params,
                                                     drag_of(run, self.opt.drag))
        rj = self.rejoins.get(run.name)
        if rj is None and ts >= 0 and run.phase == "stream" and run.role == "member" and \
                run.switches == 0:
            meas = run.position_enu()
            off = np.zeros(3) if meas is None or not np.all(np.isfinite(meas)) else meas - p
            rj = self.rejoins[run.name] = (off, ts, rejoin_time(off, self.opt.rejoin_time,
                                                                self.opt.rejoin_accel))
        # the acceleration (and the drag's velocity) ff.lead ahead
        _, v_l, _, a_l, _, _ = ref_at(run.ref, ts + ff.lead, rate)
        if rj is not None and ts - rj[1] < rj[2]:
            dp, dv, da = rejoin(rj[0], ts - rj[1], rj[2])
            p, v = p + dp, v + dv
        if rj is not None and ts + ff.lead - rj[1] < rj[2]:
            _, dv, da = rejoin(rj[0], ts + ff.lead - rj[1], rj[2])
            v_l, a_l = v_l + dv, a_l + da
        a_ff = feed_forward(v_l, a_l, ff) if self.opt.accel_ff else None
        run.target = run.to_ned(p, v, yaw, a_ff, w)
        run.aim(pitch)
        heard = run.link.seen.get(mv.MSG_LOCAL_POSITION_NED, -np.inf)
        clock = self.clocks.get(run.name)
        sample = None if clock is None else clock.sample
        if sample is None:
            return
        if time.monotonic() - heard > STALE_POSITION:
            run.error = float("nan")  # not heard lately (a dying link): no error, no row
            return
        measured, p_ned = sample
        if measured == self._heard.get(run.name):
            return  # nothing new since the last row
        self._heard[run.name] = measured
        meas = run.frame.to_world(ned_to_enu(p_ned))
        tm = round(measured - self.fleet.t0, 4)  # the references when it was measured
        if run.rows and tm <= run.rows[-1][0]:
            return  # measured while the mission clock stood still (a stall): no mission time
        p_m, _, yaw_r, _, _, pitch_r = ref_at(run.ref, tm, rate)
        run.error = float(np.linalg.norm(meas - p_m))
        if run.phase == "stream":
            run.errors.append(run.error)
        yaw_m = float(wrap_pi(run.frame.yaw_to_world(yaw_ned_to_enu(run.link.yaw_ned))))
        run.rows.append((tm, *p_m, float(wrap_pi(yaw_r)), pitch_r, *meas, yaw_m,
                         run.link.gimbal_pitch))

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
