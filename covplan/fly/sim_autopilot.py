"""The simulated autopilot's own behaviour, both flavours (covplan.fly.sim): the estimator
that takes its time, arming and its refusals, modes and their refusals, a pilot's mode
switch, the gimbal manager / mount, and the battery with the autopilot's failsafe.

A mixin of covplan.fly.sim_vehicle.SimVehicle, whose state it reads and writes.
"""

from __future__ import annotations

import math

import numpy as np

from covplan.fly import _mavlink as mv

MAV = mv.MAV
# ArduCopter's battery failsafe actions (BATT_FS_LOW_ACT / BATT_FS_CRT_ACT) as the modes this
# fleet has: SmartRTL falls back as its name says, Brake or Land lands; 5 (terminate) and 6
# (DO_LAND_START) are not modelled
ARDU_BATT_ACTIONS = {1: "LAND", 2: "RTL", 3: "RTL", 4: "LAND", 7: "LAND"}


# PX4's offboard-loss actions (commander failsafe.cpp:280-326, fromOffboardLossActParam, and
# 43-83, fromNavDllOrRclActParam) as the modes this fleet has: COM_OBL_RC_ACT 0-2 (position,
# altitude, stabilized: they need RC, so without RC NAV_RCL_ACT's, failsafe.cpp:664-677),
# 3 Return, 4 Land, 5 Hold, 6 Terminate and 7 Disarm (both: the motors stop)
PX4_OBL_ACTIONS = {3: "RTL", 4: "LAND", 5: "LOITER", 6: "DISARM", 7: "DISARM"}
PX4_RCL_ACTIONS = {1: "LOITER", 2: "RTL", 3: "LAND", 5: "DISARM", 6: "DISARM"}


