"""What the parts of a flight share: each vehicle's run (:class:`VehicleRun`: its link, its
references and where it is in its phases) and the fleet's state (:class:`Fleet`: the common
clock, the go and abort signals, the team), and the references a run flies."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from covplan.fly.frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned
from covplan.fly.link import VehicleLink
from covplan.fly.options import FlyOptions
from covplan.fly.telemetry import RestPose
from covplan.io.geo import Geo, LocalFrame
from covplan.mission import Bounds, Vehicle
from covplan.smooth.folder import Trajectories


@dataclass(frozen=True)
class FrameChoice:
    """How a vehicle's local frame sits in the world: ``frame``; ``source``: origin | geo |
    ground | none; ``ground_offset`` m added to the frame's origin z to put the ground under
    the resting vehicle at z = 0 (0 when not aligned); ``warning``: a disagreement to report."""

    frame: LocalFrame
    source: str
    ground_offset: float = 0.0
    warning: str = ""



@dataclass
class VehicleRun:
    """One vehicle's part in a flight: its link, references (mission clock) and state."""

    name: str
    link: VehicleLink
    spec: Vehicle | None
    ref: dict[str, np.ndarray]  # trajectories.csv columns of this agent
    frame: LocalFrame = field(default_factory=LocalFrame)  # local ENU frame in the world
    frame_choice: FrameChoice | None = None
    rest_ned: np.ndarray | None = None
    rest: RestPose | None = None  # how rest_ned was taken (samples, spread, a refusal)
    phase: str = "connecting"
    status: str = "not flown"
    reason: str = ""
    waiting_for: str = ""
    target: tuple | None = None  # NED: position, velocity, yaw, acceleration, yaw rate
    pitch_target: float | None = None  # rad, clamped, for the gimbal
    gimbal: str = "none"  # v2 | mount | none: what is commanded
    gimbal_limits: tuple[float, float] | None = None  # rad
    clamped: int = 0  # gimbal references clamped to the limits
    expect_mode: str = ""
    mode_seen: bool = False  # the vehicle has reported expect_mode: leaving it now is a fault
    error: float = float("nan")
    start_distance: float = float("nan")
    errors: list[float] = field(default_factory=list)
    rows: list[tuple] = field(default_factory=list)
    failure: BaseException | None = None
    final_error: float = float("nan")  # m, at the end of the hold, before on_finish
    final_pitch_error: float = float("nan")  # rad, measured gimbal pitch vs reference
    requested: dict[int, float] = field(default_factory=dict)  # message id -> Hz asked
    fallback: list[str] = field(default_factory=list)  # messages asked by REQUEST_DATA_STREAM
    rerequests: int = 0
    last_request: dict[int, float] = field(default_factory=dict)
    violations: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    captures: list[str] = field(default_factory=list)
    prepared: bool = False  # telemetry, estimator, frame, limits and gimbal done
    role: str = "member"  # member: flies references from the start | spare: joins when called
    left: bool = False  # it left the team (lost, battery, mode taken, removed)
    left_at: float | None = None  # s, mission clock
    pending: tuple[float, dict[str, np.ndarray]] | None = None  # new references from t (s)
    switches: int = 0  # reference sets switched to in flight
    ends_early: bool = False  # its references end before the fleet's (a planned leave)
    called: bool = False  # spare: asked to take off and join
    join_queued: bool = False
    joined_at: float | None = None  # s, mission clock (spares)
    # the abort: the hold its stream sends (NED, as target) until on_abort is answered
    abort_hold: tuple | None = None
    refusals: list[str] = field(default_factory=list)  # why it may not be armed (prepare)
    # when each of link.statustexts was first seen (monotonic s; note_texts), and the index
    # from which they are current (a retry the autopilot accepted makes older refusals moot)
    text_times: list[float] = field(default_factory=list)
    text_mark: int = 0
    abort_answered: bool = False  # on_abort acknowledged (or given up): its stream stops

    def position_enu(self) -> np.ndarray | None:
        p = self.link.pos_ned
        return None if p is None else self.frame.to_world(ned_to_enu(p))

    def to_ned(self, p: np.ndarray, v: np.ndarray, yaw: float, a: np.ndarray | None,
               yaw_rate: float = 0.0) -> tuple:
        f = self.frame
        return (enu_to_ned(f.to_local(p)), enu_to_ned(f.vec_to_local(v)),
                float(yaw_enu_to_ned(f.yaw_to_local(yaw))),
                None if a is None else enu_to_ned(f.vec_to_local(a)), -float(yaw_rate))

    def note_texts(self) -> None:
        """Time the STATUSTEXTs heard since the last call (the supervisor calls it often)."""
        n = len(self.link.statustexts)
        now = time.monotonic()
        while len(self.text_times) < n:
            self.text_times.append(now)

    def resolve_texts(self) -> None:
        """The autopilot accepted what it refused: its texts so far are no longer current."""
        self.note_texts()
        self.text_mark = len(self.link.statustexts)

    def last_text(self, with_age: bool = False) -> str:
        """The autopilot's latest current STATUSTEXT, control characters escaped ('' if
        none); with_age: followed by how long ago it came, e.g. ``(3 s ago)``."""
        t = self.link.statustexts
        if len(t) <= self.text_mark:
            return ""
        text = clean_text(t[-1])
        if with_age and len(self.text_times) >= len(t):
            text += f" ({time.monotonic() - self.text_times[len(t) - 1]:.0f} s ago)"
        return text

    def texts(self) -> str:
        """The autopilot's last STATUSTEXTs, as a suffix for an error message ('' if none)."""
        t = [clean_text(x) for x in self.link.statustexts[-3:]]
        return f" (autopilot says: {' | '.join(t)})" if t else ""

    def reference(self, tm: float, rate: float) -> tuple[np.ndarray, np.ndarray, float,
                                                         np.ndarray, float, float]:
        """ENU position, velocity, yaw, acceleration, yaw rate and camera pitch of the
        references in force at mission time tm (they are sampled at rate Hz); new references
        take over at their first time."""
        pend = self.pending
        if pend is not None and tm >= pend[0] - 0.5 / rate:
            self.ref = pend[1]
            self.pending = None
            self.switches += 1
        return ref_at(self.ref, tm, rate)

    def aim(self, pitch: float) -> None:
        """The gimbal's pitch target (rad), clamped to the gimbal's own limits."""
        if self.gimbal == "none":
            return
        lim = self.gimbal_limits
        if lim is not None and not lim[0] - 1e-9 <= pitch <= lim[1] + 1e-9:
            self.clamped += 1
            pitch = min(max(pitch, lim[0]), lim[1])
        self.pitch_target = pitch


