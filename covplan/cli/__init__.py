"""covplan's command line: parse, load, call one library function, write, report.

Every :class:`covplan.errors.CovplanError` becomes one line on stderr and its exit code.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from covplan import __version__
from covplan.errors import CovplanError, InputError, NotConvergedError

app = typer.Typer(
    name="covplan",
    help="Plan and fly cooperative surveillance of 3D structures with a team of camera drones.\n\n"
    "Pipeline: extract (structure -> landmarks) -> plan (coverage) -> smooth (TOPPRA) -> fly.",
    context_settings={"help_option_names": ["-h", "--help"]},
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
out = Console(highlight=False)
err = Console(stderr=True, highlight=False)


@contextlib.contextmanager
def errors() -> Iterator[None]:
    """Turn covplan's errors into one line on stderr and an exit code; no traceback."""
    try:
        yield
    except CovplanError as exc:
        err.print(f"[bold red]error:[/] {exc}", soft_wrap=True)
        raise typer.Exit(exc.exit_code) from None
    except KeyboardInterrupt:
        err.print("[bold red]interrupted[/]")
        raise typer.Exit(130) from None


@contextlib.contextmanager
def stages(title: str) -> Iterator[callable]:  # type: ignore[valid-type]
    """A rich progress display for a multi-stage step; yields ``progress(stage_text)``."""
    with Progress(SpinnerColumn(), TextColumn("[bold]{task.description}"), TimeElapsedColumn(),
                  console=err, transient=True) as bar:
        task = bar.add_task(title, total=None)

        def progress(text: str) -> None:
            bar.update(task, description=f"{title}: {text}")

        yield progress


def check_output_file(path: Path) -> None:
    """Fail early, before any work, if ``path`` cannot be written."""
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"{path}: output folder {folder} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".covplan-probe-", dir=folder)
    except OSError:
        raise InputError(f"{path}: output folder {folder} is not writable") from None
    os.close(fd)
    os.unlink(tmp)


def version_callback(value: bool) -> None:
    if value:
        out.print(f"covplan {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=version_callback,
                                          is_eager=True, help="Print the version and exit.")]
    = False,
) -> None:
    """covplan: cooperative coverage planning for 3D structures."""


@app.command("extract")
def extract_cmd(
    input: Annotated[Path | None, typer.Argument(
        help="Mesh (PLY, OBJ, STL, OFF, glTF) or point cloud (PLY, PCD, XYZ, PTS). "
        "Defaults to the mission's structure.path.", show_default=False)] = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="Landmark PLY to write.")]
    = Path("landmarks.ply"),
    mission: Annotated[Path | None, typer.Option(
        "--mission", "-m", help="Mission YAML whose structure settings to use.")] = None,
    voxel: Annotated[float | None, typer.Option(
        help="Voxel edge in m (level of detail).")] = None,
    k: Annotated[int | None, typer.Option(help="Neighbours for PCA normals.")] = None,
    z_min: Annotated[float | None, typer.Option(help="Keep landmarks at z >= this (m).")]
    = None,
    z_max: Annotated[float | None, typer.Option(help="Keep landmarks at z <= this (m).")]
    = None,
    max_landmarks: Annotated[int | None, typer.Option(
        help="Refuse to write more landmarks than this.")] = None,
    ascii: Annotated[bool, typer.Option("--ascii", help="Write a text PLY.")] = False,
) -> None:
    """Turn a mesh or a scan into landmarks: points with outward unit normals.

    Voxel-grid level of detail, PCA normals from the k nearest neighbours, oriented outwards
    (on non-convex structures too), optional crop.

    Example:  covplan extract examples/u_scan.ply -o u.ply --voxel 0.25 --k 12
    """
    from covplan.extract.extract import extract
    from covplan.io.landmarks import write_landmarks
    from covplan.mission import Crop, ExtractOptions, load_mission

    with errors():
        options = ExtractOptions()
        if mission is not None:
            m = load_mission(mission)
            if m.structure is not None:
                options = m.structure.options
                if input is None:
                    input = m.structure.path
        if input is None:
            raise InputError("extract: give an INPUT file, or a --mission with structure.path")
        changes: dict = {}
        if voxel is not None:
            changes["voxel"] = voxel
        if k is not None:
            changes["k"] = k
        if max_landmarks is not None:
            changes["max_landmarks"] = max_landmarks
        if z_min is not None or z_max is not None:
            crop = options.crop
            changes["crop"] = dataclasses.replace(
                crop, z_min=crop.z_min if z_min is None else z_min,
                z_max=crop.z_max if z_max is None else z_max)
            c = changes["crop"]
            if c.z_min is not None and c.z_max is not None and c.z_min >= c.z_max:
                raise InputError(f"--z-max: expected a value above z-min ({c.z_min:g}), got "
                                 f"{c.z_max:g}")
        options = dataclasses.replace(options, **changes)
        assert isinstance(options.crop, Crop)
        check_output_file(output)
        with stages("extract") as progress:
            result = extract(input, options, progress)
            t = time.perf_counter()
            progress(f"writing {output.name}")
            write_landmarks(output, result.landmarks, ascii=ascii)
            result.seconds["write"] = time.perf_counter() - t
        print_extract_summary(input, output, options, result)


