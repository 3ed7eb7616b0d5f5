"""`covplan agent --vehicle`: the agent beside its own vehicle's flight (covplan.agent.flight)."""

from __future__ import annotations

import contextlib
import threading
import time
from pathlib import Path

from covplan.cli._app import err, out


def fly_agent(agent, mission, conn: str, holder: list, output: Path,  # type: ignore[no-untyped-def]
              inputs: list, force: bool) -> None:
    """Run the agent in a thread and its vehicle's flight in this one (fly's signals: SIGINT,
    SIGTERM, SIGHUP abort the flight, fly.on_abort), then write the flight folder."""
    from covplan.agent.flight import AgentFlight, fly_options
    from covplan.cli.fly import LiveTable, Signals
    from covplan.fly.folder import flight_files
    from covplan.fly.options import FlightError, Interrupted
    from covplan.io.folders import write_folder

    fopt = fly_options(mission)
    name = agent.names[agent.me]
    live = LiveTable()
    af = AgentFlight(agent, conn, fopt, on_status=live.update)
    holder.append(af)
    live.flight = af.flight

    def body() -> None:
        with contextlib.suppress(BaseException):  # left in agent.failure, reported below
            agent.run()

    th = threading.Thread(target=body, daemon=True, name="agent")
    t_start = time.monotonic()
    with Signals() as sig:
        try:
            th.start()
            while not agent.heard.is_set() and th.is_alive():  # nothing armed before
                time.sleep(0.05)
        except (KeyboardInterrupt, Interrupted) as exc:
            agent.stop_reason = "interrupted"
            agent.stop.set()
            th.join(timeout=5)
            code = getattr(exc, "exit_code", 130)
            raise FlightError(f"agent {name}: interrupted before its vehicle flew; nothing was "
                              "flown", code) from None
        if not agent.heard.is_set():
            th.join(timeout=5)
            raise agent.failure or FlightError(f"agent {name}: ended before its team was heard")
        sig.flight = af.flight
        sig.loading = False
        with live:
            res = af.fly()
        th.join(timeout=10)
    run = res.vehicles[0] if res.vehicles else None
    if not res.completed and run is not None and run.left:
        res.reason = f"vehicle '{name}' left the flight: {run.reason}"
    write_folder(output, flight_files(res, fopt.fly, "traj"), "flight", inputs, force)
    mo = agent.model
    bus = agent.bus
    err_max = max(run.errors) if run is not None and run.errors else float("nan")
    out.print(f"{name}: {agent.stop_reason or 'stopped'}; t={mo.t:.2f} s, {len(mo.mine)} "
              f"landmarks, cov {mo.cov():.6g}; vehicle {run.status if run else '-'}"
              f"{' (' + run.reason + ')' if run is not None and run.reason else ''}, max "
              f"tracking error {err_max:.3f} m; flight folder {output}", soft_wrap=True)
    if bus is not None:
        wall = time.monotonic() - t_start
        out.print(f"{name}: sent {bus.sent_messages} messages, {bus.sent_bytes} bytes in "
                  f"{wall:.2f} s ("
                  + ", ".join(f"{k} {c[0]} {c[1]}" for k, c in sorted(bus.sent_by_kind.items()))
                  + ")", soft_wrap=True)
    for e in af.flight.events:
        err.print(f"{name}: {e}")
    if agent.failure is not None and not isinstance(agent.failure, KeyboardInterrupt):
        err.print(f"agent {name}: {agent.failure}")
    if not res.completed:
        raise FlightError(f"agent {name}: flight not completed: "
                          f"{run.reason if run is not None and run.left else res.reason}; "
                          f"the log is in {output}", sig.exit_code if sig.got else 4)
