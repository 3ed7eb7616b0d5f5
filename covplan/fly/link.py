"""A vehicle's link: the MAVLink session with one vehicle.

:class:`VehicleLink` is the one place that reads a vehicle's datagrams: its reader thread
parses every datagram on its own, keeps what ``fly`` watches (heartbeat, mode, position,
estimator flags, battery, gimbal, parameters, STATUSTEXT, command answers) and admits one
vehicle: the link is pinned to the address and the (sysid, compid, autopilot, vehicle type) of
the first autopilot heartbeat it hears (:func:`_mavlink.is_autopilot_heartbeat`: not a GCS, a
companion computer, a gimbal, nor MAV_AUTOPILOT_INVALID). What comes from another address or
system, and heartbeats of the pinned component that claim another autopilot or vehicle type,
are counted per source (``others``), logged once per source and ignored; another autopilot
heard on the connection (``rival``) or another open link pinned to the same system id is an
error at :meth:`VehicleLink.wait_heartbeat`. Setpoints and commands go to the pinned address
only. Other readers (the mission protocol, ``fly --auto``) get the vehicle's messages through
``listeners``. Its methods are the session's requests: setpoints, commands (sent, or sent and
answered), message intervals and data streams, parameter reads.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from covplan.fly import _mavlink as mv
from covplan.fly import signing
from covplan.fly.frames import ned_to_enu
from covplan.fly.link_store import store
from covplan.fly.options import FlightError
from covplan.fly.telemetry import PositionGate
from covplan.io.geo import LocalFrame
from covplan.mission import Bounds

MAV = mv.MAV
log = logging.getLogger(__name__)
_OPEN: weakref.WeakSet[VehicleLink] = weakref.WeakSet()  # the links open in this process
_OPEN_LOCK = threading.Lock()
# telemetry fields that must be finite for the message to be kept (a LOCAL_POSITION_NED that
# is not a number is kept: it is how a vehicle with a failed estimator is seen lost)
_FINITE = {"ATTITUDE": ("roll", "pitch", "yaw", "yawspeed"),
           "GIMBAL_DEVICE_ATTITUDE_STATUS": ("q",),
           "GIMBAL_MANAGER_INFORMATION": ("pitch_min", "pitch_max"),
           "MOUNT_STATUS": ("pointing_a",), "PARAM_VALUE": ("param_value",),
           "HOME_POSITION": ("x", "y", "z")}
# what covplan flies: hovering rotorcraft (ArduCopter's helicopter frames fly position targets
# as its multirotors do); a fixed wing, a VTOL (it may be in its fixed-wing mode), a rover ...
# is refused before arming
HOVERING = {MAV.MAV_TYPE_QUADROTOR, MAV.MAV_TYPE_COAXIAL, MAV.MAV_TYPE_HELICOPTER,
            MAV.MAV_TYPE_HEXAROTOR, MAV.MAV_TYPE_OCTOROTOR, MAV.MAV_TYPE_TRICOPTER,
            MAV.MAV_TYPE_DODECAROTOR, MAV.MAV_TYPE_DECAROTOR,
            getattr(MAV, "MAV_TYPE_GENERIC_MULTIROTOR", 43)}
GROUND_MARGIN = 0.3  # m: a setpoint this far under the ground is the vehicle at rest (noise)
BOUNDS_TOL = 1e-6  # m: a setpoint on planner.bounds' faces is inside


@dataclass(frozen=True)
class Pin:
    """What a link admits: the sender of its first autopilot heartbeat. ``addr`` is the UDP
    (host, port) it came from (None on connections without addresses: serial, TCP, udpout);
    ``autopilot`` and ``vehicle_type`` are HEARTBEAT.autopilot (MAV_AUTOPILOT) and .type
    (MAV_TYPE)."""

    addr: tuple[str, int] | None
    sysid: int
    compid: int
    autopilot: int
    vehicle_type: int

    def describe(self) -> str:
        where = f"{self.addr[0]}:{self.addr[1]} " if self.addr else ""
        ap = mv.AUTOPILOT_NAMES.get(self.autopilot, f"autopilot {self.autopilot}")
        return f"{where}sysid {self.sysid} compid {self.compid} ({ap}, type {self.vehicle_type})"


def _source(addr: tuple[str, int] | None, msg: Any) -> str:
    where = f"{addr[0]}:{addr[1]} " if addr else ""
    return f"{where}sysid {msg.get_srcSystem()} compid {msg.get_srcComponent()}"


def type_name(vehicle_type: int) -> str:
    """MAV_TYPE as a readable name, e.g. ``fixed wing (MAV_TYPE 1)``."""
    e = MAV.enums["MAV_TYPE"].get(vehicle_type)
    name = e.name.removeprefix("MAV_TYPE_").replace("_", " ").lower() if e else "unknown"
    return f"{name} (MAV_TYPE {vehicle_type})"


def signing_key_of(spec: object) -> Path | None:
    """The signing key file of a vehicle's mission spec (covplan.mission.Vehicle), if any."""
    key = getattr(spec, "signing_key", None)
    return key if isinstance(key, Path) else None