def print_extract_summary(src: Path, dst: Path, options, result) -> None:  # type: ignore[no-untyped-def]
    o = result.orientation
    unit = "faces" if result.kind == "mesh" else "normals"
    t = Table(title=f"covplan extract: {src.name} -> {dst}", show_header=False, title_justify="left")
    t.add_column(style="bold")
    t.add_column()
    what = "triangles" if result.kind == "mesh" else "points"
    t.add_row("input", f"{result.kind}, {result.input_count} {what}")
    t.add_row("landmarks", str(len(result.landmarks)))
    lo, hi = result.bbox_min, result.bbox_max
    t.add_row("bounding box", f"[{lo[0]:.3f}, {lo[1]:.3f}, {lo[2]:.3f}] .. "
              f"[{hi[0]:.3f}, {hi[1]:.3f}, {hi[2]:.3f}] m")
    t.add_row("voxel / k", f"{options.voxel:g} m / {options.k}")
    t.add_row("ambiguous normals",
              f"{o.ambiguous} of {o.total} {unit} (by rays {o.by_rays}, by neighbours "
              f"{o.by_neighbours}, undecided {o.undecided})")
    t.add_row("seconds", f"{result.seconds['total']:.2f} (" + ", ".join(
        f"{k} {v:.2f}" for k, v in result.seconds.items() if k != "total") + ")")
    out.print(t)
    for w in result.warnings:
        err.print(f"[yellow]warning:[/] {w}")


def load_landmarks_for(mission, landmarks: Path | None, progress=None):  # type: ignore[no-untyped-def]
    """The landmark set of a mission: a file given on the command line or in the mission,
    else extracted from the mission's structure with its settings. Returns (landmarks,
    description of the source)."""
    from covplan.extract.extract import extract
    from covplan.io.landmarks import read_landmarks

    src = landmarks or mission.landmarks
    if src is not None:
        return read_landmarks(src), str(src)
    if mission.structure is None:
        raise InputError(f"{mission.source}: the mission has neither 'landmarks' nor 'structure' "
                         "to take landmarks from")
    res = extract(mission.structure.path, mission.structure.options, progress)
    return res.landmarks, f"extracted from {mission.structure.path.name}"