TEXTS_KEPT = 200  # STATUSTEXTs kept per vehicle in the flight folder and the summary
TEXT_BYTES_KEPT = 16384  # bytes (UTF-8) of them at most


def clean_text(text: str) -> str:
    """A vehicle's text as data: every control character (C0, DEL, C1: a terminal's escape
    sequences, a carriage return) written as its escape, e.g. ``\\x1b``. (Rich markup is
    escaped where it is printed.)"""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii")
                   for c in text)


def kept_texts(texts: list[str]) -> tuple[list[str], int]:
    """The first texts of a vehicle within TEXTS_KEPT and TEXT_BYTES_KEPT, cleaned, and how
    many more there were (a flood is counted, not stored)."""
    out: list[str] = []
    size = 0
    for t in list(texts):
        c = clean_text(t)
        size += len(c.encode())
        if len(out) >= TEXTS_KEPT or size > TEXT_BYTES_KEPT:
            break
        out.append(c)
    return out, len(texts) - len(out)


def hold_ref(p: np.ndarray, yaw: float, pitch: float, t: float) -> dict[str, np.ndarray]:
    """References holding one pose (ENU m, rad) from mission time t (s)."""
    return {"t": np.array([t]), "pos": np.asarray(p, dtype=float).reshape(1, 3),
            "vel": np.zeros((1, 3)), "acc": np.zeros((1, 3)), "yaw": np.array([float(yaw)]),
            "yaw_rate": np.zeros(1), "pitch": np.array([float(pitch)])}


def ref_at(r: dict[str, np.ndarray], tm: float, rate: float) -> tuple[
        np.ndarray, np.ndarray, float, np.ndarray, float, float]:
    """ENU position, velocity, yaw, acceleration, yaw rate and camera pitch of references r
    (sampled at rate Hz) at mission time tm; outside their span, the end pose held still."""
    k = int(round((tm - r["t"][0]) * rate))
    k = min(max(k, 0), len(r["t"]) - 1)
    moving = 0 <= (tm - r["t"][0]) <= r["t"][-1] - r["t"][0]
    v = r["vel"][k] if moving else np.zeros(3)
    a = r["acc"][k] if moving else np.zeros(3)
    w = float(r["yaw_rate"][k]) if moving else 0.0
    return r["pos"][k], v, float(r["yaw"][k]), a, w, float(r["pitch"][k])


class Fleet:
    """The state one flight's parts share. The supervisor alone sets ``abort`` (and its
    reason) and ``go`` (with ``t0``: every member is at its start, the common clock runs);
    the flight sets ``closing`` when it ends (the setpoint streams stop); the re-planning
    changes ``team`` (who flies the mission now) and ``end`` (s, mission clock: when the
    references in force end); ``events`` is what the operator is shown (who left or joined,
    why) and ``reconfigurations`` flight.yaml's records of the team's changes. ``lock``
    guards the team, the references handed out and the re-planning's counters."""

    def __init__(self, traj: Trajectories, opt: FlyOptions, geo: Geo | None,
                 bounds: Bounds | None) -> None:
        self.traj = traj
        self.opt = opt
        self.geo = geo
        self.bounds = bounds
        self.runs: list[VehicleRun] = []
        self.abort = threading.Event()
        self.abort_reason = ""
        self.go = threading.Event()
        self.closing = threading.Event()
        self.t0 = 0.0
        self.end = max(float(a["t"][-1]) for a in traj.agents.values())
        self.team: list[str] = list(traj.names)
        self.events: list[str] = []
        self.reconfigurations: list[dict] = []
        self.lock = threading.Lock()

    def clock(self) -> float:
        """Mission time (s) on the common clock."""
        return time.monotonic() - self.t0
