"""The sweep folder: what `covplan sweep` writes.

    sweep.csv      one row per finished run, by agents, D, seed (never by completion):
                   run,agents,D,seed,seen_by_owner,seen_by_any,unseen,total_cov,converged,t_end,steps
    timing.csv     run,wall_s,cpu_s,worker: where and how long each run took (the one file that
                   differs between two sweeps of the same inputs)
    sweep.yaml     parameters, runs planned/finished, the best run per combination, the
                   recommendation, the best plan of each fleet size
    sweep.png      seen share and Cov against fleet size, spread over seeds, a curve per D
    best/<n>/      the best plan of fleet size n: a plan folder (covplan.plan.folder) plus
                   mission.yaml, the mission of that very team, for smooth / fly / report

The folder is written whole into a temporary sibling and renamed into place, a partial sweep
(Ctrl-C) too; ``plan.yaml`` of a best-of-K plan gets its ``starts`` section here.
"""

from __future__ import annotations

import io
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from covplan import __version__  # noqa: E402
from covplan.io.folders import atomic_folder, csv_text, fmt, sig  # noqa: E402
from covplan.io.landmarks import Landmarks, write_landmarks  # noqa: E402
from covplan.mission import Mission, parse_mission  # noqa: E402
from covplan.plan.folder import plan_files  # noqa: E402
from covplan.sweep.sweep import RunResult, StartsResult, SweepResult  # noqa: E402

CSV_COLUMNS = ["run", "agents", "D", "seed", "seen_by_owner", "seen_by_any", "unseen",
               "total_cov", "converged", "t_end", "steps"]


def sweep_csv(res: SweepResult) -> str:
    rows = [[r.run.index, r.run.agents, f"{r.run.D:g}", r.run.seed, fmt(r.seen_by_owner, 4),
             fmt(r.seen_by_any, 4), r.unseen, fmt(r.total_cov, 4), int(r.converged),
             fmt(r.t_end, 2), r.steps] for r in res.ordered()]
    return csv_text(CSV_COLUMNS, rows)


def timing_csv(res: SweepResult) -> str:
    return csv_text(["run", "wall_s", "cpu_s", "worker"],
                    [[r.run.index, fmt(r.wall, 3), fmt(r.cpu, 3), r.worker] for r in res.ordered()])


def _run_doc(r: RunResult) -> dict[str, Any]:
    return {"agents": r.run.agents, "D": r.run.D, "seed": r.run.seed, "run": r.run.index,
            "seen_by_any": sig(r.seen_by_any, 4), "seen_by_owner": sig(r.seen_by_owner, 4),
            "total_cov": sig(r.total_cov, 6), "converged": r.converged}


def _span(values: list[Any]) -> str:
    return f"{values[0]:g}..{values[-1]:g}" if len(values) > 1 else f"{values[0]:g}"


def sweep_doc(res: SweepResult, mission: Mission, landmarks: int) -> dict[str, Any]:
    o = res.options
    Ds = sorted({r.D for r in res.runs})
    rec = res.recommendation()
    best_fleet = res.best_per_fleet()
    target = f"{100 * o.target_seen:g}%"
    if rec is not None:
        recommendation = {
            "agents": rec.run.agents, "D": rec.run.D, "seed": rec.run.seed,
            "seen_by_any": sig(rec.seen_by_any, 4), "plan": f"best/{rec.run.agents}",
            "statement": f"{rec.run.agents} agents at D = {rec.run.D:g} m see "
                         f"{100 * rec.seen_by_any:.1f}% of the landmarks (target {target})"}
    elif best_fleet:
        top = max(best_fleet.values(), key=lambda r: (r.seen_by_any, -r.run.agents))
        recommendation = {
            "agents": None, "D": None,
            "statement": f"no fleet of {_span(sorted(best_fleet))} agents at D = "
                         f"{', '.join(f'{d:g}' for d in Ds)} m reaches {target} of the landmarks "
                         f"seen; the most is {100 * top.seen_by_any:.1f}% with {top.run.agents} "
                         f"agents at D = {top.run.D:g} m"}
    else:
        recommendation = {"agents": None, "D": None, "statement": "no run finished"}
    layout = mission.layout
    return {
        "covplan": __version__,
        "mission": {"name": mission.name, "file": mission.source.name},
        "parameters": {
            "agents": list(o.agents), "seeds": o.seeds, "D": Ds, "target_seen": o.target_seen,
            "duration": o.duration if o.duration is not None else mission.planner.duration,
            "layout": {"layout": layout.layout if layout else "ring",
                       "names": layout.names if layout else "uav",
                       "standoff": (layout.standoff if layout and layout.standoff is not None
                                    and o.D is None else "D"),
                       "altitude": list(layout.altitude) if layout and layout.altitude else None},
            "landmarks": landmarks,
        },
        "runs": {"planned": len(res.runs), "finished": len(res.results),
                 "complete": res.complete, "interrupted": res.interrupted},
        "recommendation": recommendation,
        "best": [_run_doc(r) for r in res.best_per_combination()],
        "best_plans": {n: f"best/{n}" for n in sorted(best_fleet)},
    }


