"""`covplan sim`: a simulated fleet on loopback."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from covplan.cli._app import app, errors, out
from covplan.errors import InputError


def free_udp_ports(n: int) -> list[int]:
    """n distinct free UDP ports on 127.0.0.1, chosen by the OS."""
    import socket

    socks, ports = [], []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        ports.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return ports


def sim_vehicles(names: list[str], starts: dict[str, tuple], ports: list[int],
                 origins: dict[str, tuple]):  # type: ignore[no-untyped-def]
    """(name, sysid, target, spawn local NED) for SimFleet: each spawns on the ground under
    its planned start."""
    import numpy as np

    from covplan.fly.frames import enu_to_ned

    out = []
    for k, name in enumerate(names):
        x, y, _ = starts.get(name, (2.0 * k, 0.0, 0.0))
        origin = np.array(origins.get(name) or (0.0, 0.0, 0.0))
        spawn = enu_to_ned(np.array([x, y, 0.0]) - origin)
        spawn[2] = 0.0
        out.append((name, k + 1, f"127.0.0.1:{ports[k]}", spawn))
    return out


def attach_missions(fleet, geo, origins: dict[str, tuple], drop: tuple[int, ...]) -> None:  # type: ignore[no-untyped-def]
    """The mission protocol and AUTO flight for every vehicle; each local origin placed on
    Earth by the mission's geo anchor (without one, at PX4 SITL's default home)."""
    import numpy as np

    from covplan.fly.sim_mission import SimMissionOptions, attach
    from covplan.io.geo import world_to_lla

    lla = None
    if geo is not None:
        lla = {n: tuple(float(x) for x in world_to_lla(
            np.array([origins.get(n) or (0.0, 0.0, 0.0)]), geo)[0]) for n in fleet.vehicles}
    attach(fleet, lla, SimMissionOptions(drop_items=drop))


@app.command("sim")
def sim_cmd(
    mission: Annotated[Path | None, typer.Option("--mission", "-m", help="Spawn the mission's "
                                                 "agents under their starts.")] = None,
    vehicles: Annotated[int | None, typer.Option("--vehicles", help="Or this many vehicles.",
                                                 min=1)] = None,
    base_port: Annotated[int, typer.Option(help="Vehicle k sends to 127.0.0.1:base_port+k "
                                           "(unless the mission gives its port).")] = 14540,
    autopilot: Annotated[str, typer.Option(help="px4 | ardupilot")] = "px4",
    ready_delay: Annotated[float, typer.Option(help="Seconds before arming is accepted.")] = 3.0,
    drop_mission_item: Annotated[list[int] | None, typer.Option(
        "--drop-mission-item", help="Fault: lose the first MISSION_ITEM_INT of this seq "
        "(repeatable).")] = None,
) -> None:
    """Run a simulated fleet speaking MAVLink over UDP on 127.0.0.1 until stopped.

    Each vehicle has its own system id and behaves as PX4 or ArduPilot does where it
    matters (modes, arming checks, offboard/guided rules, ACKs, STATUSTEXT).

    Example:  covplan sim --mission missions/paper_sim.yaml --autopilot ardupilot
    """
    import signal
    import threading

    from covplan.fly.sim import SimFleet, SimOptions
    from covplan.mission import load_mission

    with errors():
        if autopilot not in ("px4", "ardupilot"):
            raise InputError(f"--autopilot: expected px4 or ardupilot, got {autopilot!r}")
        if (mission is None) == (vehicles is None):
            raise InputError("sim: give exactly one of --mission or --vehicles")
        if mission is not None:
            m = load_mission(mission)
            names = [a.name for a in m.agents] + [e.join.name for e in m.events if e.join]
            starts = {a.name: a.position for a in m.agents}
            starts.update({e.join.name: e.join.position for e in m.events if e.join})
            ports = []
            for k, n in enumerate(names):
                conn = m.fly.vehicles[n].connection if n in m.fly.vehicles else ""
                tail = conn.rsplit(":", 1)[-1]
                ports.append(int(tail) if conn.startswith(("udpin:", "udp:")) and tail.isdigit()
                             else base_port + k)
            origins = {n: v.origin for n, v in m.fly.vehicles.items()}
        else:
            names = [f"uav{k + 1}" for k in range(vehicles or 0)]
            starts, ports, origins = {}, [base_port + k for k in range(len(names))], {}
        fleet = SimFleet(sim_vehicles(names, starts, ports, origins),
                         SimOptions(autopilot=autopilot, ready_delay=ready_delay))
        attach_missions(fleet, m.geo if mission is not None else None, origins,
                        tuple(drop_mission_item or ()))
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        fleet.start()
        for (name, sysid, target, _), port in zip(sim_vehicles(names, starts, ports, origins), ports,
                                                  strict=True):
            out.print(f"{name}: sysid {sysid}, {autopilot}, sending to {target} (connect with "
                      f"udpin:127.0.0.1:{port})")
        try:
            while not stop.is_set():
                stop.wait(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            fleet.stop()
        for v in fleet.vehicles.values():
            out.print(f"{v.name}: " + "; ".join(text for _, text in v.log[-8:]))
