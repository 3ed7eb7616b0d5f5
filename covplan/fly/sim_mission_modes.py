"""The built-in fleet's mission commands and mode changes, as each autopilot answers them.

A mixin of :class:`covplan.fly.sim_mission.SimMission` (cut out of it to keep the class small):
arming in a mission mode, ``DO_SET_MODE`` to MISSION / AUTO and ``MISSION_START``, with the
refusals PX4's commander and ArduPilot's mode_auto give (source lines at each branch).
"""
from __future__ import annotations

from typing import Any

from covplan.fly import _mavlink as mv
from covplan.io import mavitems as mi

MAV = mv.MAV


class MissionModes:
    """Needs from its host: ``v`` (the vehicle), ``px4``, ``has_mission()``, ``_reset_run()``,
    ``_start()``."""

    v: Any
    px4: bool
    has_mission: Any
    _reset_run: Any
    _start: Any

    def _command(self, msg: Any) -> bool:
        v = self.v
        cmd = int(msg.command)
        if cmd == MAV.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 >= 0.5 \
                and v.mode == "AUTO" and not v.armed:
            v.statustext("Arm: Mode not armable")
            v.ack(cmd, MAV.MAV_RESULT_FAILED)
            return True
        if cmd == MAV.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 >= 0.5 and self.px4 \
                and v.mode == "MISSION" and not v.armed and not self.has_mission():
            # PX4: MISSION needs a valid mission to arm in (modeCheck.cpp:129-141, an event
            # only); arm() then refuses (Commander.cpp:647-652), answered TEMPORARILY_REJECTED
            # (Commander.cpp:1023-1024)
            v.statustext("Arming denied: Resolve system health failures first")
            v.ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED)
            return True
        if cmd == MAV.MAV_CMD_DO_SET_MODE:
            number = ((int(msg.param2) << 16) | (int(msg.param3) << 24)) if self.px4 \
                else int(msg.param2)
            name = mv.mode_name(v.autopilot, number)
            if name in ("MISSION", "AUTO"):
                self._enter_auto(name, cmd, msg.get_srcComponent())
                return True
            return False
        if cmd == mi.MISSION_START:
            if not self.has_mission():
                if self.px4:  # Commander.cpp:1176-1199
                    v.statustext("Mission start denied! No valid mission")
                    v.ack(cmd, MAV.MAV_RESULT_DENIED)
                else:
                    v.statustext("Missing mission")
                    v.ack(cmd, MAV.MAV_RESULT_FAILED)
            elif self.px4:  # Commander.cpp:1185-1189: MISSION, and armed
                self._enter_auto("MISSION", None)
                if v.armed:
                    v.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
                else:
                    v.arm_command(cmd, True)  # answers the command with the arming's result
            elif v.mode != "AUTO" or not v.armed:
                v.ack(cmd, MAV.MAV_RESULT_FAILED)
            else:
                self._start()
                v.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
            return True
        return False

    def _enter_auto(self, name: str, cmd: int | None, source_compid: int = 0) -> None:
        v = self.v
        if self.px4 and not v.armed:
            # PX4 always allows a mode change while disarmed (UserModeIntention.cpp:54-55),
            # a mission or not: the arming check refuses later (see _command)
            v.enter(name)
            self._reset_run()
            if cmd is not None:
                v.ack(cmd, MAV.MAV_RESULT_ACCEPTED)
            return
        if self.px4 and not self.has_mission():
            # armed: the mode cannot run (modeCheck.cpp:141); Commander.cpp:962-978 answers
            # TEMPORARILY_REJECTED and says so only to a mission planner (compid 190)
            if source_compid == MAV.MAV_COMP_ID_MISSIONPLANNER:
                v.statustext("Switching to Mission is currently not available")
            if cmd is not None:
                v.ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED)
            return
        if not self.has_mission():
            v.statustext("Mode change to AUTO failed: no mission")
            if cmd is not None:
                v.ack(cmd, MAV.MAV_RESULT_FAILED)
            return
        v.enter(name)
        self._reset_run()
        if v.armed and not v.landed:
            self._start()  # switched to while flying: the mission runs from its start
        if cmd is not None:
            v.ack(cmd, MAV.MAV_RESULT_ACCEPTED)

