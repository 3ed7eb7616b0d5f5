"""A vehicle's preparation, before anything is armed: what it is asked to send (telemetry,
and asked again when a stream stops), when it is ready (its estimator), where it rests and
how its local frame sits in the world, what its position controller allows (its limits
against the trajectory's demands) and which gimbal it has. Also the fleet's own refusal of
references outside the planner's keep-in box.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly.frames import ned_to_enu
from covplan.fly.options import Abort, FlightError, FlyOptions
from covplan.fly.state import FrameChoice, VehicleRun
from covplan.fly.telemetry import RestPose, rest_pose
from covplan.io.geo import Geo, LocalFrame, geo_local_frame
from covplan.mission import Bounds, Vehicle
from covplan.smooth.folder import Trajectories

MAV = mv.MAV
G = 9.80665


def vehicle_frame(name: str, rest_ned: np.ndarray, spec: Vehicle | None, geo: Geo | None,
                  origin_lla: tuple[float, float, float] | None, in_air: bool,
                  tolerance: float) -> FrameChoice:
    """The local frame of a vehicle resting at ``rest_ned`` (m, its local NED frame).

    A mocap ``origin`` wins (pure offset); with ``geo`` the frame comes from the vehicle's EKF
    origin (rotation + offset) and, with ground alignment, its z from the rest height (a GPS
    altitude is worse than the ground), the disagreement between both beyond ``tolerance``
    being reported; without geo, the world's z = 0 is the ground under the vehicle."""
    ground = spec.ground if spec is not None else "auto"
    if spec is not None and spec.origin is not None:
        return FrameChoice(LocalFrame(tuple(float(x) for x in spec.origin)), "origin")
    rest_enu = ned_to_enu(rest_ned)
    if geo is not None and origin_lla is not None:
        frame = geo_local_frame(geo, origin_lla)
        rest_world = frame.to_world(rest_enu)
        if ground == "none" or in_air:
            return FrameChoice(frame, "geo")
        dz = -float(rest_world[2])
        warn = "" if abs(dz) <= tolerance else (
            f"vehicle '{name}': its EKF origin's altitude puts it {rest_world[2]:+.2f} m above "
            f"the world's ground where it rests (ground_tolerance {tolerance:g} m); flying with "
            "the ground under it at z = 0")
        o = frame.origin
        return FrameChoice(LocalFrame((o[0], o[1], o[2] + dz), frame.yaw), "geo", dz, warn)
    if ground == "none" or in_air:
        return FrameChoice(LocalFrame(), "none")
    dz = -float(rest_enu[2])
    return FrameChoice(LocalFrame((0.0, 0.0, dz)), "ground", dz)


NOT_LANDED = {2: "in the air", 3: "taking off", 4: "landing"}  # EXTENDED_SYS_STATE landed_state


def refusals(run: VehicleRun, max_transit: float) -> list[str]:
    """Why run may not be armed, one line each ([] when it may): its rest pose refused
    (covplan.fly.telemetry.rest_pose); an autopilot other than the
    mission's ``fly.vehicles.<name>.autopilot``; a vehicle not landed (EXTENDED_SYS_STATE) or
    armed, unless its ``airborne_start``; a start farther than ``max_transit`` m from where it
    rests (a member's; a spare takes off where it is)."""
    link, spec, out = run.link, run.spec, []
    if run.rest is not None and run.rest.refused:
        out.append(run.rest.refused)
    if spec is not None and spec.autopilot is not None and link.autopilot != spec.autopilot:
        out.append(f"vehicle '{run.name}': its autopilot is {link.autopilot or 'unknown'}, the "
                   f"mission says {spec.autopilot} (fly.vehicles.{run.name}.autopilot)")
    if not (spec is not None and spec.airborne_start):
        state = NOT_LANDED.get(link.landed_state)
        if state is not None or link.armed:
            why = state if state is not None else "armed"
            out.append(f"vehicle '{run.name}': not landed ({why}, mode {link.mode}); set "
                       f"fly.vehicles.{run.name}.airborne_start: true to fly it from the air")
    if run.role == "member" and run.rest_ned is not None:
        rest = run.frame.to_world(ned_to_enu(run.rest_ned))
        start = run.ref["pos"][0]
        d = float(np.linalg.norm(start - rest))
        if not d <= max_transit:
            out.append(f"vehicle '{run.name}': its start is {d:.1f} m from where it rests "
                       f"(fly.max_transit {max_transit:g} m): is the mission's geo or the "
                       "vehicle's position right?")
    return out