@app.command("plan")
def plan_cmd(
    mission: Annotated[Path, typer.Argument(help="Mission YAML.", show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Plan folder to write.")]
    = Path("plan"),
    landmarks: Annotated[Path | None, typer.Option(
        help="Landmark PLY to plan on (default: the mission's landmarks, else extract).")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed (default: planner.seed).")] = None,
    duration: Annotated[float | None, typer.Option(
        help="Simulated time limit in s (default: planner.duration).")] = None,
    record_every: Annotated[int, typer.Option(
        help="Keep every N-th integration step in paths.csv.", min=1)] = 1,
    strict: Annotated[bool, typer.Option("--strict", help="Exit 3 if the team does not "
                                         "converge to a Voronoi tessellation.")] = False,
) -> None:
    """Run the paper's distributed coverage algorithm offline until a Voronoi tessellation.

    Each agent climbs the gradient of its own coverage; agents exchange landmarks pairwise;
    collision avoidance keeps them apart. Writes plan.yaml, paths.csv, coverage.csv,
    exchanges.csv, assignment.csv and landmarks.ply into the plan folder.

    Example:  covplan plan missions/paper_sim.yaml -o out/plan
    """
    from rich.progress import BarColumn, TaskProgressColumn

    from covplan.io.folders import write_folder
    from covplan.mission import load_mission
    from covplan.plan.folder import plan_files
    from covplan.plan.planner import plan

    with errors():
        m = load_mission(mission)
        check_output_folder(output)
        with stages("plan") as progress:
            lm, source = load_landmarks_for(m, landmarks, progress)
        total = m.planner.duration if duration is None else duration
        t0 = time.perf_counter()
        with Progress(SpinnerColumn(), TextColumn("[bold]plan"), BarColumn(), TaskProgressColumn(),
                      TextColumn("t={task.completed:.1f}/{task.total:g} s  Cov {task.fields[cov]}"),
                      TimeElapsedColumn(), console=err, transient=True) as bar:
            task = bar.add_task("plan", total=total, cov="")

            def tick(t: float, _dur: float, cov: float) -> None:
                bar.update(task, completed=t, cov=f"{cov:.6g}")

            result = plan(m, lm, seed=seed, duration=duration, record_every=record_every,
                          progress=tick)
        wall = time.perf_counter() - t0
        write_folder(output, plan_files(result, lm, m.name, m.source, source))
        print_plan_summary(result, output, len(lm), wall)
        if strict and not result.converged:
            raise NotConvergedError(f"{mission}: did not converge ({result.reason}); the plan "
                                    f"was written to {output}")


@app.command("smooth")
def smooth_cmd(
    plan_dir: Annotated[Path, typer.Argument(help="Plan folder from `covplan plan`.",
                                             show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Trajectory folder to write.")]
    = Path("traj"),
    mission: Annotated[Path | None, typer.Option(
        "--mission", "-m", help="Mission YAML whose `smooth` settings to use.")] = None,
    speed: Annotated[float | None, typer.Option(help="Speed-norm bound, m/s [0.5].")] = None,
    accel: Annotated[float | None, typer.Option(help="Acceleration-norm bound, m/s^2 [1.0].")]
    = None,
    yaw_rate: Annotated[float | None, typer.Option(help="Yaw-rate bound, rad/s [1.0].")] = None,
    rate: Annotated[float | None, typer.Option(help="Sampling rate of the references, Hz [200].")]
    = None,
) -> None:
    """Time-parameterize the plan's paths with TOPPRA into position-velocity-yaw references.

    The speed bound holds on the norm; acceleration and yaw rate are bounded; every agent
    starts and ends at rest; all agents share one mission clock on which they are kept at
    least rho apart (departures are delayed where needed).

    Example:  covplan smooth out/plan -o out/traj --mission missions/paper_sim.yaml
    """
    from covplan.mission import load_mission
    from covplan.smooth.smooth import SmoothOptions

    with errors():
        opt = SmoothOptions()
        if mission is not None:
            opt = SmoothOptions.from_mission(load_mission(mission).smooth)
        for key, val in (("speed", speed), ("accel", accel), ("yaw_rate", yaw_rate),
                         ("rate", rate)):
            if val is not None:
                if not val > 0:
                    raise InputError(f"--{key.replace('_', '-')}: expected a value > 0, got {val:g}")
                opt = dataclasses.replace(opt, **{key: val})
        check_output_folder(output)
        print_smooth_summary(smooth_folder(plan_dir, output, opt), output)


def smooth_folder(plan_dir: Path, output: Path, opt):  # type: ignore[no-untyped-def]
    """Read a plan folder, smooth it, write the trajectory folder; the SmoothResult.

    rho, the plan's own closest approach and the agents that left come from plan.yaml."""
    from covplan.io.folders import write_folder
    from covplan.plan.folder import read_plan
    from covplan.smooth.folder import traj_files
    from covplan.smooth.smooth import smooth

    plan = read_plan(plan_dir)
    rho = float(plan.doc.get("parameters", {}).get("collision", {}).get("rho", 0.0))
    sep = plan.doc.get("separation", {}).get("min_between_agents")
    leavers = {a["name"] for a in plan.doc["agents"] if a.get("present") is False}
    with stages("smooth") as progress:
        res = smooth(plan.names, plan.paths, leavers, rho,
                     float("inf") if sep is None else float(sep), opt, progress)
        write_folder(output, traj_files(res, opt, plan_dir, leavers))
    return res


def print_smooth_summary(res, output: Path) -> None:  # type: ignore[no-untyped-def]
    import numpy as np

    t = Table(title=f"covplan smooth -> {output}", title_justify="left")
    for col in ("agent", "depart (s)", "duration (s)", "length (m)", "waypoints", "max speed",
                "max accel", "max yaw rate", "max deviation"):
        t.add_column(col, justify="left" if col == "agent" else "right")
    for a in res.agents:
        t.add_row(a.name, f"{a.start + a.delay:.2f}", f"{a.duration:.2f}", f"{a.length:.2f}",
                  "hold" if a.hold else str(a.waypoints),
                  f"{np.linalg.norm(a.velocity, axis=1).max():.3f}",
                  f"{np.linalg.norm(a.acceleration, axis=1).max():.3f}",
                  f"{np.abs(a.yaw_rate).max():.3f}", f"{a.max_deviation * 100:.1f} cm")
    out.print(t)
    if res.min_pair:
        out.print(f"closest pair on the mission clock: {res.min_pair[0]}-{res.min_pair[1]} "
                  f"{res.min_separation:.3f} m at t={res.min_t:.2f} s (required "
                  f"{res.required_separation:.3g} m)")
    for note in res.resolutions:
        err.print(f"[yellow]note:[/] {note}")
    out.print(f"smoothed in {res.seconds:.2f} s")


def parse_vehicle_overrides(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, conn = item.partition("=")
        if not sep or not name or not conn:
            raise InputError(f"--vehicle: expected NAME=CONNECTION, got {item!r}")
        out[name] = conn
    return out


def fly_folder(traj_dir: Path, mission_path: Path, output: Path | None, overrides: dict[str, str],
               dry_run: bool, accel_ff: bool = False) -> None:
    """Load, fly (or dry-run), write the flight folder, report; raises FlightError on abort."""
    import numpy as np

    from covplan.fly.fly import Flight, FlightError, FlyOptions
    from covplan.fly.folder import flight_files
    from covplan.io.folders import write_folder
    from covplan.mission import load_mission
    from covplan.smooth.folder import read_trajectories

    m = load_mission(mission_path)
    traj = read_trajectories(traj_dir)
    conns = {n: v.connection for n, v in m.fly.vehicles.items()}
    conns.update(overrides)
    unknown = sorted(set(overrides) - set(traj.names))
    if unknown:
        raise InputError(f"--vehicle: no agent named {', '.join(unknown)} in {traj_dir} "
                         f"(agents: {', '.join(traj.names)})")
    origins = {n: np.array(v.origin) for n, v in m.fly.vehicles.items() if v.origin is not None}
    opt = FlyOptions.from_mission(m.fly, accel_ff=accel_ff)
    if output is not None and not dry_run:
        check_output_folder(output)
    live = LiveTable()
    flight = Flight(traj, conns, origins, opt, on_status=live.update)
    if dry_run:
        res = flight.dry_run()
        t = Table(title="covplan fly --dry-run (nothing armed)", title_justify="left")
        for col in ("vehicle", "connection", "autopilot", "mode", "armed", "position (m)",
                    "start distance", "reachable"):
            t.add_column(col)
        for r in res.report:
            pos = "" if r["position"] is None else " ".join(f"{x:.2f}" for x in r["position"])
            d = "" if r["distance_to_start"] is None else f"{r['distance_to_start']:.2f} m"
            t.add_row(r["name"], r["connection"], r["autopilot"], r["mode"], str(r["armed"]), pos,
                      d, "yes" if r["reachable"] else "[red]no[/]")
        out.print(t)
        return
    with live:
        res = flight.run()
    if output is not None:
        write_folder(output, flight_files(res, opt, traj_dir.name))
    t = Table(title=f"covplan fly -> {output}", title_justify="left")
    for col in ("vehicle", "autopilot", "status", "max error", "mean error", "final error",
                "reason"):
        t.add_column(col)
    for run in res.vehicles:
        e = np.array(run.errors)
        t.add_row(run.name, run.link.autopilot, run.status,
                  f"{e.max():.3f} m" if len(e) else "", f"{e.mean():.3f} m" if len(e) else "",
                  f"{run.final_error:.3f} m" if np.isfinite(run.final_error) else "",
                  run.reason)
    out.print(t)
    for run in res.vehicles:
        for text in run.link.statustexts:
            err.print(f"[dim]{run.name}: {text}[/]")
    if not res.completed:
        code = 130 if "interrupted" in res.reason else 4
        raise FlightError(f"flight aborted: {res.reason}; every vehicle was sent on_abort "
                          f"({opt.on_abort}); the log is in {output}", code)


class LiveTable:
    """The live rich table of a flight: vehicle, autopilot, mode, armed, phase, error, link."""

    def __init__(self) -> None:
        from rich.live import Live

        self.live = Live(Table(), console=err, refresh_per_second=4, transient=False)

    def __enter__(self) -> LiveTable:
        self.live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.live.__exit__(None, None, None)

    def update(self, runs) -> None:  # type: ignore[no-untyped-def]
        import math

        t = Table(title="covplan fly", title_justify="left")
        for col in ("vehicle", "autopilot", "mode", "armed", "phase", "error", "link age"):
            t.add_column(col)
        for r in runs:
            age = r.link.heartbeat_age()
            t.add_row(r.name, r.link.autopilot, r.link.mode, "yes" if r.link.armed else "no",
                      r.phase, "" if math.isnan(r.error) else f"{r.error:.2f} m",
                      "" if math.isinf(age) else f"{age:.1f} s")
        self.live.update(t)


@app.command("fly")
def fly_cmd(
    traj_dir: Annotated[Path, typer.Argument(help="Trajectory folder from `covplan smooth`.",
                                             show_default=False)],
    mission: Annotated[Path, typer.Option("--mission", "-m", help="Mission YAML (fly settings, "
                                          "vehicles).", show_default=False)],
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Flight folder to write.")]
    = None,
    vehicle: Annotated[list[str] | None, typer.Option(
        "--vehicle", help="NAME=CONNECTION, overriding the mission (repeatable).")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Connect and report; arm nothing.")]
    = False,
    accel_ff: Annotated[bool, typer.Option("--accel-ff", help="Send acceleration feed-forward "
                                           "(type_mask 2048).")] = False,
) -> None:
    """Stream the references to every vehicle over MAVLink (PX4 offboard, ArduPilot guided).

    Arms, takes off, flies each vehicle to its start, streams the references on one clock,
    holds the final poses, then lands. A lost link, a tracking error, a mode taken away or
    Ctrl-C sends every vehicle to fly.on_abort; the log is kept.

    Example:  covplan fly out/traj -m missions/paper_sim.yaml -o out/flight
    """
    with errors():
        if output is None and not dry_run:
            raise InputError("fly: give -o FLIGHT_DIR (or --dry-run)")
        fly_folder(traj_dir, mission, output, parse_vehicle_overrides(vehicle or []), dry_run,
                   accel_ff)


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


@app.command("run")
def run_cmd(
    mission: Annotated[Path, typer.Argument(help="Mission YAML.", show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Output folder.")] = Path("out"),
    sim: Annotated[bool, typer.Option("--sim", help="Fly a simulated fleet started here.")]
    = False,
    autopilot: Annotated[str, typer.Option(help="Simulated autopilot: px4 | ardupilot.")]
    = "px4",
) -> None:
    """The whole pipeline: extract -> plan -> smooth -> fly, into OUT/{landmarks.ply, plan/,
    traj/, flight/}.

    Example:  covplan run missions/paper_sim.yaml -o out --sim
    """
    from covplan.fly.sim import SimFleet, SimOptions
    from covplan.io.folders import write_folder
    from covplan.io.landmarks import write_landmarks
    from covplan.mission import load_mission
    from covplan.plan.folder import plan_files
    from covplan.plan.planner import plan
    from covplan.smooth.smooth import SmoothOptions

    with errors():
        if autopilot not in ("px4", "ardupilot"):
            raise InputError(f"--autopilot: expected px4 or ardupilot, got {autopilot!r}")
        m = load_mission(mission)
        output.mkdir(parents=True, exist_ok=True)
        lm_path = output / "landmarks.ply"
        with stages("extract") as progress:
            lm, source = load_landmarks_for(m, None, progress)
            write_landmarks(lm_path, lm)
        out.print(f"extract: {len(lm)} landmarks -> {lm_path}")
        with stages("plan"):
            result = plan(m, lm)
            write_folder(output / "plan", plan_files(result, lm, m.name, m.source, source))
        out.print(f"plan: {'converged' if result.converged else 'NOT converged'} ({result.reason})"
                  f" -> {output / 'plan'}")
        res = smooth_folder(output / "plan", output / "traj", SmoothOptions.from_mission(m.smooth))
        out.print(f"smooth: {len(res.agents)} agents, closest pair {res.min_separation:.2f} m -> "
                  f"{output / 'traj'}")
        overrides: dict[str, str] = {}
        fleet = None
        if sim:
            names = [a.name for a in res.agents]
            ports = free_udp_ports(len(names))
            starts = {a.name: tuple(a.position[0]) for a in res.agents}
            origins = {n: v.origin for n, v in m.fly.vehicles.items()}
            fleet = SimFleet(sim_vehicles(names, starts, ports, origins),
                             SimOptions(autopilot=autopilot, ready_delay=1.0)).start()
            overrides = {n: f"udpin:127.0.0.1:{port}" for n, port in zip(names, ports,
                                                                        strict=True)}
        try:
            fly_folder(output / "traj", mission, output / "flight", overrides, False)
        finally:
            if fleet is not None:
                fleet.stop()


@app.command("report")
def report_cmd(
    path: Annotated[Path, typer.Argument(help="A plan, trajectory or flight folder, or the "
                                         "output folder of `covplan run`.", show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Report folder to write.")]
    = Path("report"),
    mission: Annotated[Path | None, typer.Option(
        "--mission", "-m", help="Mission YAML: per-agent footprints, camera, structure mesh.")]
    = None,
    fmt: Annotated[str, typer.Option("--format", help="png | svg")] = "png",
    html: Annotated[bool, typer.Option("--html/--no-html", help="Write report.html.")] = True,
) -> None:
    """See and trust a plan before anything flies: the paper's figures and a coverage audit.

    footprint (Fig. 1), snapshots (Fig. 2), coverage (Fig. 3), trajectories (Fig. 7),
    flight_coverage (Fig. 8), report.html, audit.yaml and unseen.ply.

    Example:  covplan report out -m missions/paper_sim.yaml -o out/report
    """
    from covplan.io.folders import atomic_folder
    from covplan.mission import load_mission
    from covplan.report.report import make_report

    with errors():
        m = load_mission(mission) if mission is not None else None
        check_output_folder(output)
        with atomic_folder(output) as tmp, stages("report") as progress:
            doc, files = make_report(path, m, tmp, fmt, html, progress)
        print_audit(doc, output, [output / f.name for f in files])


def print_audit(doc: dict, output: Path, files: list[Path]) -> None:
    t = Table(title=f"covplan report -> {output}", title_justify="left")
    for col in ("agent", "landmarks", "stand-off median (min-max)", "D", "view angle median/p90",
                "seen by owner"):
        t.add_column(col)
    for a in doc["agents"]:
        s, v = a["standoff"], a["view_angle_deg"]
        t.add_row(a["name"], str(a["landmarks"]), f"{s['median']} ({s['min']}-{s['max']}) m",
                  f"{s['D']:g}", f"{v['median']} / {v['p90']} deg", f"{a['seen_by_owner']:.1%}")
    out.print(t)
    c, v, sf = doc["coverage"], doc["voronoi"], doc["safety"]
    out.print(f"Voronoi certificate: {'passed' if v['passed'] else '[red]FAILED[/]'} (max vis gap "
              f"{v['max_vis_gap']}, max gradient {v['max_gradient']})")
    out.print(f"seen: {c['seen_by_owner']:.1%} of {c['landmarks']} landmarks by their owner, "
              f"{c['seen_by_any']:.1%} by any agent; {c['unseen']} unseen -> unseen.ply "
              f"(surface: {doc['surface']})")
    for kind in ("planned", "smoothed", "flown"):
        if kind in sf:
            k = sf[kind]
            out.print(f"safety ({kind}): closest agents {k['between_agents']} m "
                      f"{k['pair'] or ''}, closest to the structure {k['to_structure']} m "
                      f"(rho {sf['rho']:g})")
    out.print("wrote " + ", ".join(f.name for f in files))


def check_output_folder(path: Path) -> None:
    """Fail before any work if ``path`` cannot become a folder."""
    from covplan.io.folders import check_folder_target

    check_folder_target(Path(path))


def print_plan_summary(result, output: Path, m: int, wall: float) -> None:  # type: ignore[no-untyped-def]
    import numpy as np

    counts = np.bincount(result.owner, minlength=len(result.names))
    t = Table(title=f"covplan plan -> {output}", title_justify="left")
    for col in ("agent", "position (m)", "direction", "landmarks", "cov", "gradient p/u", "held"):
        t.add_column(col, justify="right" if col not in ("agent",) else "left")
    for i, name in enumerate(result.names):
        if not result.present[i]:
            t.add_row(name, "(left)", "", "", "", "", "")
            continue
        p, u = result.positions[i], result.directions[i]
        g = result.gradients[i]
        t.add_row(name, f"{p[0]:.2f} {p[1]:.2f} {p[2]:.2f}", f"{u[0]:.2f} {u[1]:.2f} {u[2]:.2f}",
                  str(counts[i]), f"{result.covs[i]:.5g}", f"{g[0]:.1e} / {g[1]:.1e}",
                  "yes" if result.held[i] else "")
    out.print(t)
    status = "[green]converged[/]" if result.converged else "[yellow]not converged[/]"
    moved = sum(e.moved for e in result.exchanges)
    out.print(f"{status}: {result.reason}")
    out.print(f"total Cov {result.total:.6g} over {m} landmarks; {len(result.exchanges)} exchanges "
              f"moved {moved} landmarks; max vis gap {result.max_vis_gap:.3g}; "
              f"{result.steps} steps in {wall:.2f} s")
    if result.min_separation_pair:
        a, b = result.min_separation_pair
        out.print(f"closest agents: {a}-{b} {result.min_separation:.3f} m at "
                  f"t={result.min_separation_t:.2f} s; closest to the structure "
                  f"{result.min_structure_distance:.3f} m")


def main() -> None:
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
