"""The simulated fleet's mission protocol and AUTO / MISSION flight, built to the autopilots'
behaviour (PX4 src/modules/mavlink/mavlink_mission.cpp and navigator; ArduPilot
libraries/GCS_MAVLink/MissionItemProtocol*.cpp and AP_Mission):

Upload, PX4: MISSION_COUNT starts the transfer and MISSION_REQUEST_INT asks for item 0; the
request is repeated every 250 ms until that item arrives; an item with another seq is ignored;
5 s without a message ends the transfer ("Operation timeout"); the last item is answered with
MISSION_ACK ACCEPTED, and so is a repeat of it. Fence items other than polygon vertices, a
polygon of fewer than 3 vertices, fence items in a mission or DO items in a global frame are
refused (MISSION_ACK ERROR / UNSUPPORTED_FRAME).
Upload, ArduPilot: MISSION_COUNT (re)starts the transfer and MISSION_REQUEST (not _INT) asks
for each item, repeated every 1 s; an unexpected seq is answered MISSION_ACK INVALID_SEQUENCE;
8 s without an item cancels (MISSION_ACK OPERATION_CANCELLED, "Mission upload timeout"); the
last item brings "Flight plan received" and MISSION_ACK ACCEPTED. Seq 0 of a mission is home:
a download of it returns the vehicle's own home.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT seq -> MISSION_ITEM_INT
(PX4: only the expected seq or a repeat of the last, else MISSION_ACK ERROR; ArduPilot: any
seq, out of range answered with MISSION_COUNT and INVALID_SEQUENCE; refused while uploading).

Flight: PX4 flies the mission from item 0 when it is armed in MISSION (main 4, sub 4); ArduPilot
refuses to arm in AUTO (mode 3) and starts from item 1 on MAV_CMD_MISSION_START once armed (in
GUIDED, then AUTO). A waypoint is reached within its acceptance radius (PX4: param 2, and the
heading within 12 deg of param 4), then held for param 1 s; PX4 sends MISSION_CURRENT on every
change and at 1 Hz; ArduCopter only at the rate asked (MAV_CMD_SET_MESSAGE_INTERVAL, or
REQUEST_DATA_STREAM EXTENDED_STATUS, the group that carries it: GCS_MAVLink_Parameters.cpp:
239-248, default rate 0 on Copter, :59-69). MISSION_ITEM_REACHED is sent once the hold is
over, with the next item made current
(PX4: the hold is part of "reached", navigator/mission_block.cpp:418-427 and :505, then
mission_base.cpp:336-346; ArduPilot Copter: ArduCopter/mode_auto.cpp:2230-2254). PX4 runs a
DO item when it reaches it; ArduPilot runs the DO items after a nav item when that nav item
starts. DO_CHANGE_SPEED sets the leg speed, CONDITION_YAW (ArduPilot) the heading,
DO_GIMBAL_MANAGER_PITCHYAW /
DO_MOUNT_CONTROL the camera pitch, IMAGE_START_CAPTURE takes a picture (logged); NAV_LAND flies
over its point and descends, NAV_RETURN_TO_LAUNCH enters RTL. The vehicle follows each leg as
a point moving at the leg speed (with that velocity as feed-forward).

PARAM_SET of the fence altitude limit (PX4 GF_MAX_VER_DIST, ArduPilot FENCE_ALT_MAX) and of
PX4's NAV_MC_ALT_RAD (default 0.8 m) is answered with PARAM_VALUE; other parameters are
ignored, as an autopilot ignores unknown names. A PX4 waypoint is reached within its param 2
across and within NAV_MC_ALT_RAD in height (navigator/mission_block.cpp:373), a PX4 takeoff
above its altitude less min(NAV_MC_ALT_RAD, half its height) (:182-205); an ArduPilot waypoint
within its radius in 3D.

PX4's home altitude and its fence (``home_jumps``): for 120 s after takeoff PX4 moves its home
altitude when GPS and baro altitude disagree by more than 1 m (commander/HomePosition.cpp:
369-403, HomePosition.hpp:57-58); here each (t, dz) puts home dz m above where it was at
takeoff, t s after takeoff (within those 120 s). A relative item's target takes the home of
the moment it starts (navigator/mission_block.cpp:627, :845-858) and follows every later move
(mission_base.cpp:1460-1484), its "reached" test too (mission_block.cpp:169-205); an AMSL
item's neither. With GF_MAX_VER_DIST > 0 a vehicle
whose height above home reaches it says "Geofence: exceeding maximum altitude above Home"
and holds (navigator/geofence.cpp:366-376, GF_PREDICT 0 and GF_ACTION 2 by default).
And PX4 flies a mission's headings only 1 s after the vehicle first was 1.5 m above the ground
(its heading aligned in flight: ekf2 mag_control.cpp:370-386, ekf.h:247-256,
FlightTaskAuto.cpp:470-477); until then it keeps its heading and no waypoint waits for one.

Fault injection: ``drop_items`` lists mission seq numbers whose MISSION_ITEM_INT the vehicle
loses the first time it arrives, ``ignore_counts`` how many MISSION_COUNTs it loses (a lossy
link).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly.frames import wrap_pi
from covplan.fly.sim_mission_modes import MissionModes
from covplan.fly.sim_mission_px4 import NAV_MC_ALT_RAD, Px4Navigator
from covplan.fly.sim_mission_transfer import MissionTransfer
from covplan.io import mavitems as mi
from covplan.io.geo import Geo, lla_to_world, world_to_lla
from covplan.io.mavitems import MavItem

MAV = mv.MAV


@dataclass(frozen=True)
class SimMissionOptions:
    """drop_items: mission seq numbers whose MISSION_ITEM_INT is lost the first time.
    ignore_counts: how many MISSION_COUNTs are lost before one arrives.
    acceptance_radius: m, when an item gives none (PX4 NAV_ACC_RAD / ArduPilot WPNAV_RADIUS
    stand-in). speed: m/s of the legs until a DO_CHANGE_SPEED. takeoff_speed: m/s.
    yaw_acceptance: deg, PX4's heading condition for reaching a waypoint (MIS_YAW_ERR).
    home_jumps: PX4's home altitude corrections, (t s after takeoff, dz m above the home at
    takeoff) each (see the module docstring)."""

    drop_items: tuple[int, ...] = ()
    ignore_counts: int = 0
    acceptance_radius: float = 0.3
    speed: float = 1.0
    takeoff_speed: float = 1.0
    yaw_acceptance: float = 12.0
    home_jumps: tuple[tuple[float, float], ...] = ()




class SimMission(MissionModes, MissionTransfer, Px4Navigator):
    """One simulated vehicle's mission store, protocol state machine and AUTO executor."""

    def __init__(self, v: Any, opt: SimMissionOptions) -> None:
        self.v = v
        self.px4 = v.autopilot == "px4"
        self.origin = Geo(v.lla[0], v.lla[1], v.lla[2], 90.0)  # the physics frame's ENU
        self.opt = opt
        self.items: dict[int, list[MavItem]] = {mi.MISSION_TYPE_MISSION: [],
                                                mi.MISSION_TYPE_FENCE: []}
        self.rx: dict[str, Any] | None = None  # an upload in progress
        self.tx: dict[str, Any] | None = None  # a download in progress (PX4's SENDLIST)
        self.last_rx_done: tuple[int, int] | None = None  # (type, count) of the last upload
        self.dropped: set[int] = set()
        self.counts_lost = 0
        self.captures: list[tuple[float, tuple[float, float, float]]] = []
        self.gimbal_pitch = 0.0
        # the parameters PARAM_SET may change: the fence's altitude limit, m above home
        self.params = v.params
        self.params.setdefault("GF_MAX_VER_DIST" if self.px4 else "FENCE_ALT_MAX",
                               0.0 if self.px4 else 100.0)
        if self.px4:  # and the waypoints' vertical acceptance (navigator_params.c:115)
            self.params.setdefault("NAV_MC_ALT_RAD", NAV_MC_ALT_RAD)
        self.settable = {"GF_MAX_VER_DIST", "NAV_MC_ALT_RAD"} if self.px4 else {"FENCE_ALT_MAX"}
        self._reset_run()
        self._last_current_sent = -1e9
        # Hz of MISSION_CURRENT: PX4 1 Hz and on every change; ArduPilot only when asked
        self.current_hz = 1.0 if self.px4 else 0.0
        self._px4_state()

    # ------------------------------------------------------------------ helpers
    def _reset_run(self) -> None:
        self.started = False
        self.seq = -1  # the active nav item
        self.leg: dict[str, Any] | None = None
        self.speed = self.opt.speed
        self.yaw_t: float | None = None
        self.done = False

    def _now(self) -> float:
        return time.monotonic()

    def _send(self, name: str, *args: object) -> None:
        if not self.v.muted:
            getattr(self.v.conn.mav, name)(*args)

    def ned_of(self, it: MavItem) -> np.ndarray:
        """The local NED point of a global item (relative altitudes above this vehicle's home
        of the moment)."""
        enu = lla_to_world(np.array([[it.x, it.y, self.origin.alt]]), self.origin)[0]
        if it.frame in (mi.FRAME_GLOBAL_RELATIVE_ALT, mi.FRAME_GLOBAL_RELATIVE_ALT_INT):
            up = -float(self.v.home[2]) + it.z
        else:
            up = it.z - self.origin.alt
        return np.array([enu[1], enu[0], -up])

    def home_item(self) -> MavItem:
        h = self.v.home
        lla = world_to_lla(np.array([[h[1], h[0], -h[2]]]), self.origin)[0]
        return MavItem(mi.NAV_WAYPOINT, mi.FRAME_GLOBAL, (0.0, 0.0, 0.0, 0.0), float(lla[0]),
                       float(lla[1]), float(lla[2]))

    def has_mission(self) -> bool:
        return len(self.items[mi.MISSION_TYPE_MISSION]) > (0 if self.px4 else 1)

    # ------------------------------------------------------------------ inbound
    def handle(self, msg: Any) -> bool:
        """Handle what is ours; True when the message was consumed."""
        kind = msg.get_type()
        if getattr(msg, "target_system", None) not in (None, 0, self.v.sysid):
            return False
        if self.transfer(msg):
            return True
        if kind == "PARAM_SET":
            name = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
            name = name.rstrip("\x00")
            if name not in self.settable:
                return True  # not one we simulate changing: no answer
            self.params[name] = float(msg.param_value)
            self.v.note(f"param {name} = {msg.param_value:g}")
            self._send("param_value_send", name.encode(), self.params[name],
                       MAV.MAV_PARAM_TYPE_REAL32, len(self.params), list(self.params).index(name))
        elif kind == "COMMAND_LONG" and not self.px4 \
                and int(msg.command) == MAV.MAV_CMD_SET_MESSAGE_INTERVAL \
                and int(msg.param1) == MAV.MAVLINK_MSG_ID_MISSION_CURRENT:
            self.v.ack(int(msg.command), self._current_interval(float(msg.param2),
                                                                float(msg.param3)))
        elif kind == "REQUEST_DATA_STREAM" and not self.px4 and int(msg.req_stream_id) in (
                MAV.MAV_DATA_STREAM_EXTENDED_STATUS, MAV.MAV_DATA_STREAM_ALL):
            self.current_hz = float(msg.req_message_rate) if msg.start_stop else 0.0
            return False  # the vehicle's own streams of that group too
        elif kind == "COMMAND_LONG":
            return self._command(msg)
        elif kind == "SET_MODE":
            name = mv.mode_name(self.v.autopilot, int(msg.custom_mode))
            if name in ("MISSION", "AUTO"):
                self._enter_auto(name, None, msg.get_srcComponent())
                return True
            return False
        else:
            return False
        return True

    # ------------------------------------------------------------------ execution
    def _start(self) -> None:
        self.started = True
        self.done = False
        self.v.note("mission started")
        if self.px4:
            self.v.statustext("Executing Mission", 6)  # navigator/mission_base.cpp:442
        self._advance(0 if self.px4 else 1)

    def _is_nav(self, it: MavItem) -> bool:
        return it.command in mi.NAV_COMMANDS

    def _do(self, k: int, it: MavItem) -> None:
        v = self.v
        c = it.command
        if c == mi.DO_CHANGE_SPEED and it.params[1] > 0:
            self.speed = float(it.params[1])
        elif c == mi.CONDITION_YAW:
            self.yaw_t = float(wrap_pi(math.radians(it.params[0])))
        elif c in (mi.DO_GIMBAL_MANAGER_PITCHYAW, mi.DO_MOUNT_CONTROL):
            self.gimbal_pitch = float(it.params[0])
            if v.gimbal is not None:
                v.gimbal.aim(self.gimbal_pitch)
        elif c == mi.IMAGE_START_CAPTURE:
            self.captures.append((v.now(), (float(v.p[0]), float(v.p[1]), float(v.p[2]))))
            v.captures += 1
            v.note(f"capture at item {k}")

    def _advance(self, i: int) -> None:
        """Start the mission from item i: PX4 runs the DO items up to the next nav item first;
        ArduPilot runs them after starting it."""
        items = self.items[mi.MISSION_TYPE_MISSION]
        while i < len(items) and not self._is_nav(items[i]):
            self._do(i, items[i])
            i += 1
        if i >= len(items):
            self.done = True
            self.leg = None
            self.seq = len(items) - 1
            self.v.note("mission complete")
            return
        self._activate(i)
        if not self.px4:
            j = i + 1
            while j < len(items) and not self._is_nav(items[j]):
                self._do(j, items[j])
                j += 1

    def _activate(self, i: int) -> None:
        it = self.items[mi.MISSION_TYPE_MISSION][i]
        v = self.v
        self.seq = i
        if self.px4:  # on every change; ArduPilot only at its stream rate
            self._send_current()
        p = v.p.copy()
        if it.command == mi.NAV_RETURN_TO_LAUNCH:
            v.enter("RTL")
            self.leg = None
            return
        target = self.ned_of(it)
        if it.command == mi.NAV_TAKEOFF:
            target = np.array([p[0], p[1], target[2]])
        if self.px4 and it.command in (mi.NAV_WAYPOINT, mi.NAV_TAKEOFF, mi.NAV_LAND) \
                and math.isfinite(it.params[3]):
            self.yaw_t = float(wrap_pi(math.radians(it.params[3])))
        land = it.command == mi.NAV_LAND
        if land:
            target = np.array([target[0], target[1], p[2]])  # over the point, then down
        speed = self.opt.takeoff_speed if it.command == mi.NAV_TAKEOFF else self.speed
        radius = it.params[1] if (self.px4 and it.command == mi.NAV_WAYPOINT
                                  and it.params[1] > 0) else self.opt.acceptance_radius
        hold = float(it.params[0]) if it.command == mi.NAV_WAYPOINT else 0.0
        self.leg = {"seq": i, "item": it, "a": p, "b": target, "s": 0.0, "speed": max(speed, 0.05),
                    "radius": radius, "hold": hold, "arrived": None, "land": land,
                    "descending": False, "t": v.now(), "yaw_check": self.px4 and math.isfinite(
                        it.params[3]) and it.command == mi.NAV_WAYPOINT}

    def alt_acceptance(self) -> float:
        """m, PX4's multicopter altitude acceptance: NAV_MC_ALT_RAD as set
        (Navigator::get_altitude_acceptance_radius, navigator_main.cpp:1155-1186)."""
        return float(self.params.get("NAV_MC_ALT_RAD", NAV_MC_ALT_RAD))

    def _current_interval(self, interval_us: float, param3: float) -> int:
        """ArduPilot's SET_MESSAGE_INTERVAL for MISSION_CURRENT (GCS_Common.cpp:3159-3213):
        param3 set or a negative interval other than -1 DENIED; -1 stops it, 0 is its
        default (none on Copter)."""
        if param3 != 0 or (interval_us < 0 and interval_us != -1):
            return MAV.MAV_RESULT_DENIED
        self.current_hz = 0.0 if interval_us in (0, -1) else 1e6 / max(interval_us, 1000.0)
        self.v.note(f"interval MISSION_CURRENT {self.current_hz:g} Hz")
        return MAV.MAV_RESULT_ACCEPTED

    def _send_current(self) -> None:
        n = len(self.items[mi.MISSION_TYPE_MISSION])
        self._send("mission_current_send", max(self.seq, 0), n)
        self._last_current_sent = self._now()

    def goal(self) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, float | None, float]:
        """The vehicle's target in MISSION / AUTO (see SimVehicle.goal); yaw rate 0."""
        g = self._goal()
        return (*g, 0.0)

    def _goal(self) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, float | None]:
        v = self.v
        zero = np.zeros(3)
        if not self.started:
            if self.px4 and v.armed:
                self._start()  # PX4 flies the mission when armed in MISSION
            else:
                return v.hold_at, zero, zero, None
        leg = self.leg
        if leg is None:
            return v.hold_at if self.done else v.p.copy(), zero, zero, self._yaw()
        now = v.now()
        dt = now - leg["t"]
        leg["t"] = now
        if leg["descending"]:
            return None, zero, zero, self._yaw()  # the physics descends and disarms on ground
        a, b = leg["a"], leg["b"]
        d = b - a
        L = float(np.linalg.norm(d))
        leg["s"] = min(L, leg["s"] + leg["speed"] * dt)
        u = d / L if L > 0 else zero
        carrot = a + leg["s"] * u
        vff = u * leg["speed"] if leg["s"] < L else zero
        if leg["arrived"] is None:
            # reached against the item as of now: a relative altitude on today's home
            at = b.copy()
            if self.px4 and not leg["land"]:
                at[2] = self.ned_of(leg["item"])[2]
            if self.px4 and leg["item"].command == mi.NAV_TAKEOFF:
                # a multicopter's takeoff: its altitude only, above the item's less
                # min(NAV_MC_ALT_RAD, half the takeoff height) (mission_block.cpp:182-205)
                height = float(v.home[2] - at[2])
                alt_rad = self.alt_acceptance()
                acc = min(alt_rad, height / 2) if height > 0 else alt_rad
                close = float(v.p[2]) < float(at[2]) + acc
            elif self.px4:
                # across within param 2, in height within NAV_MC_ALT_RAD (mission_block.cpp:373)
                close = (float(np.linalg.norm((v.p - at)[:2])) <= leg["radius"]
                         and abs(float(v.p[2] - at[2])) <= self.alt_acceptance()
                         and leg["s"] >= L)
            else:
                close = float(np.linalg.norm(v.p - at)) <= leg["radius"] and leg["s"] >= L
            if close and leg["yaw_check"] and self._yaw() is not None:
                close = abs(float(wrap_pi(self.yaw_t - v.yaw))) <= math.radians(
                    self.opt.yaw_acceptance)
            if close:
                leg["arrived"] = now
                if leg["land"]:
                    self._send("mission_item_reached_send", leg["seq"])
                    leg["descending"] = True
                    v.note(f"landing at item {leg['seq']}")
                    return None, zero, zero, self._yaw()
        elif now - leg["arrived"] >= leg["hold"]:
            # both report a waypoint reached once its hold is over and go on to the next item:
            # PX4's "reached" includes the time inside (navigator/mission_block.cpp:418-427,
            # :505) and only then sets seq_reached and advances (mission_base.cpp:336-346);
            # ArduPilot Copter's verify_nav_wp waits out the delay (mode_auto.cpp:2230-2254)
            self._send("mission_item_reached_send", leg["seq"])
            v.hold_at = b.copy()
            nxt = leg["seq"] + 1
            items = self.items[mi.MISSION_TYPE_MISSION]
            if not self.px4:  # the DO items after this nav item have run already
                while nxt < len(items) and not self._is_nav(items[nxt]):
                    nxt += 1
            self._advance(nxt)
        return carrot, vff, zero, self._yaw()

    # ------------------------------------------------------------------ periodic
    def update(self) -> None:
        if self.px4:
            self._home_and_fence()
        now = self._now()
        rx = self.rx
        if rx is not None:
            idle = now - rx["t_recv"]
            if idle > (5.0 if self.px4 else 8.0):
                self.rx = None
                if self.px4:
                    self.v.statustext("Operation timeout")
                else:
                    self.v.statustext("Mission upload timeout")
                    self._ack(rx["partner"], MAV.MAV_MISSION_OPERATION_CANCELLED, rx["type"])
            elif now - rx["t_req"] > (0.25 if self.px4 else 1.0):
                self._ask(rx)
        if self.tx is not None and now - self.tx["t_recv"] > 5.0:
            self.tx = None
        if self.has_mission() and self.current_hz > 0 \
                and now - self._last_current_sent >= 1.0 / self.current_hz:
            self._send_current()


def attach(fleet: Any, opt: SimMissionOptions | None = None) -> None:
    """Give every vehicle of a SimFleet the mission protocol and AUTO flight; each vehicle is
    on Earth where it booted (SimSpawn.lla)."""
    for v in fleet.vehicles.values():
        v.mission = SimMission(v, opt or SimMissionOptions())