def trajectory_demands(ref: dict[str, np.ndarray]) -> dict[str, float]:
    """The largest horizontal speed, climb and descent speed (m/s), horizontal and vertical
    acceleration (m/s^2) and yaw rate (rad/s) a trajectory asks for."""
    v, a = ref["vel"], ref["acc"]
    return {"speed_xy": float(np.linalg.norm(v[:, :2], axis=1).max(initial=0.0)),
            "speed_up": float(max(v[:, 2].max(initial=0.0), 0.0)),
            "speed_down": float(max(-v[:, 2].min(initial=0.0), 0.0)),
            "accel_xy": float(np.linalg.norm(a[:, :2], axis=1).max(initial=0.0)),
            "accel_z": float(np.abs(a[:, 2]).max(initial=0.0)),
            "yaw_rate": float(np.abs(ref["yaw_rate"]).max(initial=0.0))}


def limit_violations(autopilot: str, params: dict[str, float],
                     demands: dict[str, float]) -> list[str]:
    """What a trajectory asks beyond the limits the vehicle's parameters give (readable)."""
    out = []
    for key, (pname, scale) in mv.LIMIT_PARAMS.get(autopilot, {}).items():
        if pname not in params:
            continue
        raw = params[pname]
        if key == "tilt":
            lim, want, what, unit = G * math.tan(math.radians(raw)), demands["accel_xy"], \
                "horizontal acceleration", "m/s^2"
            shown = f"{pname} {raw:g} deg -> {lim:.2f} {unit}"
        elif key == "yaw_rate":
            lim, want, what, unit = math.radians(raw), demands["yaw_rate"], "yaw rate", "rad/s"
            shown = f"{pname} {raw:g} deg/s"
        else:
            lim, want = raw * scale, demands[key]
            what = {"speed_xy": "horizontal speed", "speed_up": "climb speed",
                    "speed_down": "descent speed", "accel_xy": "horizontal acceleration",
                    "accel_z": "vertical acceleration"}[key]
            unit = "m/s^2" if key.startswith("accel") else "m/s"
            shown = f"{pname} {raw:g}"
        if want > lim * (1 + 1e-6):
            out.append(f"{what} {want:.2f} {unit} > {shown}")
    return out


def bounds_violation(traj: Trajectories, bounds: Bounds | None) -> str:
    """The first reference outside the planner's keep-in box, described; '' when none."""
    if bounds is None:
        return ""
    lo, hi = np.asarray(bounds.min, dtype=float), np.asarray(bounds.max, dtype=float)
    for name, r in traj.agents.items():
        bad = np.nonzero(((r["pos"] < lo - 1e-6) | (r["pos"] > hi + 1e-6)).any(axis=1))[0]
        if len(bad):
            k = int(bad[0])
            p = r["pos"][k]
            return (f"agent '{name}' at t = {r['t'][k]:.3f} s is at ({p[0]:.3f}, {p[1]:.3f}, "
                    f"{p[2]:.3f}) m, outside planner.bounds {list(lo)} .. {list(hi)}")
    return ""


def check_fleet(traj: Trajectories, connections: dict[str, str], opt: FlyOptions,
                bounds: Bounds | None, spares: dict[str, str], replan: object | None) -> None:
    """Refuse a flight before anything is connected: an agent without a connection, a
    reference outside the keep-in box, a spare named as an agent, a re-planning policy
    without the plan to re-plan with, a spare without that policy (FlightError, exit 2)."""
    missing = [n for n in traj.names if n not in connections]
    if missing:
        raise FlightError(f"no connection for vehicle(s) {', '.join(missing)}: give "
                          "fly.vehicles.<name>.connection in the mission or --vehicle "
                          "NAME=CONNECTION", 2)
    bad = bounds_violation(traj, bounds)
    if bad:
        raise FlightError(f"{traj.folder / 'trajectories.csv'}: {bad}; refusing to fly it", 2)
    clash = sorted(set(spares) & set(traj.names))
    if clash:
        raise FlightError(f"spare(s) {', '.join(clash)}: already agents of the trajectories; "
                          "a spare needs its own name", 2)
    if opt.on_vehicle_loss == "reconfigure" and replan is None:
        raise FlightError("fly.on_vehicle_loss = reconfigure needs the plan the trajectories "
                          "came from (its landmarks and assignment)", 2)
    if spares and opt.on_vehicle_loss != "reconfigure":
        raise FlightError(f"spare(s) {', '.join(sorted(spares))}: a spare joins only when the "
                          "team reconfigures; set fly.on_vehicle_loss: reconfigure", 2)


