"""``covplan sim``: a simulated fleet of multirotors speaking MAVLink over UDP on 127.0.0.1.

Each vehicle has its own system id and socket and behaves as the real autopilots do where
it matters to `covplan fly` (the behaviours and the source files they were checked against are
listed in the README, "Simulated fleet"):

- Telemetry on request only: HEARTBEAT at 1 Hz and STATUSTEXT, nothing else until a ground
  station asks (``unasked=True`` gives the PX4 flavour PX4's default GCS-link rates instead).
  MAV_CMD_SET_MESSAGE_INTERVAL is ACKed with the autopilots' result codes (ACCEPTED; unknown
  message or param3 set: DENIED on ArduPilot, FAILED on PX4; UNSUPPORTED when ``intervals`` is
  off, as on an old firmware); the ArduPilot flavour also takes REQUEST_DATA_STREAM (POSITION,
  EXTRA1, EXTRA3 groups, no ACK). MAV_CMD_REQUEST_MESSAGE sends a message once.
- An estimator that takes its time: at ``origin_delay`` s the EKF origin is set at the vehicle's
  WGS84 spawn (GPS_GLOBAL_ORIGIN; ArduPilot sends it and HOME_POSITION once, unasked), at
  ``ready_delay`` s the local position starts (no LOCAL_POSITION_NED before, arming and
  OFFBOARD / GUIDED refused with the autopilots' texts: "Preflight Fail: ekf2 missing data",
  "PreArm: Need Position Estimate").
- PX4 flavour: its LOCAL_POSITION_NED starts with the EKF origin, before the estimator is
  usable (its height still 0.3 m off), and its heartbeat says UNINIT until then, STANDBY after
  (commander's preflight checks); STATUSTEXT goes only to a link that sent a GCS heartbeat in
  the last 3 s; without a v2 gimbal, gimbal commands get no ACK at all and
  REQUEST_MESSAGE(GIMBAL_MANAGER_INFORMATION) is DENIED. The local frame's z at rest is
  ``rest_z`` (-0.42 m, as PX4 SITL reads), the first
  ``heading_refusals`` arming attempts after the estimator is ready are refused with "Preflight
  Fail: heading estimate not stable" (ArduPilot: "PreArm: AHRS: waiting for home"), and the
  position controller is PX4's cascade (position P, velocity PID with feed-forwards, velocity
  limited by MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_UP/DN,
  acceleration by the tilt limit MPC_TILTMAX_AIR, yaw P with MC_YAWRATE_MAX, first-order lag
  of the attitude loop). OFFBOARD is taken without a setpoint stream only while disarmed (and
  arming in it is then refused), and left for COM_OBL_RC_ACT's action (NAV_RCL_ACT's without
  RC: RTL by default) at once when the stream stops for COM_OF_LOSS_T = 1 s, back to
  OFFBOARD when it resumes (commander's failsafe; SimAutopilot.offboard_failsafe has the
  source lines). ArduPilot flavour: position targets are ignored outside GUIDED and while
  landed (take off with MAV_CMD_NAV_TAKEOFF); in GUIDED the target moves on with its velocity
  and acceleration, and after GUID_TIMEOUT (3 s) without one the vehicle holds where it got;
  its controller is a stiff PD with bounded acceleration and speed.
- A gimbal (``gimbal``: v2 | mount | none) with pitch limits and a rate limit:
  gimbal manager v2 (GIMBAL_MANAGER_INFORMATION on request, MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
  MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW; PX4 DENIES it unless the sender took primary control;
  GIMBAL_DEVICE_ATTITUDE_STATUS) or ArduPilot's mount (MAV_CMD_DO_MOUNT_CONTROL, MOUNT_STATUS,
  MNT1_PITCH_MIN/MAX parameters). Camera capture commands are ACKed and logged.
- Parameters the ground station may read (PARAM_REQUEST_READ -> PARAM_VALUE): the position
  controller's limits (see ``_mavlink.LIMIT_PARAMS``), overridable with ``params``.
- LAND descends and disarms on the ground; RTL climbs, returns and lands.
- A battery (BATTERY_STATUS, SYS_STATUS: battery_remaining %) that drains while armed
  (``battery_drain`` %/s, changeable mid-flight) and the autopilot's own battery failsafe at its
  levels (PX4 commander's failsafe.cpp: "Low battery" at BAT_LOW_THR warns only, at BAT_CRIT_THR
  / BAT_EMERGEN_THR COM_LOW_BAT_ACT 2 lands, 3 returns then lands, 0 (PX4's default) warns;
  ArduPilot AP_BattMonitor: "Battery 1 is low ..." below BATT_LOW_MAH / BATT_CRT_MAH remaining
  (0 = off, the defaults), then BATT_FS_LOW_ACT / BATT_FS_CRT_ACT 1 Land, 2 RTL, 3 SmartRTL or
  RTL, 4 SmartRTL or Land, 7 Brake or Land; 0 = none, the default).
- A pilot's mode switch (``pilot``): the vehicle leaves OFFBOARD / GUIDED for the pilot's mode.

Every SET_POSITION_TARGET_LOCAL_NED a vehicle receives is timed (``sp_rx``; ``sp_sent``: its
time_boot_ms, the sender's monotonic clock on this host) and the fleet
keeps the true positions (``track``), so that tests can measure setpoint gaps and separation
where the vehicles are.

Everything a vehicle is told goes to its ``log``.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from covplan.fly.memory import unscanned_memory
from covplan.fly.sim_vehicle import DEFAULT_LLA, Gimbal, SimOptions, SimVehicle

__all__ = ["DEFAULT_LLA", "Gimbal", "SimFleet", "SimOptions", "SimSpawn", "SimVehicle"]


@dataclass(frozen=True)
class SimSpawn:
    """Where a simulated vehicle boots: name, system id, "host:port" it sends to, its position
    in its local NED frame (m; z is ignored: it rests on the ground), the WGS84 origin of that
    frame (lat deg, lon deg, alt m AMSL of the ground there), and its own options (None: the
    fleet's)."""

    name: str
    sysid: int
    target: str
    p: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lla: tuple[float, float, float] = DEFAULT_LLA
    opt: SimOptions | None = None


MAX_STEP = 0.01  # s: the longest physics step (a late round is integrated in steps of this)
# s: a round later than this integrates only this much: the process the fleet runs in stood
# still (in the tests the flight's setpoint streams run in it too), and its vehicles with it,
# rather than flying on for long under setpoints that a ground station in the same frozen
# process could not send
CATCH_UP = 0.25


class SimFleet:
    """A fleet of simulated vehicles run by one background thread (``start`` / ``stop``)."""

    def __init__(self, vehicles: list[SimSpawn], opt: SimOptions) -> None:
        self.opt = opt
        self.vehicles = {}
        for s in vehicles:
            p = np.array(s.p, dtype=float)
            p[2] = 0.0
            self.vehicles[s.name] = SimVehicle(s.name, s.sysid, s.target, s.opt or opt, p=p,
                                               lla=tuple(s.lla))  # type: ignore[arg-type]
        for v in self.vehicles.values():
            v.home = v.p.copy()
            v.hold_at = v.p.copy()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # the true positions (m, each vehicle's NED frame with the ground under its spawn at
        # z = 0) every 5th physics step: (time s since start, {name: p})
        self.track: deque[tuple[float, dict[str, np.ndarray]]] = deque(maxlen=24000)  # 20 min

    def start(self) -> SimFleet:
        self._thread = threading.Thread(target=self.run, name="covplan-sim", daemon=True)
        self._thread.start()
        return self

    @property
    def alive(self) -> bool:
        """The fleet's thread is running (it dies only on an error it cannot handle)."""
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        for v in self.vehicles.values():
            v.conn.close()

    def __enter__(self) -> SimFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def run(self) -> None:
        """The physics at ``rate`` Hz on the wall clock, as a vehicle's own: a round that comes
        late (the test's process starved of CPU) integrates all the time that passed, in steps
        of at most MAX_STEP s (up to CATCH_UP s), under the setpoints it last read, as a real
        vehicle flies on while its ground station is slow: a few late rounds never leave it
        flying in slow motion behind the wall clock the references are timed on. The heartbeat goes out every
        second of wall time, however loaded the machine is. No kernel thread holds the
        process's memory map meanwhile (covplan.fly.memory.unscanned_memory)."""
        with unscanned_memory():
            self._run()

    def _run(self) -> None:
        dt = 1.0 / self.opt.rate
        k = 0
        next_t = last = time.monotonic()
        beat = -math.inf
        sim_t = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            span = min(max(now - last, dt), CATCH_UP)
            n = max(1, math.ceil(span / MAX_STEP - 1e-9))
            step = span / n
            last = now
            sim_t += span
            heartbeat = now - beat >= 1.0
            beat = now if heartbeat else beat
            for v in self.vehicles.values():
                v.poll()
                v.estimator()
                for _ in range(n):
                    v.step(step)
                v.battery_step(span)
                if v.mission is not None:
                    v.mission.update()
                if heartbeat:
                    v.send_heartbeat()
                v.send_streams()
            if k % 5 == 0:
                self.track.append((sim_t, {n: v.p.copy() for n, v in self.vehicles.items()}))
            k += 1
            next_t += dt
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()

