"""The simulated fleet's mission transfers (covplan.fly.sim_mission): upload and download
of missions and fences, item by item, with each autopilot's requests, repeats, timeouts,
refusals and acknowledgements (see covplan.fly.sim_mission's docstring).

A mixin of covplan.fly.sim_mission.SimMission, whose store and state it reads and writes.
"""

from __future__ import annotations

import math
from typing import Any

from covplan.fly import _mavlink as mv
from covplan.io import mavitems as mi
from covplan.io.mavitems import MavItem, from_wire, kept

MAV = mv.MAV


class MissionTransfer:
    """The transfer side of a SimMission: MISSION_COUNT / ITEM_INT / REQUEST(_INT) /
    REQUEST_LIST, answered as the autopilot flavour does."""

    def transfer(self, msg: Any) -> bool:
        """Handle a message of the transfers (addressed to this vehicle); False: not one."""
        kind = msg.get_type()
        if kind == "MISSION_COUNT":
            self._count(msg)
        elif kind == "MISSION_ITEM_INT":
            self._item(msg)
        elif kind == "MISSION_REQUEST_LIST":
            self._request_list(msg)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._request(msg)
        elif kind == "MISSION_ACK":
            if self.tx is not None:
                self.tx = None
        elif kind == "MISSION_CLEAR_ALL":
            self.items[int(msg.mission_type)] = []
            self._send("mission_ack_send", msg.get_srcSystem(), msg.get_srcComponent(),
                       MAV.MAV_MISSION_ACCEPTED, int(msg.mission_type))
        else:
            return False
        return True

    def _ack(self, partner: tuple[int, int], code: int, mission_type: int) -> None:
        self._send("mission_ack_send", partner[0], partner[1], code, mission_type)

    def _ask(self, rx: dict[str, Any]) -> None:
        name = "mission_request_int_send" if self.px4 else "mission_request_send"
        self._send(name, rx["partner"][0], rx["partner"][1], rx["next"], rx["type"])
        rx["t_req"] = self._now()

    def _count(self, msg: Any) -> None:
        if self.counts_lost < self.opt.ignore_counts:
            self.counts_lost += 1
            self.v.note("MISSION_COUNT lost")
            return
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype, count = int(msg.mission_type), int(msg.count)
        if mtype not in self.items:
            self._ack(partner, MAV.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if self.px4 and self.rx is not None:
            if self.rx["partner"] == partner and self.rx["next"] == 0:
                self._ask(self.rx)  # our request was lost: again
                self.rx["t_recv"] = self._now()
            else:
                self.v.statustext("WPM: REJ. CMD: Busy")
                self._ack(partner, MAV.MAV_MISSION_ERROR, mtype)
            return
        self.rx = None  # ArduPilot: a new count cancels the upload in progress
        if count == 0:
            self.items[mtype] = []
            self._ack(partner, MAV.MAV_MISSION_ACCEPTED, mtype)
            return
        self.v.note(f"{'fence' if mtype else 'mission'} upload of {count} items")
        self.rx = {"type": mtype, "count": count, "next": 0, "partner": partner, "items": [],
                   "t_recv": self._now(), "t_req": 0.0}
        self._ask(self.rx)

    def _check(self, it: MavItem, mtype: int, seq: int, got: list[MavItem]) -> int:
        """MAV_MISSION_RESULT of storing this item (the autopilots' main checks)."""
        fence_cmd = it.command == mi.NAV_FENCE_POLYGON_VERTEX_INCLUSION
        if not self.px4:
            # AP_Mission::sanity_check_params (AP_Mission.cpp:1012-1056): no infinite param,
            # and NaN only in param4 of a nav item
            nan4 = it.command in mi.NAV_COMMANDS
            for k, p in enumerate(it.params):
                if math.isinf(p) or (math.isnan(p) and not (k == 3 and nan4)):
                    return (MAV.MAV_MISSION_INVALID_PARAM1, MAV.MAV_MISSION_INVALID_PARAM2,
                            MAV.MAV_MISSION_INVALID_PARAM3, MAV.MAV_MISSION_INVALID_PARAM4)[k]
        if mtype == mi.MISSION_TYPE_FENCE:
            if not fence_cmd:
                return MAV.MAV_MISSION_UNSUPPORTED
            if it.params[0] < 3:
                return MAV.MAV_MISSION_ERROR if self.px4 else MAV.MAV_MISSION_INVALID_PARAM1
            return MAV.MAV_MISSION_ACCEPTED
        if fence_cmd:
            return MAV.MAV_MISSION_ERROR
        if it.command in mi.NAV_COMMANDS and it.command != mi.NAV_RETURN_TO_LAUNCH:
            if not it.is_global:
                return MAV.MAV_MISSION_UNSUPPORTED_FRAME
        elif self.px4 and it.command != mi.NAV_RETURN_TO_LAUNCH:
            if it.is_global:  # PX4 takes DO items in MAV_FRAME_MISSION only
                return MAV.MAV_MISSION_UNSUPPORTED
            if it.frame != mi.FRAME_MISSION:
                return MAV.MAV_MISSION_UNSUPPORTED_FRAME
        return MAV.MAV_MISSION_ACCEPTED

    def _item(self, msg: Any) -> None:
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype, seq = int(msg.mission_type), int(msg.seq)
        rx = self.rx
        if rx is None:
            if self.px4 and self.last_rx_done == (mtype, seq + 1):
                self._ack(partner, MAV.MAV_MISSION_ACCEPTED, mtype)  # our ACK was lost
            else:
                self._ack(partner, MAV.MAV_MISSION_ERROR, mtype)
            return
        if mtype != rx["type"]:
            self._ack(partner, MAV.MAV_MISSION_ERROR, mtype)
            return
        if seq != rx["next"]:
            if not self.px4:
                self._ack(partner, MAV.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return  # PX4 ignores an unexpected seq
        if mtype == mi.MISSION_TYPE_MISSION and seq in self.opt.drop_items \
                and seq not in self.dropped:
            self.dropped.add(seq)
            self.v.note(f"MISSION_ITEM_INT {seq} lost")
            return
        rx["t_recv"] = self._now()
        it = from_wire(msg.command, msg.frame, (msg.param1, msg.param2, msg.param3, msg.param4),
                       msg.x, msg.y, msg.z, msg.autocontinue)
        res = self._check(it, mtype, seq, rx["items"])
        if res != MAV.MAV_MISSION_ACCEPTED:
            self.v.statustext("IGN MISSION_ITEM: Invalid item" if self.px4 else
                              f"Mission item {seq} rejected")
            self._ack(partner, res, mtype)
            self.rx = None
            return
        # stored as the autopilot keeps it (covplan.io.mavitems.kept): a download returns that
        rx["items"].append(kept(it, self.v.autopilot, mtype))
        rx["next"] += 1
        if rx["next"] < rx["count"]:
            self._ask(rx)
            return
        if mtype == mi.MISSION_TYPE_FENCE and not _polygons_whole(rx["items"]):
            self.v.statustext("Fence: polygon vertex counts do not match")
            self._ack(partner, MAV.MAV_MISSION_ERROR, mtype)
            self.rx = None
            return
        self.items[mtype] = rx["items"]
        self.rx = None
        self.last_rx_done = (mtype, seq + 1)
        if mtype == mi.MISSION_TYPE_MISSION:
            self._reset_run()
            if not self.px4:
                self.v.statustext("Flight plan received", 6)
        self.v.note(f"{'fence' if mtype else 'mission'} of {seq + 1} items stored")
        self._ack(partner, MAV.MAV_MISSION_ACCEPTED, mtype)

    def _request_list(self, msg: Any) -> None:
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(msg.mission_type)
        if mtype not in self.items:
            self._ack(partner, MAV.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if self.rx is not None:
            if not self.px4:
                self._ack(partner, MAV.MAV_MISSION_DENIED, mtype)
            else:
                self.v.statustext("Mission download request ignored, already active")
            return
        n = len(self.items[mtype])
        if self.px4:
            self.tx = {"type": mtype, "next": 0, "count": n, "partner": partner,
                       "t_recv": self._now()}
        self._send("mission_count_send", partner[0], partner[1], n, mtype)

    def _served(self, mtype: int, seq: int) -> MavItem:
        if not self.px4 and mtype == mi.MISSION_TYPE_MISSION and seq == 0:
            return kept(self.home_item(), "ardupilot")
        return self.items[mtype][seq]

    def _request(self, msg: Any) -> None:
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype, seq = int(msg.mission_type), int(msg.seq)
        if mtype not in self.items:
            self._ack(partner, MAV.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if self.rx is not None:  # a request while we receive: our own upload's answer?
            if not self.px4:
                self._ack(partner, MAV.MAV_MISSION_DENIED, mtype)
            return
        n = len(self.items[mtype])
        if self.px4:
            tx = self.tx
            if tx is None:
                return  # PX4 ignores it silently
            if tx["type"] != mtype:
                return
            if seq == tx["next"] and seq < n:
                tx["next"] += 1
            elif seq != tx["next"] - 1:
                self.tx = None
                self._ack(partner, MAV.MAV_MISSION_ERROR, mtype)
                self.v.statustext("WPM: REJ. CMD: Req. WP was unexpected")
                return
            tx["t_recv"] = self._now()
        elif seq >= n and not (mtype == mi.MISSION_TYPE_MISSION and seq == 0):
            self._send("mission_count_send", partner[0], partner[1], n, mtype)
            self._ack(partner, MAV.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        it = self._served(mtype, seq)
        frame, x, y, z = it.wire(int_frames=self.px4)  # ArduPilot names the plain frame
        current = 1 if (mtype == mi.MISSION_TYPE_MISSION and seq == self.seq) else 0
        self._send("mission_item_int_send", partner[0], partner[1], seq, frame, it.command,
                   current, int(it.autocontinue), *it.params, x, y, z, mtype)


def _polygons_whole(items: list[MavItem]) -> bool:
    """Every polygon of a fence is as many consecutive vertices as each of them says."""
    i = 0
    while i < len(items):
        n = int(round(items[i].params[0]))
        if n < 3 or i + n > len(items) or any(int(round(x.params[0])) != n
                                              for x in items[i:i + n]):
            return False
        i += n
    return True