class Preparation:
    """The preparation of each vehicle of a flight (``prepare(run, ...)``, in its pilot's
    thread); ``abort`` ends a wait for the estimator."""

    def __init__(self, opt: FlyOptions, geo: Geo | None, abort: threading.Event) -> None:
        self.opt = opt
        self.geo = geo
        self.abort = abort

    def prepare(self, run: VehicleRun, ready_timeout: float, fail: bool = True) -> None:
        """Telemetry, estimator (within ready_timeout s; fail=False: return with
        ``run.waiting_for`` set instead of raising), limits, rest pose and frame, gimbal."""
        self._telemetry(run)
        self._ready(run, ready_timeout, fail)
        if run.waiting_for:
            return
        run.phase = "resting"
        o = self.opt
        rest_from = time.monotonic()  # the rest pose's positions come while the limits are read
        run.link.gate.configure(o.max_speed, o.rest_spread, o.link_timeout)
        self._limits(run)
        self._rest_and_frame(run, rest_from)
        run.refusals = refusals(run, self.opt.max_transit)
        self._find_gimbal(run)
        pitches = run.ref["pitch"]
        if run.gimbal != "none" and run.gimbal_limits is not None:
            lo, hi = run.gimbal_limits
            n = int(np.count_nonzero((pitches < lo - 1e-9) | (pitches > hi + 1e-9)))
            if n:
                run.warnings.append(
                    f"vehicle '{run.name}': {n} of {len(pitches)} camera pitch references lie "
                    f"outside its gimbal's limits [{math.degrees(lo):.0f}, "
                    f"{math.degrees(hi):.0f}] deg and will be clamped")
        if run.violations:
            run.warnings.append(f"vehicle '{run.name}': the trajectory asks more than its "
                                f"position controller allows: {'; '.join(run.violations)}")

    def _telemetry(self, run: VehicleRun) -> None:
        """Ask for every stream fly reads; fall back to REQUEST_DATA_STREAM where the vehicle
        answers UNSUPPORTED or not at all."""
        link, o = run.link, self.opt
        run.phase = "requesting telemetry"
        fast = min(o.telemetry_rate, max(o.stream_rate, 10.0))
        wanted = {mv.MSG_LOCAL_POSITION_NED: fast, mv.MSG_ATTITUDE: fast,
                  mv.MSG_EXTENDED_SYS_STATE: 2.0, mv.MSG_HOME_POSITION: 1.0,
                  mv.MSG_GPS_GLOBAL_ORIGIN: 1.0, mv.MSG_GIMBAL_DEVICE_ATTITUDE_STATUS: 10.0,
                  (mv.MSG_ESTIMATOR_STATUS if link.autopilot == "px4" else
                   mv.MSG_EKF_STATUS_REPORT): 2.0,
                  mv.MSG_BATTERY_STATUS: 1.0, mv.MSG_SYS_STATUS: 1.0}
        spec = run.spec
        if link.autopilot == "ardupilot" and spec is not None and spec.gimbal == "mount":
            wanted[mv.MSG_MOUNT_STATUS] = wanted.pop(mv.MSG_GIMBAL_DEVICE_ATTITUDE_STATUS)
        self.request(run, wanted)
        if link.autopilot == "ardupilot" and run.fallback:
            # home and origin have no stream group: ask for them once
            for mid in (mv.MSG_GPS_GLOBAL_ORIGIN, mv.MSG_HOME_POSITION):
                link.command_nowait(MAV.MAV_CMD_REQUEST_MESSAGE, (float(mid),))

    def request(self, run: VehicleRun, wanted: dict[int, float]) -> None:
        """Ask for each message id at its rate (Hz) with SET_MESSAGE_INTERVAL (twice, since UDP
        may drop a command); where the vehicle answers UNSUPPORTED or not at all, with
        REQUEST_DATA_STREAM for the message's stream group. Every message asked for is in
        ``run.requested``, so :meth:`rerequest` asks again if it stops."""
        link, o = run.link, self.opt
        streams: dict[int, float] = {}
        for mid, hz in wanted.items():
            res = link.request_interval(mid, hz, o.ack_timeout)
            if res is None:  # UDP may drop a command: once more before falling back
                res = link.request_interval(mid, hz, o.ack_timeout)
            if res == MAV.MAV_RESULT_ACCEPTED:
                run.requested[mid] = hz
            elif res in (None, MAV.MAV_RESULT_UNSUPPORTED) and mid in mv.DATA_STREAM_OF:
                s = mv.DATA_STREAM_OF[mid]
                streams[s] = max(streams.get(s, 0.0), hz)
                run.requested[mid] = hz
                run.fallback.append(mv.MSG_NAMES[mid])
        for s, hz in streams.items():
            link.request_data_stream(s, hz)

    def rerequest(self, run: VehicleRun) -> None:
        """Ask again for a stream that stopped while the heartbeat goes on."""
        link, now = run.link, time.monotonic()
        if link.heartbeat_age() > 1.5:
            return
        for mid, hz in run.requested.items():
            last = link.seen.get(mid)
            if last is None:
                continue  # never sent yet (e.g. no position before the estimator is ready)
            silent = now - last
            if silent > max(self.opt.rerequest_after, 5.0 / hz) and \
                    now - run.last_request.get(mid, 0.0) > self.opt.rerequest_after:
                run.last_request[mid] = now
                run.rerequests += 1
                name = mv.MSG_NAMES.get(mid, str(mid))
                if name in run.fallback and mid in mv.DATA_STREAM_OF:
                    link.request_data_stream(mv.DATA_STREAM_OF[mid], hz)
                else:
                    link.command_nowait(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), 1e6 / hz))

    def _waiting_for(self, run: VehicleRun) -> str:
        link = run.link
        if link.last_hb < 0:
            return "heartbeat"
        if link.pos_ned is None:
            return "position (estimator: no LOCAL_POSITION_NED yet)"
        if link.autopilot == "px4" and link.system_status < MAV.MAV_STATE_STANDBY and not (
                link.ekf_good_since is not None and time.monotonic() - link.ekf_good_since > 2.0):
            # PX4 streams its local position before the estimator is usable: wait for its
            # heartbeat's STANDBY (commander's preflight checks pass) or for 2 s of usable
            # ESTIMATOR_STATUS flags (a vehicle left in OFFBOARD without a stream stays UNINIT)
            return "position (estimator not ready: PX4 heartbeat not STANDBY, ESTIMATOR_STATUS " \
                "flags not usable for 2 s)"
        if link.autopilot == "ardupilot" and link.ekf_flags is not None and \
                link.ekf_good_since is None:
            return f"position (EKF_STATUS_REPORT flags {link.ekf_flags:#x} not usable yet)"
        if self.geo is not None and (run.spec is None or run.spec.origin is None) and \
                link.origin_lla is None and link.home_lla is None:
            return "EKF origin (GPS_GLOBAL_ORIGIN / HOME_POSITION)"
        return ""

    def _ready(self, run: VehicleRun, timeout: float, fail: bool = True) -> None:
        run.phase = "waiting for position"
        end = time.monotonic() + timeout
        while True:
            run.waiting_for = self._waiting_for(run)
            if not run.waiting_for:
                break
            if self.abort.is_set():
                raise Abort()
            if time.monotonic() > end:
                if not fail:
                    return
                raise FlightError(f"vehicle '{run.name}': no usable {run.waiting_for} within "
                                  f"fly.ready_timeout = {timeout:g} s{run.texts()}")
            time.sleep(0.05)

    def _rest_and_frame(self, run: VehicleRun, since: float) -> None:
        """Where the vehicle rests and its frame in the world. Landed (and not armed): the
        median of fly.rest_time s of positions from ``since`` (monotonic s), checked by
        telemetry.rest_pose (a refusal is left in ``run.rest``); in the air: the median of
        0.5 s, unchecked (the vehicle is refused unless its airborne_start)."""
        link, o = run.link, self.opt
        in_air = link.landed_state in NOT_LANDED or link.armed
        seconds = 0.5 if in_air else o.rest_time
        since = time.monotonic() if in_air else since
        while time.monotonic() < since + seconds:
            if self.abort.is_set():
                raise Abort()
            time.sleep(0.02)
        samples, faults = link.gate.since(since)
        home_z = None if link.home_ned is None or in_air else float(link.home_ned[2])
        pose = rest_pose(run.name, samples, faults, seconds, home_z, o.rest_spread,
                         o.home_tolerance)
        last = link.pos_ned
        if pose.samples == 0 and last is not None and np.all(np.isfinite(last)):
            pose = RestPose(last.copy(), 0, math.nan, pose.refused)  # a stream that stopped
        if in_air:
            pose = RestPose(pose.ned, pose.samples, pose.spread)
        rest = pose.ned
        if not np.all(np.isfinite(rest)):
            raise FlightError(f"vehicle '{run.name}': its local position is not a number "
                              f"({None if last is None else last.tolist()}){run.texts()}")
        run.rest = pose
        run.rest_ned = rest
        origin = link.origin_lla or link.home_lla
        if link.origin_lla is None and link.home_lla is not None and link.home_ned is not None:
            # HOME_POSITION gives the home's WGS84 point and its local position: the origin is
            # that point moved back by the local offset (up only: x, y offsets are small and
            # would need a geodetic step; the home is set where the EKF origin is, near boot)
            h = link.home_lla
            origin = (h[0], h[1], h[2] + float(link.home_ned[2]))
        choice = vehicle_frame(run.name, rest, run.spec, self.geo, origin,
                               link.landed_state == MAV.MAV_LANDED_STATE_IN_AIR,
                               self.opt.ground_tolerance)
        run.frame_choice = choice
        run.frame = choice.frame
        if choice.warning:
            run.warnings.append(choice.warning)

    def _limits(self, run: VehicleRun) -> None:
        names = [p for p, _ in mv.LIMIT_PARAMS.get(run.link.autopilot, {}).values()]
        if run.link.autopilot == "ardupilot":
            names += list(mv.MOUNT_PITCH_PARAMS)
        run.link.read_params(names, 1.0)
        run.violations = limit_violations(run.link.autopilot, run.link.params,
                                          trajectory_demands(run.ref))

    def _find_gimbal(self, run: VehicleRun) -> None:
        link, want = run.link, (run.spec.gimbal if run.spec is not None else "auto")
        if want == "none":
            return
        if want in ("auto", "v2"):
            link.command(MAV.MAV_CMD_REQUEST_MESSAGE, (float(mv.MSG_GIMBAL_MANAGER_INFORMATION),),
                         self.opt.ack_timeout)
            end = time.monotonic() + 0.5
            while link.gimbal_limits is None and time.monotonic() < end:
                time.sleep(0.02)
            if link.gimbal_limits is not None or want == "v2":
                run.gimbal = "v2"
                run.gimbal_limits = link.gimbal_limits
                # take primary control of the gimbal manager (PX4 denies others' commands)
                res = link.command(MAV.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
                                   (float(self.opt.gcs_sysid), float(self.opt.gcs_compid), -1.0,
                                    -1.0, 0.0, 0.0, 0.0), self.opt.ack_timeout)
                if res != MAV.MAV_RESULT_ACCEPTED:
                    run.warnings.append(f"vehicle '{run.name}': gimbal manager configure "
                                        f"{mv.RESULT_NAMES.get(res, 'no answer')}")
                return
        if want == "mount" or (want == "auto" and link.autopilot == "ardupilot"):
            run.gimbal = "mount"
            lo, hi = (link.params.get(n) for n in mv.MOUNT_PITCH_PARAMS)
            if lo is not None and hi is not None:
                run.gimbal_limits = (math.radians(lo), math.radians(hi))
            # an older ArduPilot's mount reports MOUNT_STATUS instead; one that took the
            # interval of GIMBAL_DEVICE_ATTITUDE_STATUS has no MOUNT_STATUS any more and
            # would answer DENIED with "No ap_message for mavlink id (158)" in the
            # operator's view (GCS_Common.cpp, set_message_interval)
            device = mv.MSG_GIMBAL_DEVICE_ATTITUDE_STATUS in run.requested and \
                mv.MSG_NAMES[mv.MSG_GIMBAL_DEVICE_ATTITUDE_STATUS] not in run.fallback
            if mv.MSG_MOUNT_STATUS not in run.requested and not device and \
                    link.request_interval(mv.MSG_MOUNT_STATUS, 10.0, self.opt.ack_timeout) == \
                    MAV.MAV_RESULT_ACCEPTED:
                run.requested[mv.MSG_MOUNT_STATUS] = 10.0

