"""``covplan report``: the paper's figures for any mission, and a coverage audit.

Reads a plan folder (required), and the trajectory and flight folders beside it when there
are any: PATH may be a plan, trajectory or flight folder, or the output folder of
`covplan run` (holding plan/, traj/, flight/). Figures are drawn headless (matplotlib Agg):

    footprint   Fig. 1: each distinct footprint (15) in the plane through the sensor axis
    snapshots   Fig. 2: landmarks by owner and the agents' poses at six instants
    coverage    Fig. 3: coverage per agent and total, exchanges marked; landmarks held
    trajectories Fig. 7: planned, smoothed and flown paths; speed against its bound
    flight_coverage Fig. 8: coverage attained along the flown (or smoothed) paths
    reconfigurations (a flight whose team changed in flight) Fig. 3 of the flight: coverage
                of the team present over time, segment by segment, leaves/joins marked
    report.html one self-contained interactive page (plotly inlined)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

from covplan import __version__  # noqa: E402
from covplan.errors import InputError  # noqa: E402
from covplan.io import files  # noqa: E402
from covplan.io.files import read_table, yaml_mapping  # noqa: E402
from covplan.io.folders import sig  # noqa: E402
from covplan.io.landmarks import Landmarks  # noqa: E402
from covplan.io.surface import Surface, landmark_spacing  # noqa: E402
from covplan.mission import Mission  # noqa: E402
from covplan.plan import kernels  # noqa: E402
from covplan.plan.folder import (  # noqa: E402
    PlanData,
    certificate_failures,
    read_changes,
    read_exchanges,
    read_plan,
)
from covplan.plan.model import FootprintParams, footprint  # noqa: E402
from covplan.plan.planner import agent_footprint  # noqa: E402
from covplan.report import segments  # noqa: E402
from covplan.report import verdicts as vd  # noqa: E402
from covplan.report.audit import (  # noqa: E402
    REASONS,
    angles_to_inward,
    audit_camera,
    camera_directions,
    closest_approach,
    directions_from_yaw_pitch,
    seen_mask,
    unseen_reasons,
)
from covplan.smooth.folder import Trajectories, read_trajectories  # noqa: E402
from covplan.smooth.smooth import SEPARATION_TOL, required_separation  # noqa: E402

FIGURES = ("footprint", "snapshots", "coverage", "trajectories", "flight_coverage")
FOOTPRINT_LABEL = {  # footprint.png's colour bar, per footprint model
    "paper": "how well a landmark there is seen\nf of (15), m² (0 is best)",
    "camera": "how well a landmark there is seen\nf of the camera model, m² (D² is best)"}
DPI = 110
# What the pictures draw; the audit always uses every landmark.
DRAW_POINTS = 20_000  # landmarks per 3-D panel of a figure (a PNG shows no more)
HTML_POINTS = 100_000  # landmarks in report.html's 3-D view (a browser stays responsive)
FLIGHT_SAMPLES = 150  # poses per agent along which Fig. 8's coverage is evaluated
SURFACE_POINTS = 200_000  # landmarks the occlusion surface is reconstructed from


@dataclass
class Inputs:
    """What a report can draw on. Flight columns per agent: t, ref (T, 3), pos (T, 3), yaw,
    and pitch (T,) rad when the flight log has the gimbal pitch flown."""

    plan: PlanData
    traj: Trajectories | None = None
    flight: dict[str, dict[str, np.ndarray]] | None = None
    flight_doc: dict | None = None
    coverage: dict[str, np.ndarray] = field(default_factory=dict)
    changes: list[tuple[float, int, str, str]] = field(default_factory=list)
    found: list[str] = field(default_factory=list)
    reconfigurations: list[segments.Reconfiguration] = field(default_factory=list)


def _sibling(path: Path, key: str, default: str) -> str:
    """The name of the folder a YAML file says its input was (a plain name beside it)."""
    doc = yaml_mapping(path, path.name)
    name = doc.get(key, default)
    if not isinstance(name, str) or not name or "/" in name or "\\" in name or name in (".", ".."):
        raise InputError(f"{path}: {key}: expected the name of a folder beside it, got "
                         f"{str(name)[:40]!r}")
    return name


def find_folders(path: Path) -> tuple[Path, Path | None, Path | None]:
    """The plan, trajectory and flight folders that ``path`` names or stands beside."""
    path = Path(path)
    if not path.is_dir():
        raise InputError(f"{path}: no such folder (expected a plan, trajectory or flight folder)")
    plan_dir = traj_dir = flight_dir = None
    if (path / "plan.yaml").exists():
        plan_dir = path
    elif (path / "smooth.yaml").exists():
        traj_dir = path
    elif (path / "flight.yaml").exists():
        flight_dir = path
    elif (path / "plan").is_dir():
        plan_dir = path / "plan"
    else:
        raise InputError(f"{path}: not a plan, trajectory or flight folder (no plan.yaml, "
                         "smooth.yaml or flight.yaml, and no plan/ inside)")
    parent = path.parent if plan_dir != path / "plan" else path
    if flight_dir is not None:
        traj_dir = flight_dir.parent / _sibling(flight_dir / "flight.yaml", "trajectories", "traj")
        if not (traj_dir / "smooth.yaml").exists():
            raise InputError(f"{flight_dir}: its trajectory folder {traj_dir} is missing "
                             "(needed to find the plan)")
    if traj_dir is not None and plan_dir is None:
        plan_dir = traj_dir.parent / _sibling(traj_dir / "smooth.yaml", "plan", "plan")
        if not (plan_dir / "plan.yaml").exists():
            raise InputError(f"{traj_dir}: its plan folder {plan_dir} is missing (the report "
                             "needs the plan's landmarks and assignment)")
    assert plan_dir is not None
    if traj_dir is None and (parent / "traj" / "smooth.yaml").exists():
        traj_dir = parent / "traj"
    if flight_dir is None and traj_dir is not None and (traj_dir.parent / "flight" /
                                                          "flight.yaml").exists():
        flight_dir = traj_dir.parent / "flight"
    return plan_dir, traj_dir, flight_dir


def load_inputs(path: Path) -> Inputs:
    """Read the plan, trajectory and flight folders that ``path`` names or stands beside."""
    plan_dir, traj_dir, flight_dir = find_folders(path)
    plan = read_plan(plan_dir)
    inp = Inputs(plan, found=[f"plan {plan_dir}"])
    if not (plan_dir / "coverage.csv").exists():
        raise InputError(f"{plan_dir}: coverage.csv is missing (needed for the coverage figure)")
    inp.coverage = plan.coverage
    ch = plan_dir / "changes.csv"
    if not ch.exists():
        raise InputError(f"{plan_dir}: changes.csv is missing (needed for the owner snapshots)")
    inp.changes = read_changes(ch, plan.names, len(plan.landmarks))
    if (plan_dir / "exchanges.csv").exists():
        read_exchanges(plan_dir / "exchanges.csv", plan.names)
    if traj_dir is not None:
        inp.traj = read_trajectories(traj_dir)
        check_same_run(plan, inp.traj)
        inp.found.append(f"trajectories {traj_dir}")
    if flight_dir is not None:
        inp.flight, inp.flight_doc = read_flight(flight_dir, inp.traj.names if inp.traj else None)
        inp.reconfigurations = segments.read_reconfigurations(inp.flight_doc,
                                                              flight_dir / "flight.yaml")
        inp.found.append(f"flight {flight_dir}")
    return inp


def check_same_run(plan: PlanData, traj: Trajectories) -> None:
    """Refuse a trajectory folder that was not smoothed from this plan: its agents must be the
    plan's, each starting and ending where its plan path does (to 1 mm; smooth keeps both
    poses exactly). The references ``covplan watch`` heard agents fly (smooth.yaml's source:
    watch) trail the plan live and may have been heard from late or until an agent died:
    only their agents are checked."""
    extra = [n for n in traj.names if n not in plan.names]
    if extra:
        raise InputError(f"{traj.folder}: agent '{extra[0]}' is not in the plan {plan.folder}; "
                         "expected the trajectories smoothed from that plan")
    if traj.doc.get("source") == "watch":
        return
    for n in traj.names:
        if n in plan.paths:
            for k, what in ((0, "starts"), (-1, "ends")):
                d = float(np.linalg.norm(traj.agents[n]["pos"][k] - plan.paths[n][1][k]))
                if d > 1e-3:
                    raise InputError(f"{traj.folder}: agent '{n}' {what} {d:.3f} m from where "
                                     f"it {what} in the plan {plan.folder}; expected the "
                                     "trajectories smoothed from that plan (a folder of "
                                     "another run?)")


FLOWN_SPEED_NOTE = ("The bound holds for the references. The flown speed (dotted) may cross it:\n"
                    "a vehicle lagging behind its reference speeds up to catch up, and\n"
                    "position noise adds to a speed taken from positions 0.25 s apart.")

FLIGHT_COLUMNS = ["agent", "t", "x_ref", "y_ref", "z_ref", "yaw_ref", "pitch_ref", "x", "y", "z",
                  "yaw", "pitch"]
_REF_COLUMNS = 6  # t .. pitch_ref: always known; the measured pose may be empty


def read_flight(folder: Path, traj_names: list[str] | None
                ) -> tuple[dict[str, dict[str, np.ndarray]], dict]:
    """A flight folder: flight.yaml (vehicles with unique names) and flight.csv (exact header;
    t and the references finite, the measured pose finite or empty where unknown; times
    non-decreasing per vehicle; vehicles of flight.yaml, and of the trajectories when given).
    Per vehicle: t (T,), ref (T, 3), yaw_ref (T,), pos (T, 3), yaw (T,)."""
    fy = folder / "flight.yaml"
    doc = yaml_mapping(fy, "flight.yaml", ("vehicles",))
    if not isinstance(doc["vehicles"], list):
        raise InputError(f"{fy}: vehicles: expected a list of vehicles")
    names = [files.string(files.get(v, "name", fy, f"vehicles[{i}]"), fy, f"vehicles[{i}].name")
             for i, v in enumerate(doc["vehicles"])]
    files.unique_names(names, fy, "vehicles")
    if traj_names is not None:  # a spare that joined in flight has no trajectory of its own
        recs = doc.get("reconfigurations")
        joined = {n for r in recs if isinstance(r, dict) for n in (r.get("joined") or [])
                  if isinstance(n, str)} if isinstance(recs, list) else set()
        extra = [n for n in names if n not in traj_names and n not in joined]
        if extra:
            raise InputError(f"{fy}: vehicle '{extra[0]}' has no trajectory; expected the "
                             "vehicles of the trajectory folder it flew")
    tab = read_table(folder / "flight.csv", FLIGHT_COLUMNS, "flight.csv")
    per: dict[str, list[list[float]]] = {}
    for ln, row in tab.rows:
        tab.name(ln, 0, row[0], names)
        vals = [tab.number(ln, c, row[c]) for c in range(1, 1 + _REF_COLUMNS)]
        vals += [tab.number(ln, c, row[c], empty_ok=True)
                 for c in range(1 + _REF_COLUMNS, len(FLIGHT_COLUMNS))]
        if any(np.isinf(vals)):
            raise tab.fail(ln, "expected finite numbers")
        if row[0] in per and vals[0] < per[row[0]][-1][0]:
            raise tab.fail(ln, f"vehicle '{row[0]}': expected times in non-decreasing order")
        per.setdefault(row[0], []).append(vals)
    col = {h: k - 1 for k, h in enumerate(FLIGHT_COLUMNS)}
    flight = {}
    for name, rr in per.items():
        a = np.array(rr)
        flight[name] = {
            "t": a[:, col["t"]], "ref": a[:, [col["x_ref"], col["y_ref"], col["z_ref"]]],
            "yaw_ref": a[:, col["yaw_ref"]], "pitch_ref": a[:, col["pitch_ref"]],
            "pos": a[:, [col["x"], col["y"], col["z"]]],
            "yaw": a[:, col["yaw"]], "pitch": a[:, col["pitch"]]}  # the gimbal pitch flown
    return flight, doc


# ----------------------------------------------------------------------------- helpers


def subset(m: int, cap: int) -> np.ndarray:
    """Indices of at most ``cap`` of ``m`` items, evenly spread (every k-th): what a picture
    draws of a large landmark set. All of them when m <= cap."""
    if m <= cap:
        return np.arange(m)
    return np.unique(np.linspace(0, m - 1, cap).astype(np.int64))


def _drawn(m: int, cap: int) -> str:
    """'' or a note saying how many landmarks a picture draws."""
    return "" if m <= cap else f" ({cap:,} of {m:,} landmarks drawn)"


def colors(n: int) -> list:
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def owners_at(inp: Inputs, t: float) -> np.ndarray:
    """The owner (agent index) of every landmark at time t: the final assignment with the
    changes after t undone."""
    owner = inp.plan.owner.copy()
    index = {n: k for k, n in enumerate(inp.plan.names)}
    for tc, k, before, _after in reversed(inp.changes):
        if tc <= t:
            break
        owner[k] = index[before]
    return owner


def pose_at(inp: Inputs, name: str, t: float) -> tuple[np.ndarray, np.ndarray] | None:
    if name not in inp.plan.paths:
        return None
    tt, P, U = inp.plan.paths[name]
    if t < tt[0] - 1e-9:
        return None
    k = int(np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(tt) - 1))
    return P[k], U[k]


def footprints(inp: Inputs, mission: Mission | None) -> dict[str, FootprintParams]:
    base = inp.plan.doc.get("parameters", {}).get("footprint", {})
    fp = FootprintParams(float(base.get("D", 2.5)), float(base.get("alpha", 0.515)),
                         float(base.get("beta", 0.485)), float(base.get("gamma", 1.0)))
    if base.get("model") == "camera":  # as the plan recorded it (covplan.plan.planner)
        c = base["camera"]
        fp = FootprintParams(fp.D, fp.alpha, fp.beta, fp.gamma, "camera", *map(float, c))
    out = {n: fp for n in inp.plan.names}
    if mission is not None:
        specs = list(mission.agents) + [e.join for e in mission.events if e.join is not None]
        for a in specs:
            if a.name in out:
                out[a.name] = agent_footprint(a)
    return out


def pitch_limits(inp: Inputs, mission: Mission | None) -> dict[str, tuple[float, float]]:
    """Per agent the camera's pitch limits, rad (-pi/2, pi/2 when free): the mission's
    camera if given, else what plan.yaml recorded."""
    out = {}
    for a in inp.plan.doc["agents"]:
        lim = a.get("camera_pitch_deg")
        out[str(a["name"])] = ((np.radians(lim[0]), np.radians(lim[1])) if lim
                               else (-np.pi / 2, np.pi / 2))
    if mission is not None:
        specs = list(mission.agents) + [e.join for e in mission.events if e.join is not None]
        for s in specs:
            if s.name in out:
                out[s.name] = s.camera.pitch_rad()
    return out


def set_equal_3d(ax, pts: np.ndarray) -> None:  # type: ignore[no-untyped-def]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    ctr, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-3)
    ax.set_xlim(ctr[0] - half, ctr[0] + half)
    ax.set_ylim(ctr[1] - half, ctr[1] + half)
    ax.set_zlim(ctr[2] - half, ctr[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")


def save(fig, folder: Path, name: str, fmt: str) -> Path:  # type: ignore[no-untyped-def]
    path = folder / f"{name}.{fmt}"
    meta = {"Software": None} if fmt == "png" else {"Date": None, "Creator": None}
    fig.savefig(path, dpi=DPI, metadata=meta)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- figures


def fig_footprint(inp: Inputs, mission: Mission | None):  # type: ignore[no-untyped-def]
    """Fig. 1: sensor at the origin looking along +x; landmark at (x, y, 0) with its normal
    facing the sensor (view direction +x)."""
    fps = footprints(inp, mission)
    distinct: dict[FootprintParams, list[str]] = {}
    for name, fp in fps.items():
        distinct.setdefault(fp, []).append(name)
    n = len(distinct)
    fig, axes = plt.subplots(1, n, figsize=(5.5 * n, 4.5), squeeze=False)
    for ax, (fp, names) in zip(axes[0], distinct.items(), strict=True):
        x = np.linspace(-0.5 * fp.D, 2.5 * fp.D, 241)
        y = np.linspace(-1.5 * fp.D, 1.5 * fp.D, 241)
        X, Y = np.meshgrid(x, y)
        pts = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
        V = np.tile([1.0, 0, 0], (len(pts), 1))
        F = footprint(np.zeros(3), np.array([1.0, 0, 0]), pts, V, fp).reshape(X.shape)
        cs = ax.contourf(X, Y, F, levels=20, cmap="viridis")
        ax.contour(X, Y, F, levels=10, colors="k", linewidths=0.4)
        fig.colorbar(cs, ax=ax, label=FOOTPRINT_LABEL[fp.model])
        ax.plot([0], [0], "r^", ms=9, label="sensor")
        ax.annotate("", xy=(0.6 * fp.D, 0), xytext=(0, 0), arrowprops={"arrowstyle": "->",
                                                                         "color": "r"})
        ax.plot([fp.D], [0], "w*", ms=12, label="best landmark spot (D)")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"D = {fp.D:g} m, α = {fp.alpha:g}, β = {fp.beta:g}, γ = {fp.gamma:g}\n"
                     f"({', '.join(names[:4])}{'…' if len(names) > 4 else ''})", fontsize=9)
        ax.legend(loc="lower right", fontsize=7)
    fig.suptitle("Footprint (Fig. 1): landmark normal facing the sensor")
    fig.tight_layout()
    return fig


def snapshot_times(inp: Inputs) -> list[float]:
    t_end = float(inp.coverage["t"][-1])
    moves = np.array([c[0] for c in inp.changes])
    if len(moves) >= 4:
        qs = [moves[0], *np.quantile(moves, [1 / 3, 2 / 3]), moves[-1]]
    else:
        qs = list(np.linspace(0, t_end, 6)[1:-1])
    times = sorted({round(float(t), 2) for t in (0.0, *qs, t_end)})
    while len(times) < 6:  # split the largest gap until there are six distinct instants
        k = int(np.argmax(np.diff(times)))
        times.insert(k + 1, round((times[k] + times[k + 1]) / 2, 2))
    return times[:6] if len(times) == 6 else [times[0], *times[1:-1][:4], times[-1]]


def fig_snapshots(inp: Inputs):  # type: ignore[no-untyped-def]
    names = inp.plan.names
    col = colors(len(names))
    LP = inp.plan.landmarks.positions
    idx = subset(len(LP), DRAW_POINTS)
    rgba = np.array(col)
    times = snapshot_times(inp)
    fig = plt.figure(figsize=(15, 9.5))
    allp = [LP[idx]] + [p[1] for p in inp.plan.paths.values()]
    allpts = np.vstack(allp)
    D = float(inp.plan.doc.get("parameters", {}).get("footprint", {}).get("D", 1.0))
    for k, t in enumerate(times):
        ax = fig.add_subplot(2, 3, k + 1, projection="3d")
        owner = owners_at(inp, t)
        ax.scatter(*LP[idx].T, c=rgba[owner[idx]], s=3, depthshade=False)
        for i, name in enumerate(names):
            pose = pose_at(inp, name, t)
            if pose is None:
                continue
            p, u = pose
            ax.quiver(*p, *(u * 0.4 * D), color=col[i], linewidth=2, arrow_length_ratio=0.3)
            ax.scatter(*p, color=col[i], s=25, label=name if k == 0 else None)
        set_equal_3d(ax, allpts)
        ax.set_title(f"t = {t:.1f} s", fontsize=10)
        ax.view_init(elev=25, azim=-60)
    fig.legend(loc="upper right", fontsize=8)
    fig.suptitle("Landmarks by owner and agents' poses (Fig. 2)" + _drawn(len(LP), DRAW_POINTS))
    fig.tight_layout()
    return fig


def fig_coverage(inp: Inputs):  # type: ignore[no-untyped-def]
    names = inp.plan.names
    col = colors(len(names))
    cov = inp.coverage
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 7.5), sharex=True,
                                 gridspec_kw={"height_ratios": [2, 1]})
    for i, name in enumerate(names):
        a1.plot(cov["t"], cov[name], color=col[i], lw=1.2, label=name)
    a1.plot(cov["t"], cov["total"], color="k", lw=2, label="total")
    moved_t = sorted({c[0] for c in inp.changes})
    for t in moved_t:
        a1.axvline(t, color="0.8", lw=0.6, zorder=0)
        a2.axvline(t, color="0.8", lw=0.6, zorder=0)
    a1.set_ylabel("coverage")
    a1.set_title("Coverage per agent and total (Fig. 3); grey: exchanges that moved landmarks")
    a1.legend(fontsize=8, ncol=min(6, len(names) + 1))
    t_end = float(cov["t"][-1])
    grid = np.array(sorted({0.0, t_end, *moved_t}))
    counts = _counts_at(inp, grid)
    for i, name in enumerate(names):
        a2.step(grid, counts[:, i], where="post", color=col[i], label=name)
    a2.set_ylabel("landmarks held")
    a2.set_xlabel("t (s)")
    fig.tight_layout()
    return fig


def _counts_at(inp: Inputs, grid: np.ndarray) -> np.ndarray:
    """(len(grid), N) landmarks held per agent at each time of ``grid`` (sorted): the final
    counts with the changes after each time undone, in one backward walk."""
    names = inp.plan.names
    index = {n: k for k, n in enumerate(names)}
    counts = np.bincount(inp.plan.owner, minlength=len(names)).astype(np.int64)
    out = np.empty((len(grid), len(names)), dtype=np.int64)
    ch = inp.changes
    c = len(ch) - 1
    for g in range(len(grid) - 1, -1, -1):
        while c >= 0 and ch[c][0] > grid[g]:
            counts[index[ch[c][3]]] -= 1
            counts[index[ch[c][2]]] += 1
            c -= 1
        out[g] = counts
    return out


def fig_trajectories(inp: Inputs):  # type: ignore[no-untyped-def]
    names = inp.plan.names
    col = colors(len(names))
    LP = inp.plan.landmarks.positions
    fig = plt.figure(figsize=(15, 7.5))
    # drawn in the order given (planned last, on top): mplot3d's own depth sort would bury
    # the planned lines under the smoothed ones that follow them closely
    ax = fig.add_subplot(1, 2, 1, projection="3d", computed_zorder=False)
    LPd = LP[subset(len(LP), DRAW_POINTS)]
    ax.scatter(*LPd.T, c="0.6", s=2, depthshade=False, zorder=1)
    pts = [LPd]
    for i, name in enumerate(names):
        if inp.traj is not None and name in inp.traj.agents:
            R = inp.traj.agents[name]["pos"]
            ax.plot(*R.T, color=col[i], lw=3.0, alpha=0.45, zorder=2, label=f"{name} smoothed")
        if inp.flight is not None and name in inp.flight:
            F = inp.flight[name]["pos"]
            ax.plot(*F[::5].T, color=col[i], lw=0, marker=".", ms=3, zorder=3,
                    label=f"{name} flown")
        if name in inp.plan.paths:
            P = inp.plan.paths[name][1]
            ax.plot(*P.T, color="k", lw=2.2, ls="-", zorder=4)  # a dark edge under the dashes
            ax.plot(*P.T, color=col[i], lw=1.4, ls=(0, (4, 2)), zorder=5,
                    label=f"{name} planned")
            pts.append(P)
    set_equal_3d(ax, np.vstack(pts))
    ax.set_title("Paths (Fig. 7): planned (dashed, on top), smoothed (wide, pale), flown (dots)"
                 + _drawn(len(LP), DRAW_POINTS), fontsize=10)
    ax.legend(fontsize=9, ncol=min(3, 1 + (inp.traj is not None) + bool(inp.flight)),
              loc="upper center", bbox_to_anchor=(0.5, -0.02), frameon=False)
    a2 = fig.add_subplot(1, 2, 2)
    if inp.traj is not None:
        bound = float(inp.traj.doc["parameters"]["speed"])
        for i, name in enumerate(names):
            a = inp.traj.agents.get(name)
            if a is None:
                continue
            a2.plot(a["t"], np.linalg.norm(a["vel"], axis=1), color=col[i], label=name)
            if inp.flight is not None and name in inp.flight:
                f = inp.flight[name]
                # positions arrive at the autopilot's rate, rows at the stream rate: take
                # differences over 0.25 s, not between neighbouring rows
                tg = np.arange(f["t"][0], f["t"][-1], 0.25)
                if len(tg) > 1:
                    pg = np.column_stack([np.interp(tg, f["t"], f["pos"][:, c]) for c in range(3)])
                    v = np.linalg.norm(np.diff(pg, axis=0), axis=1) / 0.25
                    a2.plot(tg[1:] - 0.125, v, color=col[i], lw=0.8, alpha=0.6, ls=":")
        a2.axhline(bound, color="r", ls="--",
                   label=f"speed bound {bound:g} m/s (smooth keeps the references under it)")
        a2.set_title("Speed of the references (solid) and flown (dotted) against the bound")
        if inp.flight:
            a2.text(0.01, 0.01, FLOWN_SPEED_NOTE, transform=a2.transAxes, fontsize=8,
                    va="bottom", ha="left", wrap=True, color="0.25")
    else:
        for i, name in enumerate(names):
            t, P, _ = inp.plan.paths[name]
            v = np.linalg.norm(np.diff(P, axis=0), axis=1) / np.maximum(np.diff(t), 1e-9)
            a2.plot(t[1:], v, color=col[i], label=name)
        bound = float(inp.plan.doc["parameters"]["planner"]["max_speed"])
        a2.axhline(bound, color="r", ls="--",
                   label=f"planner max_speed {bound:g} m/s (a step's speed stays under it)")
        a2.set_title("Planner speed (no trajectory folder)")
    a2.set_xlabel("t (s)")
    a2.set_ylabel("speed (m/s)")
    a2.legend(fontsize=9)
    fig.tight_layout()
    return fig


def coverage_along(inp: Inputs, mission: Mission | None
                   ) -> tuple[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Coverage (sum of (15) over each agent's final landmarks) along the flown, else the
    smoothed, else the planned path: (which, {agent: (t, cov)})."""
    fps = footprints(inp, mission)
    lims = pitch_limits(inp, mission)
    lm = inp.plan.landmarks
    out = {}
    which = "flown" if inp.flight else ("smoothed" if inp.traj else "planned")
    for i, name in enumerate(inp.plan.names):
        sel = inp.plan.owner == i
        if not sel.any():
            continue
        t, P, U = flown_or_planned(inp, name)
        U = camera_directions(U, *lims[name])
        step = max(1, -(-len(t) // FLIGHT_SAMPLES))
        t = t[::step]
        P = np.ascontiguousarray(P[::step], dtype=np.float64)
        U = np.ascontiguousarray(U[::step], dtype=np.float64)
        f = fps[name]
        fp = f.as_array()
        LP, LV = (np.ascontiguousarray(lm.positions[sel]),
                  np.ascontiguousarray(lm.view_directions[sel]))
        # the compiled sum of (15) (the planner's), not numpy temporaries of (M, 3) per pose
        c = np.array([kernels.agent_sum(P[k], U[k], fp, LP, LV)[0] for k in range(len(t))])
        out[name] = (t, c)
    return which, out


def flown_or_planned(inp: Inputs, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t (T,), positions (T, 3), view directions (T, 3) of an agent along its flown path
    (flown yaw; the gimbal pitch flown when the log has it, else the reference pitch), else
    the smoothed references, else the planned path."""
    if inp.flight and name in inp.flight:
        f = inp.flight[name]
        t, P = f["t"], f["pos"]
        if "pitch" in f and np.isfinite(f["pitch"]).all():
            pitch = f["pitch"]
        elif inp.traj is not None and name in inp.traj.agents:
            a = inp.traj.agents[name]
            pitch = np.interp(t, a["t"], a["pitch"])
        else:
            pitch = np.zeros(len(t))
        return t, P, directions_from_yaw_pitch(f["yaw"], pitch)
    if inp.traj is not None and name in inp.traj.agents:
        a = inp.traj.agents[name]
        return a["t"], a["pos"], directions_from_yaw_pitch(a["yaw"], a["pitch"])
    return inp.plan.paths[name]


def fig_flight_coverage(inp: Inputs, mission: Mission | None):  # type: ignore[no-untyped-def]
    which, series = coverage_along(inp, mission)
    names = inp.plan.names
    col = colors(len(names))
    fig, ax = plt.subplots(figsize=(10, 5))
    grid = np.unique(np.concatenate([t for t, _ in series.values()]))
    total = np.zeros(len(grid))
    for i, name in enumerate(names):
        if name not in series:
            continue
        t, c = series[name]
        ax.plot(t, c, color=col[i], label=name)
        total += np.interp(grid, t, c)
    ax.plot(grid, total, color="k", lw=2, label="total")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("coverage of the final landmark sets")
    ax.set_title(f"Coverage attained along the {which} paths (Fig. 8)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_reconfigurations(inp: Inputs, mission: Mission | None):  # type: ignore[no-untyped-def]
    """Fig. 3 of a flight whose team changed: the coverage of the team present along the
    flown poses (segments.team_coverage), each leave/join marked at its detection (dashed)
    and its switch (solid) with the record's Cov before and after; landmarks each vehicle
    is best at below."""
    assert inp.flight is not None
    recs = inp.reconfigurations
    base = inp.plan.doc.get("parameters", {})
    fp = footprints(inp, mission)
    fb = base.get("footprint", {})
    default = FootprintParams(float(fb.get("D", 2.5)), float(fb.get("alpha", 0.515)),
                              float(fb.get("beta", 0.485)), float(fb.get("gamma", 1.0)))
    if mission is not None:
        f = mission.footprint
        default = FootprintParams(f.D, f.alpha, f.beta, f.gamma)
    fps = {n: fp.get(n, default) for n in inp.flight}
    rho = float(base.get("collision", {}).get("rho", 0.0))
    initial = [n for n in (inp.traj.names if inp.traj else inp.plan.names) if n in inp.flight]
    lm = inp.plan.landmarks
    t, names, share, count = segments.team_coverage(inp.flight, initial, recs, lm.positions,
                                                    lm.view_directions, fps, rho)
    col = colors(len(names))
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 7.5), sharex=True,
                                 gridspec_kw={"height_ratios": [2, 1]})
    for i, n in enumerate(names):
        a1.plot(t, share[:, i], color=col[i], lw=1.2, label=n)
        a2.plot(t, np.where(np.isnan(share[:, i]), np.nan, count[:, i]), color=col[i], lw=1.2)
    total = np.where(np.isnan(share).all(axis=1), np.nan, np.nansum(share, axis=1))
    a1.plot(t, total, color="k", lw=2, label="total")
    seg_starts = [float(t[0])] + [r.t_switch for r in recs] + [float(t[-1])]
    for k in range(len(seg_starts) - 1):
        if k % 2:
            for ax in (a1, a2):
                ax.axvspan(seg_starts[k], seg_starts[k + 1], color="0.93", zorder=0)
    for r in recs:
        what = ", ".join([f"-{n}" for n in r.left] + [f"+{n}" for n in r.joined])
        for ax in (a1, a2):
            ax.axvline(r.t, color="tab:red", lw=0.9, ls="--")
            ax.axvline(r.t_switch, color="tab:red", lw=1.2)
        a1.annotate(f"{what} ({r.reason})" if r.reason else what, (r.t, 1.0),
                    xycoords=("data", "axes fraction"), xytext=(3, -12),
                    textcoords="offset points", fontsize=8, color="tab:red")
        if r.cov_before is not None:
            a1.plot([r.t], [r.cov_before], "v", color="tab:red")
        if r.cov_after is not None:
            a1.axhline(r.cov_after, color="tab:red", lw=0.6, ls=":")
    a1.set_ylabel("coverage (best member per landmark)")
    a1.set_title("Team coverage along the flight (Fig. 3); red: leave/join detected (dashed),"
                 " switched (solid), recorded Cov before (v) and after (dotted)", fontsize=10)
    a1.legend(fontsize=8, ncol=min(6, len(names) + 1))
    a2.set_ylabel("landmarks best seen")
    a2.set_xlabel("t (s, mission clock)")
    fig.tight_layout()
    return fig


def reconfiguration_rows(inp: Inputs) -> str:
    """report.html's table of the reconfigurations ('' when there are none)."""
    if not inp.reconfigurations:
        return ""
    rows = "".join(
        f"<tr><td>{r.t:.2f}</td><td>{r.t_switch:.2f}</td><td>{', '.join(r.left) or '-'}</td>"
        f"<td>{', '.join(r.joined) or '-'}</td><td>{r.reason}</td>"
        f"<td>{'' if r.wall_s is None else f'{r.wall_s:.3f}'}</td>"
        f"<td>{'' if r.cov_before is None else f'{r.cov_before:.1f}'} &rarr; "
        f"{'' if r.cov_after is None else f'{r.cov_after:.1f}'}</td>"
        f"<td>{'' if r.passed is None else ('passed' if r.passed else 'NOT passed')}</td>"
        f"<td>{', '.join(r.team)}</td></tr>" for r in inp.reconfigurations)
    return ("<h2>Reconfigurations in flight</h2><table><tr><th>detected t (s)</th>"
            "<th>switch t (s)</th><th>left</th><th>joined</th><th>why</th>"
            "<th>re-planning (s)</th><th>Cov before &rarr; after</th><th>certificate</th>"
            f"<th>team after</th></tr>{rows}</table>")


# ----------------------------------------------------------------------------- audit


def structure_surface(inp: Inputs, mission: Mission | None) -> Surface:
    """The mission's structure mesh if it has one, else a surface through the landmarks."""
    from covplan.extract.extract import local_structure
    from covplan.io import _o3d

    if mission is not None and mission.structure is not None and mission.structure.path.exists():
        raw = local_structure(mission.structure.path, mission.structure.options)[0]
        if raw.kind == "mesh" and raw.triangles is not None:
            return Surface(raw.points, raw.triangles, "mesh")
    lm = inp.plan.landmarks
    if len(lm) > SURFACE_POINTS:
        # ball pivoting over a million points takes minutes and gigabytes: an evenly
        # spread subset gives the surface that occludes (at a coarser spacing, which
        # the audit's tolerance follows)
        k = subset(len(lm), SURFACE_POINTS)
        lm = Landmarks(lm.positions[k], lm.normals[k])
        v, f = _o3d.reconstruct_surface(lm.positions, lm.normals, landmark_spacing(lm))
        return Surface(v, f, f"reconstructed from {len(k)} of {len(inp.plan.landmarks)} "
                             "landmarks", landmark_spacing(lm))
    spacing = landmark_spacing(lm)
    v, f = _o3d.reconstruct_surface(lm.positions, lm.normals, spacing)
    return Surface(v, f, "reconstructed", spacing)


def audit(inp: Inputs, mission: Mission | None, surface: Surface | None) -> tuple[dict, np.ndarray]:
    """The audit document and the (M,) mask of landmarks that no agent sees."""
    lm: Landmarks = inp.plan.landmarks
    names = inp.plan.names
    agents_doc = {a["name"]: a for a in inp.plan.doc["agents"]}
    fps = footprints(inp, mission)
    lims = pitch_limits(inp, mission)
    cams = {}
    if mission is not None:
        specs = list(mission.agents) + [e.join for e in mission.events if e.join is not None]
        cams = {s.name: s.camera for s in specs}
    spacing = surface.spacing if surface is not None and surface.spacing else \
        landmark_spacing(lm)
    tol = max(0.05, 2.0 * spacing)
    seen_flown = np.zeros(len(lm), dtype=bool) if inp.flight else None
    seen_any = np.zeros(len(lm), dtype=bool)
    seen_owner = np.zeros(len(lm), dtype=bool)
    why_total = dict.fromkeys(REASONS, 0)
    per_agent = []
    for i, name in enumerate(names):
        a = agents_doc[name]
        if not a.get("present", True):
            continue
        p = np.array(a["position"])
        u = camera_directions(np.array(a["direction"])[None], *lims[name])[0]
        D = fps[name].D
        mc = cams.get(name, mission.camera if mission is not None else None)
        cam = audit_camera(mc, D)
        seen, why = seen_mask(p, u, lm.positions, lm.normals, cam, surface, tol)
        seen_any |= seen
        own = inp.plan.owner == i
        seen_owner |= seen & own
        reasons = unseen_reasons(seen, why, own)
        for k, c in reasons.items():
            why_total[k] += c
        flown = {}
        if seen_flown is not None and inp.flight is not None and name in inp.flight:
            _, fP, fU = flown_or_planned(inp, name)
            fu = camera_directions(fU[-1:], *lims[name])[0]
            fs, _ = seen_mask(fP[-1], fu, lm.positions, lm.normals, cam, surface, tol)
            seen_flown |= fs & own
            flown = {"seen_by_owner_flown": sig((fs & own).sum() / max(own.sum(), 1), 4)}
        dist = np.linalg.norm(lm.positions[own] - p, axis=1)
        ang = angles_to_inward(u, lm.normals[own])
        med = float(np.median(dist)) if own.any() else None
        outside = med is not None and not cam.range_min <= med <= cam.range_max
        per_agent.append({
            "name": name, "landmarks": int(own.sum()),
            "standoff": {"D": D, "median": sig(med, 4) if med is not None else None,
                         "min": sig(dist.min(), 4) if own.any() else None,
                         "max": sig(dist.max(), 4) if own.any() else None,
                         "outside_band": bool(outside)},
            "view_angle_deg": {"median": sig(np.median(ang), 4) if own.any() else None,
                               "p90": sig(np.percentile(ang, 90), 4) if own.any() else None},
            "seen_by_owner": sig((seen & own).sum() / max(own.sum(), 1), 4),
            "unseen_why": reasons,
            **flown,
            "footprint": fps[name].model,
            "camera": {"fov_deg": cam.fov_deg, "range": [sig(cam.range_min, 6),
                                                         sig(cam.range_max, 6)],
                       "max_incidence_deg": cam.max_incidence_deg,
                       "pitch_deg": [sig(np.degrees(lims[name][0]), 6),
                                     sig(np.degrees(lims[name][1]), 6)],
                       "direction": [sig(x, 6) for x in u]},
        })
    rho = float(inp.plan.doc.get("parameters", {}).get("collision", {}).get("rho", 0.0))
    safety: dict = {"rho": rho}
    tracks = {"planned": {n: (np.round(p[0], 4), p[1]) for n, p in inp.plan.paths.items()}}
    if inp.traj is not None:
        tracks["smoothed"] = {n: (a["t"], a["pos"]) for n, a in inp.traj.agents.items()}
    if inp.flight:
        tracks["flown"] = {n: (f["t"], f["pos"]) for n, f in inp.flight.items()}
    safety.update(safety_verdict(tracks, lm.positions, rho))
    vor = inp.plan.doc.get("voronoi", {})
    doc = {
        "covplan": __version__,
        "inputs": inp.found,
        "surface": None if surface is None else surface.source,
        "voronoi": {"max_vis_gap": vor.get("max_vis_gap"), "max_gradient": vor.get("max_gradient"),
                    "passed": vor.get("passed")},
        "agents": per_agent,
        "coverage": {"landmarks": len(lm),
                     "seen_by_owner": sig(seen_owner.mean(), 4),
                     **({"seen_by_owner_flown": sig(seen_flown.mean(), 4)}
                        if seen_flown is not None else {}),
                     "seen_by_any": sig(seen_any.mean(), 4),
                     "unseen": int((~seen_any).sum()),
                     "unseen_by_owner_why": why_total,
                     "standoff_outside_band": [a["name"] for a in per_agent
                                               if a["standoff"]["outside_band"]]},
        "safety": safety,
    }
    return doc, ~seen_any


def safety_verdict(tracks: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]],
                   LP: np.ndarray, rho: float) -> dict:
    """audit.yaml's safety section (less rho): per kind of track (planned, smoothed, flown)
    the closest approach between agents and to the structure (its landmarks), and the
    verdict: passed unless some agent comes closer than rho to another agent or to the
    structure in any of them (to SEPARATION_TOL, 1 % of rho: what the planner's collision
    term holds); ``failures`` says which, one line each."""
    need = required_separation(rho)
    out: dict = {}
    failures = []
    for kind, tr in tracks.items():
        ca = closest_approach(tr, LP)
        ca = {k: (sig(v, 5) if isinstance(v, float) else v) for k, v in ca.items()}
        out[kind] = ca
        if rho <= 0:
            continue
        if ca["between_agents"] is not None and ca["between_agents"] < need:
            a, b = ca["pair"]
            failures.append(f"{kind}: agents {a} and {b} come {ca['between_agents']:g} m "
                            f"apart at t={ca['t']:g} s (rho {rho:g} m)")
        if ca["to_structure"] < need:
            failures.append(f"{kind}: agent {ca['structure_agent']} comes "
                            f"{ca['to_structure']:g} m from the structure at "
                            f"t={ca['structure_t']:g} s (rho {rho:g} m)")
    out["tolerance"] = SEPARATION_TOL
    out["passed"] = not failures
    out["failures"] = failures
    return out


# ----------------------------------------------------------------------------- html


def scene_extent(inp: Inputs) -> float:
    """The largest side (m) of the box around the landmarks and the planned paths."""
    pts = [inp.plan.landmarks.positions] + [p[1] for p in inp.plan.paths.values()]
    allp = np.vstack(pts)
    return max(float((allp.max(axis=0) - allp.min(axis=0)).max()), 1e-3)


CONE_SHARE = 0.06  # a final-pose cone is this share of the scene's extent long


def view_3d(inp: Inputs) -> tuple[object, np.ndarray]:
    """report.html's 3-D view (a plotly figure) and the (M,) mask of the landmarks it draws:
    landmarks by owner, planned (and flown) paths, final poses as cones sized from the
    scene's extent (CONE_SHARE of it), axes in metres."""
    import plotly.graph_objects as go

    names = inp.plan.names
    col = colors(len(names))
    lm = inp.plan.landmarks
    drawn = np.zeros(len(lm), dtype=bool)
    drawn[subset(len(lm), HTML_POINTS)] = True
    cone = CONE_SHARE * scene_extent(inp)
    fig = go.Figure()
    for i, name in enumerate(names):
        own = inp.plan.owner == i
        sel = own & drawn
        c = "rgb({},{},{})".format(*(int(255 * x) for x in col[i][:3]))
        if sel.any():
            pts = np.round(lm.positions[sel], 4)  # 0.1 mm: shorter numbers in the page
            fig.add_trace(go.Scatter3d(x=pts[:, 0], y=pts[:, 1], z=pts[:, 2], mode="markers",
                                       marker={"size": 2, "color": c},
                                       name=f"{name} landmarks ({int(own.sum())})"))
        if name in inp.plan.paths:
            P = inp.plan.paths[name][1][:: max(1, len(inp.plan.paths[name][1]) // 400)]
            fig.add_trace(go.Scatter3d(x=P[:, 0], y=P[:, 1], z=P[:, 2], mode="lines",
                                       line={"color": c, "width": 3}, name=f"{name} path"))
        if inp.flight and name in inp.flight:
            F = inp.flight[name]["pos"]
            F = F[np.isfinite(F).all(axis=1)]
            F = F[:: max(1, len(F) // 400)]
            if len(F):
                fig.add_trace(go.Scatter3d(x=F[:, 0], y=F[:, 1], z=F[:, 2], mode="lines",
                                           line={"color": c, "width": 2, "dash": "dot"},
                                           name=f"{name} flown"))
        a = next(x for x in inp.plan.doc["agents"] if x["name"] == name)
        p = np.asarray(a["position"], dtype=float)
        u = np.asarray(a["direction"], dtype=float)
        u = cone * u / max(float(np.linalg.norm(u)), 1e-12)
        # sizemode raw: the cone is as long as its vector, whatever the scale of the scene
        fig.add_trace(go.Cone(x=[p[0]], y=[p[1]], z=[p[2]], u=[u[0]], v=[u[1]], w=[u[2]],
                              sizemode="raw", sizeref=1.0, anchor="tail",
                              colorscale=[[0, c], [1, c]], showscale=False,
                              name=f"{name} final pose", showlegend=True))
    axis = {"title": {"text": ""}}
    fig.update_layout(
        scene={"aspectmode": "data",
               "xaxis": {**axis, "title": {"text": "x (m)"}},
               "yaxis": {**axis, "title": {"text": "y (m)"}},
               "zaxis": {**axis, "title": {"text": "z (m)"}}},
        height=700, margin={"l": 0, "r": 0, "t": 30, "b": 0},
        title=f"Landmarks by owner, paths and final poses (cones {cone:.3g} m long)")
    return fig, drawn


def html_page(inp: Inputs, audit_doc: dict, images: dict[str, Path],
              verdicts: list[vd.Verdict] | None = None) -> str:
    import plotly.io as pio

    from covplan.report import page

    lm = inp.plan.landmarks
    fig, drawn = view_3d(inp)
    plot = pio.to_html(fig, full_html=False, include_plotlyjs=True,
                       div_id="covplan-3d", config={"displaylogo": False})
    verdicts = verdicts if verdicts is not None else verdict_list(inp, audit_doc, None)
    drawn_note = (f"<p>The 3-D view draws {int(drawn.sum()):,} of {len(lm):,} landmarks (evenly "
                  "spread); the figures draw at most "
                  f"{DRAW_POINTS:,}; the audit above uses every landmark.</p>"
                  if len(lm) > HTML_POINTS else "")
    body = (page.agent_table(audit_doc, REASONS) + drawn_note + reconfiguration_rows(inp)
            + '<section id="view3d"><h2>The scene in 3-D: landmarks by owner, paths and final '
              "poses</h2><p>Drag to turn, scroll to zoom; axes in metres.</p>"
            + plot + "</section>" + page.figure_sections(images))
    name = inp.plan.doc.get("mission", {}).get("name", "")
    return page.page(f"covplan report: {name}", inp.found, verdicts, body)


def verdict_list(inp: Inputs, audit_doc: dict, mission: Mission | None,
                 opt: vd.VerdictOptions | None = None) -> list[vd.Verdict]:
    """The four verdicts of the report (covplan.report.verdicts) on its inputs and audit."""
    opt = opt or vd.VerdictOptions()
    fps = footprints(inp, mission)
    D = {n: f.D for n, f in fps.items()}
    return [vd.certificate_verdict(inp.plan.doc, certificate_failures(inp.plan.doc),
                                   inp.reconfigurations),
            vd.safety_verdict(audit_doc["safety"], opt),
            vd.tracking_verdict(vd.tracking_errors(inp.flight), D, opt),
            vd.seen_verdict(audit_doc["coverage"], REASONS, opt)]


def make_report(path: Path, mission: Mission | None, out: Path, fmt: str = "png",
                html: bool = True, progress=None) -> tuple[dict, list[Path]]:  # type: ignore[no-untyped-def]
    """Draw every figure the inputs allow and the audit into ``out`` (which must exist)."""
    if fmt not in ("png", "svg"):
        raise InputError(f"--format: expected png or svg, got {fmt!r}")
    plt.rcParams["svg.hashsalt"] = "covplan"
    inp = load_inputs(path)
    if mission is not None:
        # a mission that generates its starts (agents: {count, layout}) names them too
        known = list(mission.agent_names()) + [e.join.name for e in mission.events if e.join]
        extra = [n for n in inp.plan.names if n not in known]
        if extra:
            raise InputError(f"{mission.source}: has no agent '{extra[0]}' of the plan "
                             f"{inp.plan.folder}; expected the mission the plan was made from")
    written = []
    images = {}
    makers = {"footprint": lambda: fig_footprint(inp, mission),
              "snapshots": lambda: fig_snapshots(inp),
              "coverage": lambda: fig_coverage(inp),
              "trajectories": lambda: fig_trajectories(inp),
              "flight_coverage": lambda: fig_flight_coverage(inp, mission),
              "reconfigurations": lambda: fig_reconfigurations(inp, mission)}
    drawn = FIGURES + (("reconfigurations",) if inp.reconfigurations and inp.flight else ())
    for name in drawn:
        if progress:
            progress(f"drawing {name}")
        p = save(makers[name](), out, name, fmt)
        written.append(p)
        images[name] = p
    if progress:
        progress("audit: ray casting lines of sight")
    surface = structure_surface(inp, mission)
    doc, unseen = audit(inp, mission, surface)
    verdicts = verdict_list(inp, doc, mission)
    doc = {"verdicts": [v.as_doc() for v in verdicts], **doc}
    if inp.flight:
        doc["tracking"] = {n: {k: None if v is None else sig(v, 4) for k, v in e.items()}
                           for n, e in vd.tracking_errors(inp.flight).items()}
    # the verdicts in block style (a line per detail), the numbers in flow style as before
    head = yaml.safe_dump({"verdicts": doc["verdicts"]}, sort_keys=False,
                          default_flow_style=False, width=100, allow_unicode=True)
    rest = yaml.safe_dump({k: v for k, v in doc.items() if k != "verdicts"}, sort_keys=False,
                          default_flow_style=None, width=100, allow_unicode=True)
    (out / "audit.yaml").write_text(head + rest, encoding="utf-8")
    written.append(out / "audit.yaml")
    from covplan.io.landmarks import write_landmarks

    lm = inp.plan.landmarks
    write_landmarks(out / "unseen.ply", Landmarks(lm.positions[unseen], lm.normals[unseen]),
                    comments=["landmarks no agent sees (covplan report)"])
    written.append(out / "unseen.ply")
    if html:
        if progress:
            progress("report.html")
        (out / "report.html").write_text(html_page(inp, doc, images, verdicts),
                                         encoding="utf-8")
        written.append(out / "report.html")
    return doc, written

