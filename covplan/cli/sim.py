"""`covplan sim`: a simulated fleet on loopback."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from covplan.cli._app import app, deprecated, err, errors, out
from covplan.errors import InputError


def free_ports(n: int, tcp: bool = False) -> list[int]:
    """n distinct free UDP (or, with ``tcp``, TCP) ports on 127.0.0.1, chosen by the OS."""
    import socket

    socks, ports = [], []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM if tcp else socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        ports.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return ports


def free_udp_ports(n: int) -> list[int]:
    return free_ports(n)


def sim_vehicles(names: list[str], starts: dict[str, tuple], ports: list[int],
                 origins: dict[str, tuple | None], geo=None,  # type: ignore[no-untyped-def]
                 spawns: dict[str, tuple[float, float, float]] | None = None,
                 options: dict | None = None) -> list:
    """SimSpawn for each vehicle, on the ground under its planned start.

    With an explicit WGS84 spawn (``spawns``) or a geo-anchored mission, a vehicle boots at its
    own point and its local frame's origin is there (as outdoors); otherwise every local frame
    shares the world's origin (as under motion capture, minus the vehicle's ``origin``).
    ``options``: per-vehicle SimOptions."""
    import numpy as np

    from covplan.fly.frames import enu_to_ned
    from covplan.fly.sim import SimSpawn
    from covplan.io.geo import world_to_lla

    out = []
    for k, name in enumerate(names):
        x, y, _ = starts.get(name, (2.0 * k, 0.0, 0.0))
        origin = origins.get(name)
        opt = (options or {}).get(name)
        target = f"127.0.0.1:{ports[k]}"
        if spawns and name in spawns:
            out.append(SimSpawn(name, k + 1, target, (0.0, 0.0, 0.0), tuple(spawns[name]), opt))
        elif geo is not None and origin is None:
            lla = world_to_lla(np.array([[x, y, 0.0]]), geo)[0]
            out.append(SimSpawn(name, k + 1, target, (0.0, 0.0, 0.0),
                                (float(lla[0]), float(lla[1]), float(lla[2])), opt))
        else:
            spawn = enu_to_ned(np.array([x, y, 0.0]) - np.array(origin or (0.0, 0.0, 0.0)))
            out.append(SimSpawn(name, k + 1, target, (float(spawn[0]), float(spawn[1]), 0.0),
                                opt=opt))
    return out


def attach_missions(fleet, drop: tuple[int, ...]) -> None:  # type: ignore[no-untyped-def]
    """The mission protocol and AUTO flight for every vehicle (``drop``: the seq numbers of the
    MISSION_ITEM_INTs each loses the first time)."""
    from covplan.fly.sim_mission import SimMissionOptions, attach

    attach(fleet, SimMissionOptions(drop_items=drop))


def parse_named(items: list[str], what: str, n: int) -> tuple[list[float], dict[str, list[float]]]:
    """--OPTION VALUE | NAME=V1,V2,...: (the plain values, the named ones)."""
    plain: list[float] = []
    named: dict[str, list[float]] = {}
    for item in items:
        name, sep, rest = item.rpartition("=")
        try:
            vals = [float(x) for x in rest.split(",")]
        except ValueError:
            raise InputError(f"--{what}: expected numbers in {item!r}") from None
        if len(vals) != n or (sep and not name):
            raise InputError(f"--{what}: expected {'NAME=' if n > 1 else '[NAME=]'}"
                             f"{','.join(['X'] * n)}, got {item!r}")
        if sep:
            named[name] = vals
        else:
            plain = vals
    return plain, named


@app.command("sim")
def sim_cmd(
    mission: Annotated[Path | None, typer.Option(
        "--mission", "-m", help="Mission YAML: spawn its agents under their starts.")] = None,
    agents: Annotated[int | None, typer.Option(
        "--agents", help="Or this many vehicles, uav1..uavN.", min=1)] = None,
    base_port: Annotated[int | None, typer.Option(
        help="Vehicle k sends to 127.0.0.1:PORT+k (default: 14540); a vehicle whose "
        "connection in the mission's fly.vehicles names its port uses that port instead "
        "(said when so).")] = None,
    autopilot: Annotated[str, typer.Option(help="Autopilot to simulate: px4 | ardupilot.")]
    = "px4",
    ready_delay: Annotated[list[str] | None, typer.Option(
        help="Seconds before the estimator gives a local position, for all or NAME=SECONDS "
             "(repeatable; default 3).")] = None,
    spawn: Annotated[list[str] | None, typer.Option(
        help="NAME=LAT,LON,ALT: boot a vehicle there (deg, deg, m AMSL; repeatable). A geo "
             "mission (from-structure too) spawns each under its start by default.")] = None,
    drop_mission_item: Annotated[list[int] | None, typer.Option(
        "--drop-mission-item", help="Fault: lose the first MISSION_ITEM_INT of this seq "
        "(repeatable).")] = None,
    signing_key: Annotated[Path | None, typer.Option(
        "--signing-key", help="A file holding a 32-byte MAVLink 2 signing key: every vehicle "
        "signs with it and admits only what is signed with it, as keyed autopilots do.")] = None,
    vehicles_old: Annotated[int | None, typer.Option("--vehicles", hidden=True, min=1)] = None,
) -> None:
    """Run a simulated fleet speaking MAVLink over UDP on 127.0.0.1 until stopped.

    Each vehicle has its own system id and behaves as PX4 or ArduPilot does where it
    matters (modes, arming checks, offboard/guided rules, ACKs, STATUSTEXT).

    Example:  covplan sim -m missions/paper_sim.yaml --autopilot ardupilot
    """
    import dataclasses
    import signal
    import threading

    from covplan.fly.sim import SimFleet, SimOptions
    from covplan.mission import load_mission

    with errors():
        if vehicles_old is not None:
            deprecated("--vehicles", "--agents")
            agents = vehicles_old
        given_port = base_port
        base_port = 14540 if base_port is None else base_port
        delay, delays = parse_named(ready_delay or [], "ready-delay", 1)
        _, spawns = parse_named(spawn or [], "spawn", 3)
        base = SimOptions(autopilot=autopilot, ready_delay=delay[0] if delay else 3.0)
        geo = None
        if autopilot not in ("px4", "ardupilot"):
            raise InputError(f"--autopilot: expected px4 or ardupilot, got {autopilot!r}")
        for d in [*delay, *(v[0] for v in delays.values())]:
            if not 0 <= d < float("inf"):
                raise InputError(f"--ready-delay: expected a number of seconds >= 0, got {d:g}")
        if (mission is None) == (agents is None):
            raise InputError("sim: give exactly one of --mission or --agents")
        if mission is not None:
            m = load_mission(mission)
            # a layout's starts need the landmarks: its vehicles spawn in a row instead
            names = m.agent_names() + [e.join.name for e in m.events if e.join]
            starts = {a.name: a.position for a in m.agents}
            starts.update({e.join.name: e.join.position for e in m.events if e.join})
            ports, listed = [], []
            for k, n in enumerate(names):
                conn = m.fly.vehicles[n].connection if n in m.fly.vehicles else ""
                tail = conn.rsplit(":", 1)[-1]
                if conn.startswith(("udpin:", "udp:")) and tail.isdigit():
                    ports.append(int(tail))
                    listed.append(f"{n} {tail}")
                else:
                    ports.append(base_port + k)
            if given_port is not None and listed:
                err.print(f"[yellow]note:[/] --base-port {given_port}: the mission's "
                          f"fly.vehicles names these ports, which win: {', '.join(listed)}",
                          soft_wrap=True)
            origins = {n: v.origin for n, v in m.fly.vehicles.items()}
            geo = m.geo
            if geo is None and m.geo_from_structure:  # as plan and export resolve it
                from covplan.cli.extract import load_landmarks_for, mission_with_geo

                lm, source = load_landmarks_for(m, None)
                geo = mission_with_geo(m, lm, source).geo
        else:
            names = [f"uav{k + 1}" for k in range(agents or 0)]
            starts, ports, origins = {}, [base_port + k for k in range(len(names))], {}
        for n, port in zip(names, ports, strict=True):
            if not 1 <= port <= 65535:
                where = f"fly.vehicles.{n}.connection" if mission is not None and \
                    n in m.fly.vehicles else "--base-port"
                raise InputError(f"{where}: vehicle '{n}' would use UDP port {port}; expected a "
                                 "port in 1..65535")
        unknown = sorted((set(delays) | set(spawns)) - set(names))
        if unknown:
            raise InputError(f"--ready-delay/--spawn: no vehicle named {', '.join(unknown)} "
                             f"(vehicles: {', '.join(names)})")
        options = {n: dataclasses.replace(base, ready_delay=d[0]) for n, d in delays.items()}
        spawned = sim_vehicles(names, starts, ports, origins, geo,
                               {n: (v[0], v[1], v[2]) for n, v in spawns.items()}, options)
        fleet = SimFleet(spawned, base)
        attach_missions(fleet, tuple(drop_mission_item or ()))
        if signing_key is not None:
            from covplan.fly.signing import read_key
            key = read_key(signing_key, "--signing-key")
            for v in fleet.vehicles.values():
                v.enable_signing(key)
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        # A fleet thread that dies reports here as one line, not as a traceback on stderr.
        hook = threading.excepthook
        threading.excepthook = lambda args: None if args.thread and args.thread.name == \
            "covplan-sim" else hook(args)
        fleet.start()
        for s, port in zip(spawned, ports, strict=True):
            out.print(f"{s.name}: sysid {s.sysid}, {autopilot}, sending to {s.target} (connect "
                      f"with udpin:127.0.0.1:{port}), boots at {s.lla[0]:.7f},{s.lla[1]:.7f},"
                      f"{s.lla[2]:.2f}")
        try:
            while not stop.is_set():
                stop.wait(0.2)
                if not fleet.alive:
                    raise InputError("sim: the simulated fleet stopped on an error (a port it "
                                     "cannot send to?); nothing is running")
        except KeyboardInterrupt:
            pass
        finally:
            fleet.stop()
            threading.excepthook = hook
        for v in fleet.vehicles.values():
            out.print(f"{v.name}: " + "; ".join(text for _, text in v.log[-8:]))
