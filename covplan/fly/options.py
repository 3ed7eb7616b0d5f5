"""What every part of a flight shares: its options (:class:`FlyOptions`), the error a flight
ends with (:class:`FlightError`) and the signal that stops a pilot thread (:class:`Abort`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from covplan.errors import CovplanError
from covplan.fly import _mavlink as mv
from covplan.mission import Fly

MAV = mv.MAV


class FlightError(CovplanError):
    """A flight that could not start, or was aborted (exit 4; 130 after Ctrl-C)."""

    exit_code = 4

    def __init__(self, message: str, exit_code: int = 4) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class Abort(Exception):
    """Raised inside pilot threads when the flight is being aborted."""


class Interrupted(KeyboardInterrupt):
    """A termination signal (SIGTERM, SIGHUP) taken as Ctrl-C is: ``what`` names it,
    ``exit_code`` is the shell's 128 + its number."""

    def __init__(self, signum: int, what: str) -> None:
        super().__init__(what)
        self.signum = signum
        self.what = what
        self.exit_code = 128 + signum


@dataclass(frozen=True)
class FlyOptions:
    """stream_rate Hz; takeoff_altitude m (climb to at least this); link_timeout s (nothing of the
    vehicle heard for this long, heartbeat or telemetry: it is lost); max_error m (tracking
    error that aborts); hold s at the final poses; on_abort / on_finish: hold | land | rtl;
    connect_timeout s for the first heartbeat; ready_timeout s for the estimator's local
    position; arm_timeout s to get a vehicle armed and off the ground once it has a position;
    ack_timeout s per command; transit_speed m/s, transit_accel m/s^2: at most, to the
    trajectory start; start_tolerance m and still_speed m/s: the start is reached within this
    distance and below this speed for still_time s; start_timeout s beyond the planned transit
    time; finish_timeout s to wait for the final action; accel_ff: send the acceleration
    feed-forward (type_mask 0) besides position, velocity, yaw and yaw rate (448); gcs_sysid /
    gcs_compid: our ids; max_transit m: a start farther than this from the vehicle is "not
    reachable" (dry run); telemetry_rate Hz of the attitude and local position asked for;
    gimbal_rate Hz of the gimbal commands; capture: trigger each camera once during the hold;
    ground_tolerance m; dry_wait s the dry run waits for positions; rerequest_after s: a stream
    silent this long (heartbeat alive) is asked for again. on_vehicle_loss: abort | reconfigure
    (a lost vehicle, a battery below battery_reserve %, a mode taken or an operator's removal
    ends the flight, or takes the vehicle out of the team and re-plans the others); on_leave:
    hold | land | rtl, where a vehicle that leaves and still listens is sent; reconfigure_lead
    s: the new references take over this long after the loss was detected at the earliest (later
    when the re-planning takes longer: the team holds meanwhile); stop_accel m/s^2: on a team
    change the team stops along its references (covplan.fly.pause) adding at most this much
    acceleration, and holds still there until its new references; switch_margin s: a change of
    references is handed out at least this long ahead of its time. rest_time s: a landed
    vehicle's rest pose is the median of this long of its positions, refused when they spread
    beyond rest_spread m around it or it lies more than home_tolerance m above or below the home
    position; max_speed m/s: a position farther from the last than this speed allows (plus
    rest_spread m) is a fault, not a pose (covplan.fly.telemetry). signing_key: the fleet's key
    file (fly.signing_key), for a vehicle or spare named only on the command line (a mission's
    vehicles and spares carry their own). stall_time s: covplan's own process stalled (its
    supervisor's loop or a link's receive thread this late, or every link silent at once): a
    stall, logged, never a vehicle's loss (its time does not count towards link_timeout);
    silence_abort s: every link silent at once this long (the ground's network or radio, or
    covplan itself) aborts the flight. drag 1/s: the airframe's linear drag per unit mass, fed
    forward as drag * velocity with the acceleration (None: a PX4 SIH's SIH_KDV / SIH_MASS when
    it has them, else 0); rejoin_time s, rejoin_accel m/s^2: the offset a member has from its
    start when the clock starts is joined to its references over at least rejoin_time, with at
    most rejoin_accel (fed forward, not left to the autopilot as a step)."""

    stream_rate: float = Fly.stream_rate  # the mission's fly section holds the defaults
    takeoff_altitude: float = Fly.takeoff_altitude
    link_timeout: float = Fly.link_timeout
    max_error: float = Fly.max_error
    hold: float = Fly.hold
    on_abort: str = Fly.on_abort
    on_finish: str = Fly.on_finish
    ready_timeout: float = Fly.ready_timeout
    start_tolerance: float = Fly.start_tolerance
    start_timeout: float = Fly.start_timeout
    capture: bool = Fly.capture
    ground_tolerance: float = Fly.ground_tolerance
    still_speed: float = Fly.still_speed
    connect_timeout: float = 10.0
    arm_timeout: float = 60.0
    ack_timeout: float = 1.0
    transit_speed: float = 1.0
    transit_accel: float = 1.0
    still_time: float = 1.0
    finish_timeout: float = 30.0
    accel_ff: bool = True
    gcs_sysid: int = 255
    gcs_compid: int = MAV.MAV_COMP_ID_MISSIONPLANNER
    max_transit: float = 100.0
    telemetry_rate: float = 50.0
    gimbal_rate: float = 10.0
    dry_wait: float = 3.0
    rerequest_after: float = 2.0
    on_vehicle_loss: str = Fly.on_vehicle_loss
    battery_reserve: float | None = Fly.battery_reserve
    on_leave: str = Fly.on_leave
    reconfigure_lead: float = Fly.reconfigure_lead
    switch_margin: float = 0.1
    stop_accel: float = 1.0
    rest_time: float = Fly.rest_time
    rest_spread: float = Fly.rest_spread
    home_tolerance: float = Fly.home_tolerance
    max_speed: float = Fly.max_speed
    signing_key: Path | None = Fly.signing_key  # the fleet's, for a vehicle without a spec
    stall_time: float = Fly.stall_time
    silence_abort: float = Fly.silence_abort
    drag: float | None = Fly.drag  # the fleet's; a vehicle's own wins (stream.drag_of)
    rejoin_time: float = 1.0
    rejoin_accel: float = 1.0

    @classmethod
    def from_mission(cls, fly: Fly, **overrides: object) -> FlyOptions:
        """The options of a mission's fly section (and the fields it does not set)."""
        shared = {f.name: getattr(fly, f.name) for f in dataclasses.fields(cls)
                  if hasattr(fly, f.name)}
        return cls(**{**shared, **overrides})  # type: ignore[arg-type]
