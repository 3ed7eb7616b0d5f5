"""Tracking errors of `covplan fly` on a trajectory folder, several runs, figures only.

    python bench/fly_tracking.py TRAJ_DIR -m MISSION [--runs 3] [--sim px4|ardupilot]
        [--no-accel-ff] [--vehicle NAME=CONNECTION ...] [--start-tolerance M] [--still-speed V]

With --sim it starts the built-in fleet (one PX4- or ArduPilot-flavoured vehicle per agent,
under its start) for every run; without, it flies the vehicles the mission (or --vehicle)
names, e.g. a PX4 SITL. Prints per run and vehicle the max, mean and final tracking errors
and the median over runs. Nothing here is asserted.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from covplan.cli.fly import fly_folder, parse_vehicle_overrides  # noqa: E402
from covplan.cli.sim import free_udp_ports, sim_vehicles  # noqa: E402
from covplan.errors import CovplanError  # noqa: E402
from covplan.fly.sim import SimFleet, SimOptions  # noqa: E402
from covplan.mission import load_mission  # noqa: E402
from covplan.smooth.folder import read_trajectories  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("traj", type=Path)
    ap.add_argument("-m", "--mission", type=Path, required=True)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--sim", choices=["px4", "ardupilot"])
    ap.add_argument("--no-accel-ff", action="store_true")
    ap.add_argument("--vehicle", action="append", default=[])
    ap.add_argument("--pause", type=float, default=5.0, help="s between real-vehicle runs")
    ap.add_argument("--start-tolerance", type=float, help="m (fly.start_tolerance)")
    ap.add_argument("--still-speed", type=float, help="m/s (fly.still_speed)")
    a = ap.parse_args()
    m = load_mission(a.mission)
    traj = read_trajectories(a.traj)
    table: dict[str, list[tuple[float, float, float]]] = {}
    for k in range(a.runs):
        overrides = parse_vehicle_overrides(a.vehicle)
        fleet = None
        if a.sim:
            ports = free_udp_ports(len(traj.names))
            starts = {n: tuple(float(x) for x in r["pos"][0]) for n, r in traj.agents.items()}
            origins = {n: v.origin for n, v in m.fly.vehicles.items()}
            fleet = SimFleet(sim_vehicles(traj.names, starts, ports, origins, m.geo),
                             SimOptions(autopilot=a.sim, ready_delay=1.0)).start()
            overrides = {n: f"udpin:127.0.0.1:{p}" for n, p in zip(traj.names, ports, strict=True)}
        out = Path(tempfile.mkdtemp(prefix="covplan-bench-fly-")) / "flight"
        t0 = time.monotonic()
        try:
            opts = {k: v for k, v in (("start_tolerance", a.start_tolerance),
                                      ("still_speed", a.still_speed)) if v is not None}
            fly_folder(a.traj, a.mission, out, overrides, False, not a.no_accel_ff, opts)
        except CovplanError as exc:
            print(f"run {k + 1}: {exc}")
        finally:
            if fleet is not None:
                fleet.stop()
        doc = yaml.safe_load((out / "flight.yaml").read_text())
        print(f"run {k + 1}: {doc['outcome']} in {time.monotonic() - t0:.1f} s (whole flight)")
        for v in doc["vehicles"]:
            print(f"  {v['name']}: max {v['max_error']} m, mean {v['mean_error']} m, final "
                  f"{v['final_error']} m, frame {v['frame']}")
            if v["max_error"] is not None and v["final_error"] is not None:
                table.setdefault(v["name"], []).append((v["max_error"], v["mean_error"],
                                                        v["final_error"]))
        if not a.sim and k + 1 < a.runs:
            time.sleep(a.pause)
    for name, rows in table.items():
        mx, mn, fn = zip(*rows, strict=True)
        print(f"{name}: median of {len(rows)} runs: max {statistics.median(mx):.3f} m, mean "
              f"{statistics.median(mn):.3f} m, final {statistics.median(fn):.3f} m; worst max "
              f"{max(mx):.3f} m, worst final {max(fn):.3f} m")


if __name__ == "__main__":
    main()
