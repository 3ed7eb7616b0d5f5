"""The simulated vehicle's MAVLink side (covplan.fly.sim): what it reads (commands,
setpoints, mode changes, stream and parameter requests, each filtered by target system) and
what it sends (heartbeat, the streams at the intervals asked, single messages, ACKs and
STATUSTEXT), each as the autopilot flavour does (see covplan.fly.sim's docstring).

A mixin of covplan.fly.sim_vehicle.SimVehicle, whose state it reads and writes.
"""

from __future__ import annotations

import math

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly import signing

MAV = mv.MAV


class SimLink:
    """The MAVLink side of a SimVehicle: inbound (``poll``, ``handle``) and outbound."""

    def enable_signing(self, key: bytes) -> None:
        """Sign like a keyed autopilot (PX4 with MAV_SIGN_CFG, ArduPilot after SETUP_SIGNING):
        everything sent is signed with ``key``; what comes in must be signed with it (hash
        first, then the timestamp, as MAVLink's C library checks; RADIO_STATUS unsigned is
        accepted); the rest is dropped and counted in ``signing_refused``."""
        verifier = signing.Verifier(key)
        sg = self.conn.mav.signing
        sg.secret_key, sg.sign_outgoing, sg.link_id = key, True, 0
        sg.timestamp = verifier.timestamp
        self.signing_refused = 0

        def check(buf: bytearray, src_system: int, src_component: int) -> bool:
            ok = verifier.check(bytes(buf)) == ""
            if ok:
                sg.timestamp = max(sg.timestamp, verifier.timestamp)
            else:
                self.signing_refused += 1
            return ok

        def unsigned(mav: object, msg_id: int) -> bool:
            if msg_id == MAV.MAVLINK_MSG_ID_RADIO_STATUS:
                return True
            self.signing_refused += 1
            return False

        self.conn.mav.check_signature = check  # pymavlink's records the timestamp first
        sg.allow_unsigned_callback = unsigned

    def statustext(self, text: str, severity: int = 4) -> None:
        if self.px4 and self.now() - self.gcs_seen > 3.0:
            return  # PX4 sends STATUSTEXT only to a link that heard a GCS heartbeat in 3 s
        if not self.muted:
            self.conn.mav.statustext_send(severity, text.encode()[:50])

    def ack(self, command: int, result: int) -> None:
        if not self.muted:
            self.conn.mav.command_ack_send(command, result)

    def handle(self, msg) -> None:  # type: ignore[no-untyped-def]
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.type == MAV.MAV_TYPE_GCS:
            self.gcs_seen = self.now()
            return
        target = getattr(msg, "target_system", None)
        if target not in (self.sysid, 0):
            return
        if self.mission is not None and self.mission.handle(msg):
            return
        if kind == "COMMAND_LONG":
            self.command(msg)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoint(msg)
        elif kind == "SET_MODE":
            self.set_mode_number(int(msg.custom_mode), MAV.MAV_CMD_DO_SET_MODE, ack=False)
        elif kind == "REQUEST_DATA_STREAM" and not self.px4:  # PX4 ignores it
            self.data_stream(int(msg.req_stream_id), int(msg.req_message_rate),
                             int(msg.start_stop))
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            name = name.rstrip("\x00")
            if name in self.params and not self.muted:  # unknown names: no answer (both do so)
                names = sorted(self.params)
                self.conn.mav.param_value_send(name.encode(), float(self.params[name]),
                                               MAV.MAV_PARAM_TYPE_REAL32, len(names),
                                               names.index(name))

    def setpoint(self, msg) -> None:  # type: ignore[no-untyped-def]
        mask = int(msg.type_mask)
        t = self.now()
        self.sp_rx.append(t)
        self.sp_sent.append(float(msg.time_boot_ms) / 1000.0 - self.booted)
        if not self.px4 and (self.mode != "GUIDED" or self.landed or not self.armed):
            return  # ArduPilot ignores position targets outside GUIDED and while landed
        if int(msg.coordinate_frame) != MAV.MAV_FRAME_LOCAL_NED:
            self.statustext("SET_POSITION_TARGET_LOCAL_NED coordinate frame unsupported", 2)
            return
        off = np.array([0.0, 0.0, self.rest_z])
        with self.lock:
            self.sp_time = t
            self.sp_pos = np.array([msg.x, msg.y, msg.z]) - off if not mask & 0b111 else None
            self.sp_vel = np.array([msg.vx, msg.vy, msg.vz]) if not mask & 0b111000 else \
                np.zeros(3)
            self.sp_acc = np.array([msg.afx, msg.afy, msg.afz]) if not mask & 0b111000000 else \
                np.zeros(3)
            self.sp_yaw = float(msg.yaw) if not mask & 1024 else None
            self.sp_yaw_rate = float(msg.yaw_rate) if not mask & 2048 else 0.0
            if self.sp_pos is None:
                self.sp_pos = self.p.copy()

    def command(self, msg) -> None:  # type: ignore[no-untyped-def]
        cmd = int(msg.command)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if cmd == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            self.arm_command(cmd, msg.param1 >= 0.5)
        elif cmd == MAV.MAV_CMD_DO_SET_MODE:
            if self.px4:
                main, sub = int(msg.param2), int(msg.param3)
                number = (main << 16) | (sub << 24)
            else:
                number = int(msg.param2)
            self.set_mode_number(number, cmd)
        elif cmd == MAV.MAV_CMD_NAV_TAKEOFF:
            alt = float(msg.param7)
            if not self.px4 and (self.mode != "GUIDED" or not self.armed):
                self.note(f"takeoff refused (mode {self.mode}, armed {self.armed})")
                self.ack(cmd, MAV.MAV_RESULT_FAILED)
                return
            if not self.armed:
                self.ack(cmd, MAV.MAV_RESULT_DENIED)
                return
            self.takeoff_alt = alt
            self.note(f"takeoff to {alt:g} m")
            if self.px4:
                self.mode = "TAKEOFF"
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
        elif cmd in (MAV.MAV_CMD_NAV_LAND, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            self.enter("LAND" if cmd == MAV.MAV_CMD_NAV_LAND else "RTL")
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
        elif cmd == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.ack(cmd, self.set_interval(int(msg.param1), float(msg.param2),
                                            float(msg.param3)))
        elif cmd == MAV.MAV_CMD_REQUEST_MESSAGE:
            mid = int(msg.param1)
            ok = self.available(mid) or (mid == mv.MSG_GIMBAL_MANAGER_INFORMATION
                                         and self.gimbal is not None and self.gimbal.kind == "v2")
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED if ok else
                     MAV.MAV_RESULT_DENIED if self.px4 else MAV.MAV_RESULT_FAILED)
            if ok:
                self.send_message(mid)
        elif cmd in (MAV.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, MAV.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                     MAV.MAV_CMD_DO_MOUNT_CONTROL):
            self.gimbal_command(cmd, msg, src)
        elif cmd in (MAV.MAV_CMD_IMAGE_START_CAPTURE, MAV.MAV_CMD_DO_DIGICAM_CONTROL):
            self.captures += 1
            self.note(f"capture {self.captures}")
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
        else:
            self.ack(cmd, MAV.MAV_RESULT_UNSUPPORTED)

    def available(self, mid: int) -> bool:
        """A message this vehicle can send now."""
        if mid in (mv.MSG_ATTITUDE, mv.MSG_EXTENDED_SYS_STATE):
            return True
        if mid == mv.MSG_LOCAL_POSITION_NED:
            return self.ready or (self.px4 and self.origin_set)
        if mid == mv.MSG_GPS_GLOBAL_ORIGIN:
            return self.origin_set
        if mid == (mv.MSG_ESTIMATOR_STATUS if self.px4 else mv.MSG_EKF_STATUS_REPORT):
            return True
        if mid == mv.MSG_HOME_POSITION:
            return self.home_set
        if mid in (mv.MSG_BATTERY_STATUS, mv.MSG_SYS_STATUS):
            return True
        if mid == mv.MSG_GLOBAL_POSITION_INT:
            return self.origin_set
        if mid == mv.MSG_GIMBAL_DEVICE_ATTITUDE_STATUS:
            return self.gimbal is not None and self.gimbal.kind == "v2"
        if mid == mv.MSG_MOUNT_STATUS:
            return self.gimbal is not None and self.gimbal.kind == "mount"
        return False

    def known(self, mid: int) -> bool:
        """A message id this autopilot has a stream for (sent once it is available)."""
        if mid == mv.MSG_MOUNT_STATUS:
            return not self.px4 and self.gimbal is not None and self.gimbal.kind == "mount"
        return mid in mv.MSG_NAMES

    def set_interval(self, mid: int, interval_us: float, param3: float) -> int:
        if not self.opt.intervals:
            return MAV.MAV_RESULT_UNSUPPORTED
        bad = MAV.MAV_RESULT_FAILED if self.px4 else MAV.MAV_RESULT_DENIED
        if not self.px4 and param3 == 0 and not self.known(mid):
            # ArduPilot's SITL says so (GCS_Common.cpp, set_message_interval; a board only
            # answers DENIED)
            self.statustext(f"No ap_message for mavlink id ({mid})", MAV.MAV_SEVERITY_INFO)
        if param3 != 0 or not self.known(mid) or (interval_us < 0 and interval_us != -1):
            return bad
        if interval_us == -1:
            self.intervals.pop(mid, None)
        else:
            period = 1.0 if interval_us == 0 else max(interval_us * 1e-6, 1.0 / self.opt.rate)
            self.intervals[mid] = 1.0 / period
        self.note(f"interval {mv.MSG_NAMES.get(mid, mid)} {self.intervals.get(mid, 0):g} Hz")
        return MAV.MAV_RESULT_ACCEPTED

    def data_stream(self, stream: int, rate: int, start: int) -> None:
        mids = [m for m, s in mv.DATA_STREAM_OF.items()
                if (s == stream or stream == MAV.MAV_DATA_STREAM_ALL) and self.known(m)]
        for m in mids:
            if start and rate > 0:
                self.intervals[m] = float(rate)
            else:
                self.intervals.pop(m, None)
        self.note(f"data stream {stream} {rate if start else 0} Hz")

    def send_streams(self) -> None:
        t = self.now()
        for mid, hz in list(self.intervals.items()):
            if hz <= 0 or t < self.due.get(mid, 0.0):
                continue
            self.due[mid] = max(self.due.get(mid, 0.0) + 1.0 / hz, t - 0.5 / hz)
            if self.available(mid):
                self.send_message(mid)

    def send_message(self, mid: int) -> None:
        if self.muted:
            return
        ms = int(self.now() * 1000) & 0xFFFFFFFF
        m = self.conn.mav
        if mid == mv.MSG_LOCAL_POSITION_NED:
            p = np.full(3, np.nan) if self.corrupt else self.local
            m.local_position_ned_send(ms, *p, *self.v)
        elif mid == mv.MSG_ATTITUDE:
            m.attitude_send(ms, 0.0, 0.0, self.yaw, 0.0, 0.0, self.yaw_speed)
        elif mid == mv.MSG_EXTENDED_SYS_STATE:
            st = MAV.MAV_LANDED_STATE_ON_GROUND if self.landed else MAV.MAV_LANDED_STATE_IN_AIR
            m.extended_sys_state_send(0, st)
        elif mid in (mv.MSG_ESTIMATOR_STATUS, mv.MSG_EKF_STATUS_REPORT):
            flags = mv.EKF_USABLE | 16 if self.ready else (1 if self.origin_set else 1024)
            if self.px4 and self.landed:
                flags |= 128  # PX4: const_pos_mode whenever at rest (ekf_helper.cpp)
            if mid == mv.MSG_ESTIMATOR_STATUS:
                m.estimator_status_send(ms * 1000, flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0, 0.5, 0.5)
            else:
                m.ekf_status_report_send(flags, 0.1, 0.1, 0.1, 0.1, 0.0)
        elif mid == mv.MSG_GPS_GLOBAL_ORIGIN:
            lat, lon, alt = self.origin_lla()
            m.gps_global_origin_send(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                     int(round(alt * 1000)))
        elif mid == mv.MSG_HOME_POSITION:
            h = self.home + np.array([0.0, 0.0, self.rest_z])
            lat, lon, alt = self.origin_lla()
            m.home_position_send(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                 int(round((alt - h[2]) * 1000)), *map(float, h),
                                 [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        elif mid == mv.MSG_GLOBAL_POSITION_INT:
            # the estimate on Earth: the physics frame's ground is at lla (z = 0, NED)
            n, e, d = map(float, self.p)
            lat, lon, alt = self.lla
            lat_e = lat + math.degrees(n / 6378137.0)
            lon_e = lon + math.degrees(e / (6378137.0 * math.cos(math.radians(lat))))
            m.global_position_int_send(ms, int(round(lat_e * 1e7)), int(round(lon_e * 1e7)),
                                       int(round((alt - d) * 1000)),
                                       int(round((self.home[2] - d) * 1000)),
                                       *(int(round(c * 100)) for c in self.v), 65535)
        elif mid == mv.MSG_GIMBAL_DEVICE_ATTITUDE_STATUS and self.gimbal is not None:
            q = [math.cos(self.gimbal.pitch / 2), 0.0, math.sin(self.gimbal.pitch / 2), 0.0]
            m.gimbal_device_attitude_status_send(0, 0, ms, 0, q, 0.0, 0.0, 0.0, 0)
        elif mid == mv.MSG_MOUNT_STATUS and self.gimbal is not None:
            m.mount_status_send(0, 0, int(round(math.degrees(self.gimbal.pitch) * 100)), 0, 0,
                                MAV.MAV_MOUNT_MODE_MAVLINK_TARGETING)
        elif mid == mv.MSG_BATTERY_STATUS:
            cells = [int(self.voltage() / 4 * 1000)] * 4 + [65535] * 6
            m.battery_status_send(0, MAV.MAV_BATTERY_FUNCTION_ALL, MAV.MAV_BATTERY_TYPE_LIPO,
                                  32767, cells, 1000, -1, -1, int(round(self.battery)))
        elif mid == mv.MSG_SYS_STATUS:
            m.sys_status_send(0, 0, 0, 0, int(self.voltage() * 1000), 1000,
                              int(round(self.battery)), 0, 0, 0, 0, 0, 0)
        elif mid == mv.MSG_GIMBAL_MANAGER_INFORMATION and self.gimbal is not None:
            m.gimbal_manager_information_send(ms, 0, 1, 0.0, 0.0, self.gimbal.lo, self.gimbal.hi,
                                              -math.pi, math.pi)

    def send_heartbeat(self) -> None:
        if self.muted:
            return
        base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= MAV.MAV_MODE_FLAG_SAFETY_ARMED
        ap = mv.AUTOPILOT_PX4 if self.px4 else mv.AUTOPILOT_ARDUPILOT
        # PX4: UNINIT until the preflight checks pass (commander); ArduPilot: STANDBY on the ground
        state = MAV.MAV_STATE_ACTIVE if self.armed else (
            MAV.MAV_STATE_STANDBY if (self.ready and self.opt.standby) or not self.px4 else
            MAV.MAV_STATE_UNINIT)
        self.conn.mav.heartbeat_send(self.opt.vehicle_type, ap, base, self.custom_mode(), state)

    def poll(self) -> None:
        while True:
            try:
                msg = self.conn.recv_match(blocking=False)
            except OSError:  # nobody listening yet on the ground station's port
                return
            if msg is None:
                return
            if msg.get_type() == "BAD_DATA":
                continue
            self.handle(msg)
