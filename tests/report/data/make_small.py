"""Regenerate the small bundled result of the report's browser test (committed beside this
file): ``python tests/report/data/make_small.py``. It plans and smooths small.yaml into
small/plan and small/traj, and writes small/flight: a synthetic flight that follows the
references with a lag (0.3 s for uav1, 0.8 s for uav2, whose z also wobbles by 5 cm at 1 Hz),
so the report has tracking errors to show and a flown speed over the bound. Deterministic."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import yaml
from typer.testing import CliRunner

from covplan.cli import app
from covplan.io.folders import fmt

HERE = Path(__file__).resolve().parent
LAG = {"uav1": 0.3, "uav2": 0.8}
RATE = 10.0  # Hz: the flight log's rows
TAIL = 2.0  # s the vehicles hover at the end


def main() -> None:
    out = HERE / "small"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir()
    mission = str(HERE / "small.yaml")
    r = CliRunner()
    for args in (["plan", mission, "-o", str(out / "plan")],
                 ["smooth", str(out / "plan"), "-m", mission, "-o", str(out / "traj")]):
        res = r.invoke(app, args)
        assert res.exit_code == 0, res.output
    from covplan.smooth.folder import read_trajectories

    tr = read_trajectories(out / "traj")
    lines = ["agent,t,x_ref,y_ref,z_ref,yaw_ref,pitch_ref,x,y,z,yaw,pitch"]
    for n in tr.names:
        a = tr.agents[n]
        t = np.arange(0.0, float(a["t"][-1]) + TAIL, 1.0 / RATE)

        def at(tt, key, col=None, a=a):
            v = a[key] if col is None else a[key][:, col]
            return np.interp(tt, a["t"], v)

        lag = LAG[n]
        for tm in t:
            ref = [at(tm, "pos", c) for c in range(3)] + [at(tm, "yaw"), at(tm, "pitch")]
            pos = [at(tm - lag, "pos", c) for c in range(3)]
            if n == "uav2":
                pos[2] += 0.05 * np.sin(2 * np.pi * tm)
            flown = pos + [at(tm - lag, "yaw"), at(tm - lag, "pitch")]
            lines.append(",".join([n, f"{tm:.4f}", *(fmt(float(x)) for x in ref + flown)]))
    (out / "flight").mkdir()
    (out / "flight" / "flight.csv").write_text("\n".join(lines) + "\n")
    doc = {"trajectories": "traj", "outcome": "completed",
           "reason": "synthetic flight for the report's browser test",
           "vehicles": [{"name": n} for n in tr.names]}
    (out / "flight" / "flight.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))


if __name__ == "__main__":
    main()