def sweep_png(res: SweepResult, target: float) -> bytes:
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    Ds = sorted({r.D for r in res.runs})
    cmap = plt.get_cmap("viridis")
    rows = res.ordered()
    for k, D in enumerate(Ds):
        color = cmap(k / max(len(Ds) - 1, 1) * 0.85)
        ns = sorted({r.run.agents for r in rows if r.run.D == D})
        if not ns:
            continue
        for ax, key in ((ax1, "seen_by_any"), (ax2, "total_cov")):
            vals = [np.array([getattr(r, key) for r in rows if r.run.D == D and r.run.agents == n])
                    for n in ns]
            med = np.array([np.median(v) for v in vals])
            lo = np.array([v.min() for v in vals])
            hi = np.array([v.max() for v in vals])
            scale = 100.0 if key == "seen_by_any" else 1.0
            ax.fill_between(ns, lo * scale, hi * scale, color=color, alpha=0.2, linewidth=0)
            ax.plot(ns, med * scale, "o-", color=color, label=f"D = {D:g} m")
    ax1.axhline(100 * target, color="k", linestyle="--", linewidth=1, label="target")
    ax1.set_xlabel("agents")
    ax1.set_ylabel("landmarks seen by any agent (%)")
    ax1.set_title("seen share (median, min-max over seeds)")
    ax2.set_xlabel("agents")
    ax2.set_ylabel("total Cov")
    ax2.set_title("Cov (median, min-max over seeds)")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # a fleet has whole agents
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def team_mission_yaml(mission: Mission, r: RunResult, landmarks_file: str) -> str:
    """The mission of the team run ``r`` planned, as a mission file beside its plan: the
    source mission with the agents listed, the run's D, seed and duration (the settings that
    produced the plan), paths made absolute (the
    landmarks: ``landmarks_file`` beside it), fly.vehicles kept for the agents it has."""
    raw = yaml.safe_load(mission.source.read_text()) or {}
    m = r.mission
    raw["agents"] = [{"name": a.name, "position": [sig(x) for x in a.position],
                      "direction": [sig(x) for x in a.direction]} for a in m.agents]
    raw["footprint"] = {**(raw.get("footprint") or {}), "D": float(m.footprint.D)}
    # the settings that produced the plan: its seed and its time limit (a sweep's --duration
    # overrides planner.duration: the team's file must say so, or it replans differently)
    raw["planner"] = {**(raw.get("planner") or {}), "seed": int(r.plan.params["planner"]["seed"]),
                      "duration": float(r.plan.params["planner"]["duration"])}
    if raw.get("structure") is not None and m.structure is not None:
        raw["structure"] = {**raw["structure"], "path": str(m.structure.path.resolve())}
    raw["landmarks"] = landmarks_file
    if isinstance(raw.get("obstacles"), str):
        raw["obstacles"] = str((mission.source.parent / raw["obstacles"]).resolve())
    names = {a.name for a in m.agents}
    fly = raw.get("fly") or {}
    if isinstance(fly.get("vehicles"), dict):
        fly["vehicles"] = {k: v for k, v in fly["vehicles"].items() if k in names}
        raw["fly"] = fly
    head = (f"# written by covplan sweep {__version__} from {mission.source.name}: run "
            f"{r.run.index} ({len(m.agents)} agents, D {m.footprint.D:g} m, seed {r.run.seed})\n")
    return head + yaml.safe_dump(raw, sort_keys=False, default_flow_style=None, width=100)


def _write_files(folder: Path, files: dict[str, bytes | str | Landmarks]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, content in files.items():
        if isinstance(content, Landmarks):
            write_landmarks(folder / name, content)
        elif isinstance(content, bytes):
            (folder / name).write_bytes(content)
        else:
            (folder / name).write_text(content)


def write_sweep(target: Path, res: SweepResult, mission: Mission, landmarks: Landmarks,
                landmarks_source: str, inputs: Iterable[Path | None] = (),
                force: bool = False) -> None:
    """Write the sweep folder (see the module docstring) atomically, under the output-folder
    rule of covplan.io.folders (``inputs``: the command's inputs; ``force``: see there)."""
    files: dict[str, bytes | str | Landmarks] = {
        "sweep.csv": sweep_csv(res), "timing.csv": timing_csv(res),
        "sweep.yaml": yaml.safe_dump(sweep_doc(res, mission, len(landmarks)), sort_keys=False,
                                     default_flow_style=None, width=100),
        "sweep.png": sweep_png(res, res.options.target_seen),
    }
    with atomic_folder(target, "sweep", inputs, force) as tmp:
        _write_files(tmp, files)
        for n, r in sorted(res.best_per_fleet().items()):
            folder = tmp / "best" / str(n)
            src = f"{landmarks_source}; covplan sweep run {r.run.index}"
            _write_files(folder, plan_files(r.plan, landmarks, r.mission.name, mission.source, src))
            text = team_mission_yaml(mission, r, "landmarks.ply")
            parse_mission(yaml.safe_load(text), folder / "mission.yaml")  # it must load as it is
            (folder / "mission.yaml").write_text(text)


def starts_plan_yaml(plan_yaml: str, res: StartsResult) -> str:
    """plan.yaml of the kept run with a ``starts`` section: every run's Cov and the kept one."""
    doc = yaml.safe_load(plan_yaml)
    doc["starts"] = {
        "runs": [{"run": r.run.index, "total_cov": sig(r.total_cov), "converged": r.converged,
                  "t_end": sig(r.t_end)} for r in res.runs],
        "kept": res.kept,
        "perturbation": "run 0: the mission's starts; run k: each start moved up to 0.5 D and "
                        "its view turned by about 0.5 rad, seeded by (planner seed, k)",
    }
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)
