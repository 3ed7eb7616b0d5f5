"""Benchmark `covplan export` and `covplan upload` on a 16-vehicle fleet.

    python bench/export.py

A synthetic fleet: 16 vehicles on a ring, each flying a 60 s wandering path sampled at 200 Hz
(the size of a long smoothed trajectory). Times the export (thinning, the MAVLink items, the
separation check along the waypoint legs, every file), then one vehicle's mission upload and
read-back over UDP loopback against the simulated PX4 (mission protocol round trips).
Figures only: nothing is asserted.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from covplan.cli.sim import free_udp_ports  # noqa: E402
from covplan.export.export import export_fleet  # noqa: E402
from covplan.export.items import ExportOptions  # noqa: E402
from covplan.fly.fly import VehicleLink  # noqa: E402
from covplan.fly.mission_protocol import MissionClient, compare  # noqa: E402
from covplan.fly.sim import SimFleet, SimOptions, SimSpawn  # noqa: E402
from covplan.fly.sim_mission import attach  # noqa: E402
from covplan.io.geo import Geo  # noqa: E402
from covplan.mission import parse_mission  # noqa: E402
from covplan.smooth.folder import Trajectories  # noqa: E402


def fleet(n: int, seconds: float, rate: float) -> Trajectories:
    rng = np.random.default_rng(0)
    t = np.arange(0, seconds + 1e-9, 1 / rate)
    agents = {}
    for k in range(n):
        a = 2 * math.pi * k / n
        start = np.array([20 * math.cos(a), 20 * math.sin(a), 3.0])
        vel = np.cumsum(rng.normal(size=(len(t), 3)) * 0.01, axis=0)
        vel[:, 2] *= 0.1
        pos = start + np.cumsum(vel, axis=0) / rate
        yaw = np.unwrap(np.arctan2(-pos[:, 1], -pos[:, 0]))
        agents[f"uav{k + 1}"] = {"t": t, "pos": pos, "vel": vel, "acc": np.zeros_like(vel),
                                 "yaw": yaw, "yaw_rate": np.gradient(yaw, t),
                                 "pitch": np.full(len(t), -0.2)}
    return Trajectories(Path("bench-traj"), {"parameters": {"rate": rate}}, agents)


def main() -> None:
    n = 16
    traj = fleet(n, 60.0, 200.0)
    m = parse_mission({"agents": [{"name": f"uav{k + 1}", "position": [k, 0, 3]} for k in range(n)],
                       "geo": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
                       "planner": {"bounds": {"min": [-40, -40, 0.5], "max": [40, 40, 20]}}},
                      Path("bench.yaml"))
    assert m.geo == Geo(47.397742, 8.545594, 488.0)
    opt = ExportOptions.from_mission(m)
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        res = export_fleet(traj, m, opt)
        times.append(time.perf_counter() - t0)
    items = sum(len(v.items) for v in res.vehicles)
    samples = sum(len(a["t"]) for a in traj.agents.values())
    print(f"export: {n} vehicles, {samples:,} trajectory samples -> {items} mission items, "
          f"{len(res.files)} files: median {statistics.median(times):.3f} s of 3 "
          f"(min {min(times):.3f} s); closest pair {res.separation.min_distance:.2f} m, "
          f"{len(res.separation.below)} intervals below rho")

    vm = max(res.vehicles, key=lambda v: len(v.items))
    port = free_udp_ports(1)[0]
    sim = SimFleet([SimSpawn("uav1", 1, f"127.0.0.1:{port}")], SimOptions(autopilot="px4"))
    attach(sim)
    sim.start()
    link = VehicleLink("uav1", f"udpin:127.0.0.1:{port}", 255)
    try:
        link.wait_heartbeat(10.0)
        client = MissionClient(link)
        up, down = [], []
        for _ in range(3):
            t0 = time.perf_counter()
            client.upload(vm.upload_items)
            up.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            got = client.download()
            down.append(time.perf_counter() - t0)
            assert not compare(vm.upload_items, got, False)
        k = len(vm.upload_items)
        print(f"upload over UDP loopback (simulated PX4): {k} items, median "
              f"{statistics.median(up) * 1000:.0f} ms of 3; download "
              f"{statistics.median(down) * 1000:.0f} ms ({k / statistics.median(up):.0f} "
              f"items/s up)")
    finally:
        link.close()
        sim.stop()


if __name__ == "__main__":
    main()