class SimAutopilot:
    """How a SimVehicle's autopilot (``px4`` or not: ArduPilot) answers and acts."""

    def offboard_failsafe(self, t: float) -> bool:
        """PX4's offboard loss, as its commander has it (a mode fallback of the failsafe
        framework). True when it changed the mode now. The stream's silence for COM_OF_LOSS_T
        (offboardCheck.cpp:45-66) is offboard_control_signal_lost; the fallback takes
        COM_OBL_RC_ACT's action at once (failsafe.cpp:636-641 registers it with
        UserTakeoverAllowed::Always, and only an Auto takeover starts COM_FAIL_ACT_T's Hold
        delay, framework.cpp:351-355), "Failsafe activated" (framework.cpp:292-295); without RC
        position, altitude and stabilized give way to NAV_RCL_ACT's (default 2: Return). The
        fallback is cleared when the condition clears (ClearCondition::WhenConditionClears,
        framework.h:198, framework.cpp:376-406) and the user's intended mode, still Offboard
        (failsafe.cpp:707-718), comes back: a stream that resumes takes the vehicle back into
        OFFBOARD. Any mode change of its own (a command, a pilot) ends that."""
        lost = t - self.sp_time > self.params["COM_OF_LOSS_T"]
        if self.failsafe is not None:
            if self.mode != self.failsafe:  # left it otherwise (its battery failsafe, landed)
                self.failsafe = None
            elif not lost and self.armed:  # the stream is back: the user's mode again
                self.failsafe = None
                self.enter("OFFBOARD")
                return True
            return False
        if self.mode != "OFFBOARD" or not lost or not self.armed:
            return False
        act = int(self.params["COM_OBL_RC_ACT"])
        mode = PX4_OBL_ACTIONS.get(act) if act in PX4_OBL_ACTIONS else \
            PX4_RCL_ACTIONS.get(int(self.params["NAV_RCL_ACT"]), "RTL")
        self.statustext("Failsafe activated")
        self.note(f"offboard lost: {mode}")
        if mode == "DISARM":
            self.armed = False
            self.note("disarmed (offboard-loss failsafe)")
            return True
        self.enter(mode)
        self.failsafe = mode
        return True

    def guided_target(self, t: float) -> tuple:
        """ArduCopter's GUIDED position-velocity-acceleration target (mode_guided.cpp
        posvelaccel_control_run, 884-937): each cycle the position controller moves the target
        on by its velocity and acceleration (AC_PosControl.cpp:628-636,
        update_pos_vel_accel_xy), and after GUID_TIMEOUT s without an update (3 s,
        Parameters.cpp:982-988) it zeroes the velocity and acceleration targets
        (mode_guided.cpp:896-904): the vehicle stops and holds where its target got. No mode
        change, no failsafe."""
        with self.lock:
            p, v, a = self.sp_pos.copy(), self.sp_vel.copy(), self.sp_acc.copy()
            yaw, rate = self.sp_yaw, self.sp_yaw_rate
        tau = min(max(t - self.sp_time, 0.0), self.params["GUID_TIMEOUT"])
        goal = p + v * tau + 0.5 * a * tau * tau
        if t - self.sp_time > self.params["GUID_TIMEOUT"]:
            if not self.guided_stopped:
                self.guided_stopped = True
                self.note(f"no target for {self.params['GUID_TIMEOUT']:g} s: holding")
            return goal, np.zeros(3), np.zeros(3), yaw, 0.0
        self.guided_stopped = False
        return goal, v + a * tau, a, yaw, rate

    def estimator(self) -> None:
        t = self.now()
        if not self.origin_set and t >= self.origin_delay:
            self.origin_set = True
            self.note("EKF origin set")
            if not self.px4:
                self.statustext("EKF3 IMU0 origin set", 6)
                self.send_message(mv.MSG_GPS_GLOBAL_ORIGIN)  # ArduPilot sends it once, unasked
        if not self.ready and self.origin_set and t >= self.opt.ready_delay:
            self.ready = True
            self.home_set = True
            self.home = self.p.copy()
            self.note("estimator ready")
            if not self.px4:
                self.statustext("EKF3 IMU0 is using GPS", 6)
                self.send_message(mv.MSG_HOME_POSITION)

    def arm_command(self, cmd: int, arm: bool) -> None:
        if not arm:
            self.armed = False
            self.note("disarmed")
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
            return
        self.note("arm requested")
        refused = MAV.MAV_RESULT_TEMPORARILY_REJECTED if self.px4 else MAV.MAV_RESULT_FAILED
        if self.opt.deny_arm:
            self.statustext("Arming denied: safety switch engaged")
            self.ack(cmd, MAV.MAV_RESULT_DENIED)
        elif self.px4 and self.mode == "OFFBOARD" and \
                self.now() - self.sp_time > self.params["COM_OF_LOSS_T"]:
            # PX4 takes OFFBOARD while disarmed without a stream, but will not arm in it
            self.statustext("Arming denied: offboard signal lost")
            self.ack(cmd, refused)
        elif not self.ready:
            self.statustext("Preflight Fail: ekf2 missing data" if self.px4 else
                            "PreArm: Need Position Estimate")
            self.ack(cmd, refused)
        elif self.refusals > 0:
            self.refusals -= 1
            self.statustext("Preflight Fail: heading estimate not stable" if self.px4 else
                            "PreArm: AHRS: waiting for home")
            self.ack(cmd, refused)
        else:
            self.armed = True
            self.battery_level_at_arming = self.battery_level
            self.hold_at = self.p.copy()
            self.vel_int[:] = 0.0
            self.note("armed")
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)

    def set_mode_number(self, number: int, cmd: int, ack: bool = True) -> None:
        name = mv.mode_name(self.autopilot, number)
        known = mv.PX4_MODES if self.px4 else mv.ARDU_MODES
        if name not in known:
            if ack:
                self.ack(cmd, MAV.MAV_RESULT_UNSUPPORTED)
            return
        if name in ("OFFBOARD", "GUIDED", "LOITER", "RTL") and not self.ready:
            self.statustext(f"Mode change to {name} failed: requires position")
            if ack:
                self.ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED if self.px4 else
                         MAV.MAV_RESULT_FAILED)
            return
        if self.px4 and name == "OFFBOARD" and self.armed and \
                self.now() - self.sp_time > self.params["COM_OF_LOSS_T"]:
            self.statustext("Switching to Offboard rejected: no offboard signal")
            self.note("offboard refused: no setpoint stream")
            if ack:
                self.ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED)
            return
        self.enter(name)
        if ack:
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)

    def enter(self, name: str) -> None:
        if name != self.mode:
            self.note(f"mode {name}")
            # the true pose when a mode was first entered: local NED x, y, z (m), yaw (rad)
            self.at_mode.setdefault(name, (*self.local, self.yaw))
        self.mode = name
        self.failsafe = None  # a mode taken: no offboard-loss fallback to clear any more
        self.hold_at = self.p.copy()
        self.rtl_stage = 0
        if name == "GUIDED":
            self.sp_pos = None

    def pilot(self, mode: str) -> None:
        """A pilot flips the RC mode switch: the vehicle takes that mode at once, whatever the
        ground station streams (PX4: POSCTL / ALTCTL / MANUAL ...; ArduPilot: LOITER ...)."""
        self.note(f"pilot switch: {mode}")
        self.enter(mode)

    def gimbal_command(self, cmd: int, msg, src: tuple[int, int]) -> None:  # type: ignore[no-untyped-def]
        g = self.gimbal
        if self.px4 and (g is None or g.kind != "v2"):
            return  # no gimbal module running: PX4 forwards these and nobody ACKs them
        none = MAV.MAV_RESULT_FAILED  # ArduPilot without that mount backend
        if cmd == MAV.MAV_CMD_DO_MOUNT_CONTROL:
            if g is None or g.kind != "mount" or self.px4:
                self.ack(cmd, none)
            elif int(msg.param7) != MAV.MAV_MOUNT_MODE_MAVLINK_TARGETING or abs(msg.param1) > 90:
                self.ack(cmd, MAV.MAV_RESULT_FAILED)
            else:
                g.aim(float(msg.param1))
                self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
            return
        if g is None or g.kind != "v2":
            self.ack(cmd, none)
            return
        if cmd == MAV.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE:
            sysid, compid = int(msg.param1), int(msg.param2)
            if sysid >= 0 and compid >= 0:
                g.primary = (sysid, compid)
            elif sysid == -3 and g.primary == src:
                g.primary = (0, 0)
            self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
            return
        if self.px4 and g.primary != src:  # PX4's gimbal manager: primary control only
            self.ack(cmd, MAV.MAV_RESULT_DENIED)
            return
        if math.isnan(msg.param1) or (not self.px4 and math.isnan(msg.param2)):
            self.ack(cmd, MAV.MAV_RESULT_FAILED)
            return
        g.aim(float(msg.param1))
        self.ack(cmd, MAV.MAV_RESULT_ACCEPTED)

    def battery_step(self, dt: float) -> None:
        """Drain while armed; the autopilot's own failsafe when a level is crossed."""
        if not self.armed:
            return
        self.battery = max(0.0, self.battery - self.battery_drain * dt)
        pr = self.params
        if self.px4:  # commander: warning levels from the state of charge (BAT_*_THR)
            frac = self.battery / 100.0
            level = 3 if frac < pr["BAT_EMERGEN_THR"] else 2 if frac < pr["BAT_CRIT_THR"] else \
                1 if frac < pr["BAT_LOW_THR"] else 0
            if level <= self.battery_level:
                return
            self.battery_level = level
            self.statustext(("Low battery", "Critical battery", "Emergency battery level")[level - 1],
                            2)
            act = int(pr["COM_LOW_BAT_ACT"]) if level > self.battery_level_at_arming else 0
            mode = None
            if level == 2:
                mode = {1: "RTL", 3: "RTL", 2: "LAND"}.get(act)
            elif level == 3:
                mode = {1: "RTL", 2: "LAND", 3: "LAND"}.get(act)
            if mode is not None and not self.landed and self.mode != mode and \
                    not (mode == "RTL" and self.mode == "LAND"):  # landing is the severer
                self.statustext(f"Failsafe activated: battery {('', '', 'critical', 'emergency')[level]}, "
                                f"{'returning' if mode == 'RTL' else 'landing'}")
                self.enter(mode)
            return
        # ArduPilot AP_BattMonitor: capacity thresholds in mAh remaining (0 = off)
        cap = pr["BATT_CAPACITY"]
        remaining = cap * self.battery / 100.0
        level = 2 if 0 < remaining < pr["BATT_CRT_MAH"] else \
            1 if 0 < remaining < pr["BATT_LOW_MAH"] else 0
        if level <= self.battery_level:
            return
        self.battery_level = level
        self.statustext(f"Battery 1 is {('', 'low', 'critical')[level]} {self.voltage():.2f}V "
                        f"used {cap - remaining:.0f} mAh")
        act = int(pr["BATT_FS_CRT_ACT" if level == 2 else "BATT_FS_LOW_ACT"])
        mode = ARDU_BATT_ACTIONS.get(act)
        if mode is not None and not self.landed and self.mode != mode:
            self.enter(mode)

    def voltage(self) -> float:
        """A 4S pack: 3.5 V per cell empty, 4.2 V full (V)."""
        return 4 * (3.5 + 0.7 * self.battery / 100.0)
