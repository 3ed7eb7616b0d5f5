"""`covplan agent`: one agent of the team as its own process, over Eclipse Zenoh."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from covplan.cli._app import Force, app, check_output_folder, err, errors, out
from covplan.errors import InputError

Mission = Annotated[Path, typer.Option("-m", "--mission", help="Mission YAML.",
                                       show_default=False)]
Landmarks = Annotated[Path | None, typer.Option(
    help="Landmark PLY (default: the mission's landmarks, else extract).")]
Listen = Annotated[list[str] | None, typer.Option(
    help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).")]
Connect = Annotated[list[str] | None, typer.Option(
    help="Zenoh endpoint of a peer to connect to (repeatable; retried until it is up).")]
User = Annotated[str | None, typer.Option(help="Zenoh user/password authentication: this "
                                          "process's user (with --password, --credentials).")]
Password = Annotated[str | None, typer.Option(help="The user's password.")]
Credentials = Annotated[Path | None, typer.Option(
    help="The team's credentials dictionary: a file of user:password lines.")]
Lease = Annotated[float, typer.Option(help="s: the Zenoh lease (liveliness timeout) after which "
                                      "a silent peer is gone.", min=0.1)]
Prefix = Annotated[str | None, typer.Option(help="Zenoh key prefix of the team (default "
                                            "covplan/<mission name>).")]
Loss = Annotated[float, typer.Option(help="Fault injector: probability that a message this "
                                     "process sends or a reply it receives is dropped.",
                                     min=0.0, max=1.0)]
Delay = Annotated[float, typer.Option(help="Fault injector: s added to every message sent.",
                                      min=0.0)]


def vehicle_connection(m, name: str, vehicle: str | None) -> str:  # type: ignore[no-untyped-def]
    """The connection of agent ``name``'s vehicle: --vehicle NAME=CONNECTION (NAME must be
    the agent's), else the mission's fly.vehicles.NAME.connection."""
    if vehicle is not None:
        from covplan.cli.fly import parse_vehicle_overrides

        (vname, conn), = parse_vehicle_overrides([vehicle]).items()
        if vname != name:
            raise InputError(f"--vehicle: {vehicle!r} names {vname!r}; this agent is {name!r} "
                             f"(expected --vehicle {name}=CONNECTION)")
        return conn
    spec = m.fly.vehicles.get(name)
    if spec is None or not spec.connection:
        raise InputError(f"{m.source}: fly.vehicles.{name}.connection: none for agent "
                         f"'{name}'; give --vehicle {name}=CONNECTION")
    return spec.connection


def bus_options(listen, connect, user, password, credentials, lease, loss=0.0, delay=0.0,  # type: ignore[no-untyped-def]
                seed=0):
    from covplan.agent._zenoh import BusOptions, Faults
    from covplan.errors import InputError

    if user is not None and credentials is None:
        raise InputError("--user: needs --credentials (the team's user:password file)")
    if credentials is not None and not credentials.is_file():
        raise InputError(f"{credentials}: no such credentials file; expected user:password lines")
    return BusOptions(tuple(listen or ()), tuple(connect or ()), user, password, credentials,
                      lease, Faults(loss, delay, seed))


@app.command("agent")
def agent_cmd(
    mission: Mission,
    name: Annotated[str, typer.Option("--name", help="This agent's name in the mission.",
                                      show_default=False)],
    landmarks: Landmarks = None,
    listen: Listen = None,
    connect: Connect = None,
    user: User = None,
    password: Password = None,
    credentials: Credentials = None,
    lease: Lease = 3.0,
    prefix: Prefix = None,
    time_scale: Annotated[float, typer.Option(
        help="Simulated s per wall s (1: real time, as flown).", min=0.001)] = 1.0,
    duration: Annotated[float | None, typer.Option(
        help="Simulated s after which the agent stops integrating (default: planner.duration).",
        min=0.0)] = None,
    exit_certified: Annotated[bool, typer.Option(
        "--exit-certified", help="Exit once the team is certified (else hold until the "
        "ground's stop, abort or remove, or Ctrl-C).")] = False,
    start_timeout: Annotated[float, typer.Option(
        help="s to wait for the mission's agents before starting without the missing.",
        min=0.0)] = 30.0,
    loss: Loss = 0.0,
    delay: Delay = 0.0,
    fault_seed: Annotated[int, typer.Option(help="Seed of the fault injector.")] = 0,
    fault_control: Annotated[bool, typer.Option(
        "--fault-control", help="Fault injector: take partition commands from the ground "
        "(covplan watch's `partition`; tests and benches).")] = False,
    vehicle: Annotated[str | None, typer.Option(
        "--vehicle", help="NAME=CONNECTION, overriding the mission: fly this agent's vehicle "
        "(NAME: the agent's --name).")] = None,
    fly: Annotated[bool, typer.Option(
        "--fly", help="Fly this agent's vehicle on the mission's fly.vehicles.NAME.connection "
        "(implied by --vehicle).")] = False,
    output: Annotated[Path | None, typer.Option(
        "-o", "--output", help="Flight folder of this agent's vehicle to write; required "
        "with --vehicle / --fly. The team's flight folder, which covplan report reads, is "
        "covplan watch -o FLIGHT_DIR's.")]
    = None,
    force: Force = False,
) -> None:
    """Run one agent of the team: its own pose, landmarks and control law (the planner's
    kernels), exchanges with its peers over Zenoh (request/reply), membership by liveliness.

    With --vehicle (or --fly) it also flies its own vehicle through covplan's fly code: it
    takes off once the team is heard, flies to its start and holds; the team plans once
    every vehicle is there, and each vehicle follows its agent's planned path as it is
    planned (within smooth.speed, accel, yaw_rate), with fly's safety rules. An agent that
    cannot hear its team lands its vehicle.

    Example:  covplan agent -m missions/paper_sim.yaml --name uav1 --listen tcp/127.0.0.1:7447
    --connect tcp/127.0.0.1:7448
    """
    with errors():
        from covplan.agent.agent import Agent, AgentOptions
        from covplan.cli.extract import load_landmarks_for
        from covplan.mission import load_mission

        m = load_mission(mission)
        conn = None
        if vehicle is not None or fly:
            conn = vehicle_connection(m, name, vehicle)
            if output is None:
                raise InputError("agent: -o FLIGHT_DIR is required with --vehicle / --fly")
            check_output_folder(output, "flight", [mission, landmarks], force)
        lm, _src = load_landmarks_for(m, landmarks)
        holder: list = []
        opt = AgentOptions(time_scale=time_scale, duration=duration,
                           exit_certified=exit_certified, start_timeout=start_timeout,
                           prefix=prefix, bus=bus_options(listen, connect, user, password,
                                                          credentials, lease, loss, delay,
                                                          fault_seed),
                           ready=(lambda: holder[0].ready()) if conn else None,
                           fault_control=fault_control,
                           record=conn is not None, max_chunk=20 if conn else 200)
        t0 = time.monotonic()
        a = Agent(m, lm, name, opt, say=lambda s: err.print(
            f"{name} [{time.monotonic() - t0:.2f} s, t={a.model.t:.2f}]: {s}", soft_wrap=True))
        if conn is not None:
            from covplan.cli.agent_fly import fly_agent

            fly_agent(a, m, conn, holder, output, [mission, landmarks], force)
            return
        t_run = time.monotonic()
        try:
            why = a.run()
        except KeyboardInterrupt:
            why = "interrupted"
        wall = time.monotonic() - t_run
        mo = a.model
        out.print(f"{name}: {why or 'stopped'}; t={mo.t:.2f} s, {len(mo.mine)} landmarks, "
                  f"cov {mo.cov():.6g}, {a.exchanges} exchanges opened moved {a.moved}, "
                  f"took {a.claimed} of departed agents; sent {a.bus.sent_messages} messages, "
                  f"{a.bus.sent_bytes} bytes in {wall:.2f} s ("
                  + ", ".join(f"{k} {c[0]} {c[1]}" for k, c in sorted(a.bus.sent_by_kind.items()))
                  + ")")