class SetpointGuard:
    """What a setpoint must be to be sent: finite, and inside ``bounds`` (planner.bounds,
    world ENU m; None: no bounds) seen through ``frame_of()`` (the vehicle's local frame in
    the world). ``refused``: reason -> setpoints not sent (each reason logged once)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.bounds: Bounds | None = None
        self.frame_of: Callable[[], LocalFrame] | None = None
        self.refused: dict[str, int] = {}

    def _refuse(self, what: str, why: str) -> None:
        key = f"{what}: {why}"
        n = self.refused.get(key, 0)
        self.refused[key] = n + 1
        if n == 0:
            log.warning("vehicle '%s': %s not sent (%s)", self.name, what, why)

    def outside(self, p_ned: np.ndarray) -> str:
        """'' if the local NED position p_ned (m) is inside the bounds (or there are none),
        else why not. Below the box, down to the ground (world z = 0, less GROUND_MARGIN), is
        inside: the vehicle stands, arms and lands there."""
        if self.bounds is None or self.frame_of is None:
            return ""
        w = self.frame_of().to_world(ned_to_enu(np.asarray(p_ned, dtype=float)))
        lo = np.array(self.bounds.min, dtype=float)
        hi = np.array(self.bounds.max, dtype=float)
        lo[2] = min(lo[2], -GROUND_MARGIN)
        if np.all(w >= lo - BOUNDS_TOL) and np.all(w <= hi + BOUNDS_TOL):
            return ""
        return (f"({w[0]:.2f}, {w[1]:.2f}, {w[2]:.2f}) m is outside planner.bounds "
                f"{list(self.bounds.min)} .. {list(self.bounds.max)}")

    def check(self, p_ned: np.ndarray, values: np.ndarray) -> bool:
        """True if a setpoint at p_ned (local NED m) with all its numbers ``values`` may be
        sent; else it is counted and logged."""
        if values.shape != (11,) or not np.all(np.isfinite(values)):
            self._refuse("setpoint", "not a finite number")
            return False
        why = self.outside(p_ned)
        if why:
            self._refuse("setpoint", why)
            return False
        return True


class VehicleLink:
    """A MAVLink connection to one vehicle, its reader thread and what it has heard."""

    def __init__(self, name: str, conn: str, gcs_sysid: int,
                 gcs_compid: int = MAV.MAV_COMP_ID_MISSIONPLANNER,
                 signing_key: bytes | Path | None = None,
                 signing_state: Path | None = None) -> None:
        """signing_key: the vehicle's 32-byte MAVLink 2 signing key, or the file holding it
        (signing.read_key; None: no signing; with one, everything sent is signed and only what
        is signed with it is admitted); signing_state: the
        file keeping its last timestamp across runs (default: signing.default_state_path())."""
        self.name = name
        self.conn_str = conn
        self.verifier: signing.Verifier | None = None
        if isinstance(signing_key, Path):
            signing_key = signing.read_key(signing_key, f"vehicle '{name}': signing_key")
        if signing_key is not None:
            self.verifier = signing.Verifier(signing_key,
                                             signing_state or signing.default_state_path())
        try:
            self.conn = mv.connect_vehicle(conn, gcs_sysid, gcs_compid, self.verifier)
        except mv.SigningUnsupported as exc:
            raise FlightError(f"vehicle '{name}': {exc} (connection '{conn}')", 2) from None
        except mv.PortInUse:
            raise FlightError(f"vehicle '{name}': the port of '{conn}' is in use by another "
                              "process (another `covplan fly` or dry run on it?)", 2) from None
        except Exception as exc:  # pymavlink raises many kinds on a bad device string
            raise FlightError(f"vehicle '{name}': cannot open connection '{conn}' ({exc})",
                              2) from None
        self.lock = threading.Lock()
        self.acks: dict[int, tuple[int, float]] = {}
        self.ack_cv = threading.Condition()
        self.sysid: int | None = None
        self.pin: Pin | None = None
        self.others: dict[str, int] = {}  # source -> messages ignored from it
        self.rival: str | None = None  # another autopilot heard on this connection
        self.compid = 1
        self.autopilot = ""
        self.custom_mode = 0
        self.armed = False
        self.system_status = 0  # HEARTBEAT.system_status (MAV_STATE)
        self.last_hb = -1.0
        self.pos_ned: np.ndarray | None = None
        self.vel_ned = np.zeros(3)
        self.yaw_ned = 0.0
        self.landed_state = 0
        self.statustexts: list[str] = []
        # further readers of this vehicle's messages (the mission protocol, fly --auto)
        self.listeners: list[Callable[[object], None]] = []
        self.seen: dict[int, float] = {}  # message id -> monotonic time last heard
        self.origin_lla: tuple[float, float, float] | None = None  # GPS_GLOBAL_ORIGIN
        self.home_lla: tuple[float, float, float] | None = None  # HOME_POSITION
        self.home_ned: np.ndarray | None = None
        self.params: dict[str, float] = {}
        self.gimbal_limits: tuple[float, float] | None = None  # rad, GIMBAL_MANAGER_INFORMATION
        self.gimbal_pitch = float("nan")  # rad, measured
        self.ekf_flags: int | None = None  # ESTIMATOR_STATUS / EKF_STATUS_REPORT flags
        self.ekf_good_since: float | None = None  # monotonic s since the flags were usable
        self.battery = float("nan")  # % remaining (BATTERY_STATUS of battery 0, else SYS_STATUS)
        self.battery_from = ""  # the message it came from
        self.guard = SetpointGuard(name)  # setpoints: finite and inside planner.bounds
        self.gate = PositionGate(name)  # positions that are poses (fly.max_speed)
        self.nonfinite: dict[str, int] = {}  # message type -> telemetry not stored (NaN, inf)
        self.read_at = time.monotonic()  # when the reader thread last came round its loop
        self.read_late = 0.5  # s: a longer round is a stall of the reader (read_gaps)
        self.read_gaps: list[tuple[float, float]] = []  # (from, to) monotonic s, the last 50
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name=f"mav-{name}", daemon=True)
        self._thread.start()
        with _OPEN_LOCK:
            _OPEN.add(self)

    @property
    def mode(self) -> str:
        return mv.mode_name(self.autopilot, self.custom_mode) if self.autopilot else ""

    def heartbeat_age(self) -> float:
        return np.inf if self.last_hb < 0 else time.monotonic() - self.last_hb

    @property
    def signing_refused(self) -> dict[str, int]:
        """Why incoming messages failed the signing check -> how many (empty: no signing)."""
        return dict(getattr(self.conn, "refused", {}))

    @property
    def ignored(self) -> int:
        """How many messages came from other sources than the pinned vehicle."""
        return sum(self.others.values())

    def _read(self) -> None:
        datagrams = hasattr(self.conn, "recv_datagram")
        while not self._stop.is_set():
            now = time.monotonic()
            if now - self.read_at > self.read_late:  # this thread was not run (covplan stalled)
                self.read_gaps = [*self.read_gaps[-49:], (self.read_at, now)]
            self.read_at = now
            try:
                if datagrams:
                    got = self.conn.recv_datagram(0.1)
                    if got is None:
                        continue
                    addr, msgs = got
                else:
                    msg = self.conn.recv_match(blocking=True, timeout=0.1)
                    if msg is None or msg.get_type() == "BAD_DATA":
                        continue
                    addr, msgs = None, [msg]
            except Exception:  # a closed socket while stopping
                if self._stop.is_set():
                    return
                continue
            for msg in msgs:
                self._handle(addr, msg)

    def _ignore(self, addr: tuple[str, int] | None, msg: Any, why: str) -> None:
        src = _source(addr, msg)
        n = self.others.get(src, 0)
        self.others[src] = n + 1
        if n == 0:
            log.warning("vehicle '%s': ignoring %s from %s (%s)", self.name, msg.get_type(), src,
                        why)

    def _handle(self, addr: tuple[str, int] | None, msg: Any) -> None:
        kind = msg.get_type()
        pin = self.pin
        if kind == "HEARTBEAT":
            if not mv.is_autopilot_heartbeat(msg):
                if pin is None or addr != pin.addr or msg.get_srcSystem() != pin.sysid:
                    self._ignore(addr, msg, "not an autopilot heartbeat")
                return  # a GCS, companion computer, gimbal of the vehicle: never its autopilot
            if pin is None:
                pin = Pin(addr, msg.get_srcSystem(), msg.get_srcComponent(), int(msg.autopilot),
                          int(msg.type))
                self.pin = pin
                self.sysid, self.compid = pin.sysid, pin.compid
                self.autopilot = mv.AUTOPILOT_NAMES.get(pin.autopilot,
                                                        f"autopilot{pin.autopilot}")
                if addr is not None:
                    self.conn.peer = addr
            if (addr, msg.get_srcSystem(), msg.get_srcComponent(), int(msg.autopilot),
                    int(msg.type)) != (pin.addr, pin.sysid, pin.compid, pin.autopilot,
                                       pin.vehicle_type):
                if self.rival is None:
                    self.rival = _source(addr, msg) + \
                        f" ({mv.AUTOPILOT_NAMES.get(msg.autopilot, msg.autopilot)})"
                self._ignore(addr, msg, f"the link is pinned to {pin.describe()}")
                return
            self.custom_mode = int(msg.custom_mode)
            self.armed = bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
            self.system_status = int(msg.system_status)
            self.last_hb = time.monotonic()
            return
        if pin is None or addr != pin.addr or msg.get_srcSystem() != pin.sysid:
            self._ignore(addr, msg, "not the pinned vehicle" if pin else "before the vehicle's "
                         "first heartbeat")
            return
        if kind == "COMMAND_ACK" and msg.get_srcComponent() != pin.compid:
            self._ignore(addr, msg, "an answer from another component")
            return
        # the pinned vehicle (any of its components at its address)
        fields = _FINITE.get(kind)
        if fields and not all(math.isfinite(float(v)) for f in fields
                              for v in np.ravel(getattr(msg, f))):
            self._nonfinite(kind)  # never stored, nor seen, nor passed on
            return
        self.seen[msg.get_msgId()] = time.monotonic()
        if not store(self, kind, msg):
            return  # a position refused as a jump: no listener sees it either
        for listen in self.listeners:
            listen(msg)

    def _nonfinite(self, kind: str) -> None:
        n = self.nonfinite.get(kind, 0)
        self.nonfinite[kind] = n + 1
        if n == 0:
            log.warning("vehicle '%s': %s not a number: not stored", self.name, kind)

    def set_bounds(self, bounds: Bounds | None, frame_of: Callable[[], LocalFrame]) -> None:
        """Refuse setpoints outside ``bounds`` (planner.bounds, world ENU m); ``frame_of``
        gives the vehicle's local frame in the world (its current choice)."""
        self.guard.bounds, self.guard.frame_of = bounds, frame_of

    @property
    def refused(self) -> dict[str, int]:
        """Why setpoints were not sent -> how many."""
        return dict(self.guard.refused)

    def wait_heartbeat(self, timeout: float) -> None:
        """Wait for the vehicle's first autopilot heartbeat; FlightError if none comes, or
        from check_sources."""
        end = time.monotonic() + timeout
        while self.last_hb < 0:
            if time.monotonic() > end:
                raise _unheard(self, timeout)
            time.sleep(0.02)
        self.check_sources()

    def check_sources(self) -> None:
        """FlightError if the vehicle is not a multirotor (HEARTBEAT.type), a second autopilot
        was heard on this connection or another open link has its system id (before arming)."""
        pin = self.pin
        if pin is None:
            return
        if pin.vehicle_type not in HOVERING:
            raise FlightError(f"vehicle '{self.name}' on '{self.conn_str}' is a "
                              f"{type_name(pin.vehicle_type)}; covplan flies multirotors")
        if self.rival is not None:
            raise FlightError(f"vehicle '{self.name}': two autopilots on '{self.conn_str}': "
                              f"{pin.describe()} and {self.rival}")
        with _OPEN_LOCK:
            others = [k for k in _OPEN if k is not self and not k._stop.is_set()]
        for other in others:
            if other.pin is not None and other.pin.sysid == pin.sysid:
                raise FlightError(f"vehicles '{other.name}' and '{self.name}' have the same "
                                  f"system id {pin.sysid}: {other.pin.describe()} on "
                                  f"'{other.conn_str}' and {pin.describe()} on "
                                  f"'{self.conn_str}'")

    def send(self, fn: Callable[..., None], *args: object) -> None:
        with self.lock:
            fn(*args)

    def gcs_heartbeat(self) -> None:
        self.send(self.conn.mav.heartbeat_send, MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0,
                  MAV.MAV_STATE_ACTIVE)

    def setpoint(self, p_ned: np.ndarray, v_ned: np.ndarray, yaw_ned: float,
                 a_ned: np.ndarray | None = None, yaw_rate_ned: float = 0.0) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (local NED m, m/s, m/s^2, rad, rad/s) to the pinned
        vehicle; refused (not sent; counted in ``refused`` and logged once per reason) when a
        number is not finite or the position is outside the bounds."""
        mask = mv.TYPE_MASK_PVY if a_ned is None else mv.TYPE_MASK_PVAY
        a = np.zeros(3) if a_ned is None else a_ned
        values = np.concatenate([np.ravel(p_ned), np.ravel(v_ned), np.ravel(a),
                                 [yaw_ned, yaw_rate_ned]]).astype(float)
        if not self.guard.check(p_ned, values):
            return
        ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        self.send(self.conn.mav.set_position_target_local_ned_send, ms, self.sysid or 1,
                  self.compid, MAV.MAV_FRAME_LOCAL_NED, mask, *map(float, p_ned),
                  *map(float, v_ned), *map(float, a), float(yaw_ned), float(yaw_rate_ned))

    def command_nowait(self, cmd: int, params: tuple[float, ...]) -> None:
        """COMMAND_LONG to the pinned vehicle (a NaN parameter is MAVLink's "no value", e.g.
        DO_GIMBAL_MANAGER_PITCHYAW's rates; no command here carries a position)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.conn.mav.command_long_send, self.sysid or 1, self.compid, cmd, 0, *p)

    def command(self, cmd: int, params: tuple[float, ...], timeout: float) -> int | None:
        """Send COMMAND_LONG and wait for the COMMAND_ACK of that command; None: no answer."""
        with self.ack_cv:
            self.acks.pop(cmd, None)
        sent = time.monotonic()
        self.command_nowait(cmd, params)
        with self.ack_cv:
            while True:
                got = self.acks.get(cmd)
                if got is not None and got[1] >= sent:
                    return got[0]
                left = sent + timeout - time.monotonic()
                if left <= 0:
                    return None
                self.ack_cv.wait(left)

    def request_interval(self, mid: int, hz: float, timeout: float) -> int | None:
        return self.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), 1e6 / hz), timeout)

    def request_data_stream(self, stream: int, hz: float) -> None:
        self.send(self.conn.mav.request_data_stream_send, self.sysid or 1, self.compid, stream,
                  max(1, int(round(hz))), 1)

    def read_params(self, names: list[str], timeout: float) -> None:
        """PARAM_REQUEST_READ each name (twice, UDP may drop) and wait for the answers."""
        end = time.monotonic() + timeout
        for attempt in range(2):
            for n in names:
                if n not in self.params:
                    self.send(self.conn.mav.param_request_read_send, self.sysid or 1, self.compid,
                              n.encode(), -1)
            half = time.monotonic() + timeout / 2 if attempt == 0 else end
            while time.monotonic() < half and not all(n in self.params for n in names):
                time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        with _OPEN_LOCK:
            _OPEN.discard(self)
        if self.verifier is not None:
            with contextlib.suppress(OSError):
                self.verifier.save(int(self.conn.mav.signing.timestamp))
        self._thread.join(timeout=2)
        with contextlib.suppress(Exception):
            self.conn.close()


def _unheard(link: VehicleLink, timeout: float) -> FlightError:
    """The error of a vehicle not heard within timeout s: silent, or not signed with our key."""
    refused = link.signing_refused
    if refused:
        return FlightError(
            f"vehicle '{link.name}': no signed heartbeat on '{link.conn_str}' within "
            f"{timeout:g} s ({sum(refused.values())} messages refused: "
            f"{', '.join(sorted(refused))}); give the vehicle the fleet's key "
            "(PX4: SETUP_SIGNING over USB and MAV_SIGN_CFG 1; ArduPilot: "
            "SETUP_SIGNING, e.g. MAVProxy's `signing setup`)")
    return FlightError(f"vehicle '{link.name}': no heartbeat on '{link.conn_str}' within "
                       f"{timeout:g} s (is it powered and is the connection right?)")
