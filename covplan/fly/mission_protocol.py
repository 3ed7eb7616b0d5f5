"""The MAVLink mission protocol, ground side: upload, download and compare missions and fences.

Upload (https://mavlink.io/en/services/mission.html): MISSION_COUNT; the vehicle asks for every
item in turn (PX4 with MISSION_REQUEST_INT; ArduPilot with MISSION_REQUEST, to which it still
wants a MISSION_ITEM_INT); we answer each request with that item as MISSION_ITEM_INT; the
vehicle ends with MISSION_ACK. Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then
MISSION_REQUEST_INT per item -> MISSION_ITEM_INT, and our MISSION_ACK.

Losses are the sender's to repair: when the expected answer does not come within ``timeout``,
the last message is sent again, up to ``retries`` times. The autopilots re-request on their
own too (PX4 every 250 ms, giving up after 5 s; ArduPilot every 1 s, giving up after 8 s with
MISSION_ACK OPERATION_CANCELLED), so an item may be asked for twice: every request is answered,
and ArduPilot's MISSION_ACK INVALID_SEQUENCE for a duplicate item is not an error.

Runs on a :class:`covplan.fly.link.VehicleLink` (which reads the link and filters by system id);
the client adds itself as a listener and keeps MISSION_CURRENT / MISSION_ITEM_REACHED too.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from covplan.errors import CovplanError
from covplan.fly import _mavlink as mv
from covplan.io import mavitems as mi
from covplan.io.mavitems import MavItem, differences, from_wire, kept

MAV = mv.MAV
TYPE_NAMES = {mi.MISSION_TYPE_MISSION: "mission", mi.MISSION_TYPE_FENCE: "fence"}
PROTOCOL = {"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_COUNT",
            "MISSION_ITEM_INT", "PARAM_VALUE"}


def result_name(code: int) -> str:
    e = MAV.enums["MAV_MISSION_RESULT"].get(code)
    return e.name if e is not None else f"MAV_MISSION_RESULT {code}"


class MissionError(CovplanError):
    """A mission transfer that failed or a read-back that differs (exit 4)."""

    exit_code = 4


@dataclass(frozen=True)
class ProtocolOptions:
    """timeout: s to wait for the vehicle's next message before sending ours again (longer
    than the autopilots' own re-request periods, so theirs is the usual repair); retries: how
    many times (then the transfer fails)."""

    timeout: float = 1.5
    retries: int = 5


@dataclass
class TransferStats:
    """What a transfer took: items, requests answered, messages sent again after a timeout."""

    items: int = 0
    requests: int = 0
    resent: int = 0
    duplicates: int = 0


@dataclass
class MissionClient:
    """The mission protocol on one vehicle link. ``current`` / ``reached``: the last
    MISSION_CURRENT and MISSION_ITEM_REACHED sequence numbers heard (-1: none)."""

    link: Any  # covplan.fly.link.VehicleLink
    gcs_sysid: int = 255
    opt: ProtocolOptions = field(default_factory=ProtocolOptions)

    def __post_init__(self) -> None:
        self.inbox: queue.Queue = queue.Queue()
        self.current = -1
        self.reached = -1
        self.reached_at: dict[int, float] = {}
        self.link.listeners.append(self._feed)

    # ------------------------------------------------------------------ plumbing
    def _feed(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "MISSION_CURRENT":
            self.current = int(msg.seq)
        elif kind == "MISSION_ITEM_REACHED":
            self.reached = int(msg.seq)
            self.reached_at.setdefault(int(msg.seq), time.monotonic())
        elif kind in PROTOCOL and getattr(msg, "target_system", 0) in (0, self.gcs_sysid):
            self.inbox.put(msg)

    def _drain(self) -> None:
        while not self.inbox.empty():
            self.inbox.get_nowait()

    def _next(self, until: float) -> Any:
        try:
            return self.inbox.get(timeout=max(0.0, until - time.monotonic()))
        except queue.Empty:
            return None

    def _ask(self, send: Callable[[], None], match: Callable[[Any], Any], fail: str) -> Any:
        """``send()``, then wait for the first message that ``match`` turns into something
        other than None (it may raise), sending again after each silent ``opt.timeout``; after
        ``opt.retries`` of those, MissionError(``fail``)."""
        send()
        tries = 0
        while True:
            msg = self._next(time.monotonic() + self.opt.timeout)
            if msg is None:
                tries += 1
                if tries > self.opt.retries:
                    raise MissionError(fail)
                send()
                continue
            got = match(msg)
            if got is not None:
                return got

    @property
    def _target(self) -> tuple[int, int]:
        return self.link.sysid or 1, self.link.compid

    def _send(self, name: str, *args: object) -> None:
        self.link.send(getattr(self.link.conn.mav, name), *self._target, *args)

    def _what(self, mission_type: int) -> str:
        return f"vehicle '{self.link.name}': {TYPE_NAMES.get(mission_type, mission_type)}"

    # ------------------------------------------------------------------ upload
    def upload(self, items: list[MavItem], mission_type: int = mi.MISSION_TYPE_MISSION
               ) -> TransferStats:
        """Send ``items`` (seq 0 first); returns once the vehicle ACKs them all."""
        what = self._what(mission_type)
        n = len(items)
        stats = TransferStats(items=n)
        self._drain()

        def send_count() -> None:
            self._send("mission_count_send", n, mission_type)

        def send_item(seq: int) -> None:
            it = items[seq]
            frame, x, y, z = it.wire()
            self._send("mission_item_int_send", seq, frame, it.command, 0, int(it.autocontinue),
                       *it.params, x, y, z, mission_type)

        last = send_count
        last_name = "MISSION_COUNT"
        last()
        tries = 0
        answered: set[int] = set()
        while True:
            msg = self._next(time.monotonic() + self.opt.timeout)
            if msg is None:
                tries += 1
                if tries > self.opt.retries:
                    raise MissionError(f"{what} upload: no answer to {last_name} after "
                                       f"{self.opt.retries} retries of {self.opt.timeout:g} s")
                stats.resent += 1
                last()
                continue
            if getattr(msg, "mission_type", 0) != mission_type:
                continue
            kind = msg.get_type()
            if kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                seq = int(msg.seq)
                if not 0 <= seq < n:
                    raise MissionError(f"{what} upload: the vehicle asked for item {seq} of {n}")
                tries = 0
                stats.requests += 1
                if seq in answered:
                    stats.duplicates += 1
                answered.add(seq)
                last = lambda seq=seq: send_item(seq)  # noqa: E731
                last_name = f"MISSION_ITEM_INT {seq}"
                last()
            elif kind == "MISSION_ACK":
                code = int(msg.type)
                if code == MAV.MAV_MISSION_INVALID_SEQUENCE:
                    continue  # ArduPilot's answer to an item it already has
                if code != MAV.MAV_MISSION_ACCEPTED:
                    raise MissionError(f"{what} upload rejected: {result_name(code)}"
                                       f"{self._texts()}")
                if n and (n - 1) not in answered:
                    raise MissionError(f"{what} upload: ACCEPTED before item {n - 1} was sent")
                return stats

    # ------------------------------------------------------------------ download
    def download(self, mission_type: int = mi.MISSION_TYPE_MISSION) -> list[MavItem]:
        what = self._what(mission_type)
        self._drain()

        def answer(kind: str, seq: int | None) -> Callable[[Any], Any]:
            def match(msg: Any) -> Any:
                if getattr(msg, "mission_type", 0) != mission_type:
                    return None
                if msg.get_type() == "MISSION_ACK" and int(msg.type) != MAV.MAV_MISSION_ACCEPTED:
                    raise MissionError(f"{what} download refused: {result_name(int(msg.type))}")
                if msg.get_type() == kind and (seq is None or int(msg.seq) == seq):
                    return msg
                return None
            return match

        def fail(kind: str) -> str:
            return f"{what} download: no {kind} after {self.opt.retries} retries"

        count = int(self._ask(lambda: self._send("mission_request_list_send", mission_type),
                              answer("MISSION_COUNT", None), fail("MISSION_COUNT")).count)
        out = []
        for seq in range(count):
            m = self._ask(lambda seq=seq: self._send("mission_request_int_send", seq, mission_type),
                          answer("MISSION_ITEM_INT", seq), fail("MISSION_ITEM_INT"))
            out.append(from_wire(m.command, m.frame, (m.param1, m.param2, m.param3, m.param4),
                                 m.x, m.y, m.z, m.autocontinue))
        self._send("mission_ack_send", MAV.MAV_MISSION_ACCEPTED, mission_type)
        return out

    # ------------------------------------------------------------------ a parameter
    def set_param(self, name: str, value: float) -> float:
        """PARAM_SET a REAL32 parameter (the fence's altitude limit) and wait for the vehicle's
        PARAM_VALUE of it, sending again on a timeout; returns the value the vehicle reports."""
        self._drain()

        def reported(msg: Any) -> float | None:
            pid = msg.param_id if msg.get_type() == "PARAM_VALUE" else None
            if isinstance(pid, bytes):
                pid = pid.decode(errors="replace")
            return float(msg.param_value) if pid is not None and pid.rstrip("\x00") == name else None

        return self._ask(
            lambda: self._send("param_set_send", name.encode(), float(value),
                               MAV.MAV_PARAM_TYPE_REAL32),
            reported, f"vehicle '{self.link.name}': no PARAM_VALUE for {name} after "
            f"{self.opt.retries} retries (does it have it?)")

    def _texts(self) -> str:
        t = self.link.statustexts[-2:]
        return f" (autopilot says: {' | '.join(t)})" if t else ""


def ground_altitude(link: Any, samples: int = 10, timeout: float = 5.0) -> float:
    """m AMSL: the vehicle's own altitude estimate where it rests, the median of ``samples``
    GLOBAL_POSITION_INT.alt (asked for at 10 Hz). That is the altitude PX4's navigator compares
    a mission item's AMSL altitude with (``vehicle_global_position.alt``,
    navigator/mission_block.cpp:169-180). MissionError when fewer than half come within
    ``timeout`` s."""
    got: list[float] = []

    def listen(msg: Any) -> None:
        if msg.get_type() == "GLOBAL_POSITION_INT":
            got.append(float(msg.alt) * 1e-3)

    link.listeners.append(listen)
    try:
        end = time.monotonic() + timeout
        link.request_interval(mv.MSG_GLOBAL_POSITION_INT, 10.0, min(1.0, timeout))
        while len(got) < samples and time.monotonic() < end:
            time.sleep(0.02)
    finally:
        link.listeners.remove(listen)
    if len(got) < max(1, samples // 2):
        raise MissionError(f"vehicle '{link.name}': {len(got)} GLOBAL_POSITION_INT (its altitude "
                           f"AMSL) within {timeout:g} s, {max(1, samples // 2)} needed")
    got.sort()
    return got[len(got) // 2]


def vehicle_ground(link: Any, timeout: float = 5.0) -> float:
    """m AMSL of the ground the vehicle stands on: :func:`ground_altitude` at rest; for a
    vehicle in the air (armed, or EXTENDED_SYS_STATE not on the ground: an ``airborne_start``)
    the altitude of its home (HOME_POSITION), where it took off."""
    flying = link.armed or link.landed_state in (MAV.MAV_LANDED_STATE_IN_AIR,
                                                 MAV.MAV_LANDED_STATE_TAKEOFF,
                                                 MAV.MAV_LANDED_STATE_LANDING)
    if not flying:
        return ground_altitude(link, timeout=timeout)
    if link.home_lla is None:
        raise MissionError(f"vehicle '{link.name}': in the air without a HOME_POSITION: no "
                           "ground to put the heights on (export with px4_altitude: relative)")
    return float(link.home_lla[2])


def on_ground(items: list[MavItem], ground: float) -> list[MavItem]:
    """The items with every height above home (MAV_FRAME_GLOBAL_RELATIVE_ALT) made AMSL
    (MAV_FRAME_GLOBAL): ``ground`` m plus the height, rounded to the mm."""
    rel = (mi.FRAME_GLOBAL_RELATIVE_ALT, mi.FRAME_GLOBAL_RELATIVE_ALT_INT)
    return [replace(it, frame=mi.FRAME_GLOBAL, z=round(ground + it.z, 3))
            if it.frame in rel else it for it in items]


def compare(sent: list[MavItem], got: list[MavItem], skip_home: bool, autopilot: str = "px4",
            mission_type: int = mi.MISSION_TYPE_MISSION) -> list[str]:
    """Item-by-item differences between what was uploaded, as ``autopilot`` keeps it
    (:func:`covplan.io.mavitems.kept`: PX4 returns a fence vertex without autocontinue,
    ArduPilot returns frame 0 for an item without a position and altitudes in whole
    centimetres), and what was read back; ArduPilot answers seq 0 of a mission with its current
    home, so ``skip_home`` leaves it out."""
    if len(sent) != len(got):
        return [f"{len(got)} items read back, {len(sent)} sent"]
    out = []
    for k, (a, b) in enumerate(zip(sent, got, strict=True)):
        if skip_home and k == 0:
            continue
        for d in differences(kept(a, autopilot, mission_type), b):
            out.append(f"item {k} ({a.name}): {d}")
    return out
