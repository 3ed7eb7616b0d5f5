"""Fleet sizing and best-of-K planning: many independent plans, run as tasks on Dask.

A sweep plans every combination of fleet size x stand-off D x seed to convergence and audits
each result as ``covplan report`` does (the share of landmarks seen from their owner's and
from any agent's final pose, through the camera model and the structure's ray casts). Each
fleet is the mission's layout (``agents: {count, layout, ...}``) with the count of the run,
or a ``ring`` when the mission lists its agents; its stand-off is the run's D, its seed the
run's seed (starts and planner alike). The recommendation is the smallest fleet whose best
run reaches the target share, with its D.

Best-of-K (``covplan plan --starts K``) plans the mission from K starts: run 0 the given
starts, run k a seeded perturbation of them (:func:`covplan.plan.layouts.perturb_agents`),
and keeps the run with the highest total Cov.

The runs go through :mod:`covplan.sweep._dask`; results are ordered by run index, never by
completion, so every output is the same on any cluster. No file, CLI or plot imports.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from covplan.errors import InputError
from covplan.io.landmarks import Landmarks
from covplan.io.surface import Surface
from covplan.mission import AgentLayout, Mission
from covplan.plan.layouts import generate_agents, perturb_agents
from covplan.plan.planner import PlanResult, plan
from covplan.report.audit import Camera, camera_directions, seen_mask
from covplan.sweep import _dask

Done = Callable[[int, int], None]  # (finished runs, all runs)


@dataclass(frozen=True)
class SweepOptions:
    """What a sweep varies.

    agents: fleet sizes (each >= 1), ascending.
    seeds: seeds per combination: 0 .. seeds-1 (starts and planner).
    D: m, stand-offs (footprint D and layout stand-off); None = the mission's footprint.D
        (and its layout's standoff if it gives one).
    target_seen: share of landmarks (0..1] seen by any agent that a fleet must reach.
    duration: s, simulated time limit per run (None = planner.duration).
    """

    agents: tuple[int, ...]
    seeds: int = 4
    D: tuple[float, ...] | None = None
    target_seen: float = 0.9
    duration: float | None = None


@dataclass(frozen=True)
class Cluster:
    """Where the runs go: scheduler, the address of an existing dask scheduler (None = an
    embedded LocalCluster); workers, processes of that LocalCluster (None = one per core),
    or how many workers to wait for on an existing scheduler; tls, this client's identity
    for a ``tls://`` scheduler; insecure, whether a plain ``tcp://`` scheduler off this
    machine is accepted (see :func:`covplan.sweep._dask.check_scheduler`)."""

    scheduler: str | None = None
    workers: int | None = None
    tls: _dask.Tls | None = None
    insecure: bool = False


@dataclass(frozen=True)
class Run:
    """One task. kind: "sweep" (a fleet of ``agents`` at stand-off D, seed) or "start"
    (start perturbation ``seed`` of the mission's own team)."""

    index: int
    kind: str
    agents: int
    D: float
    seed: int


@dataclass(frozen=True)
class Shared:
    """What every task reads, scattered once: the mission, the landmarks, the structure for
    the audit's ray casts (None: no occlusion test) and the plan's options."""

    mission: Mission
    landmarks: Landmarks
    surface: Surface | None
    duration: float | None
    record_every: int = 1
    plan_seed: int | None = None
    keep_standoff: bool = False  # a sweep without --D: the layout's own standoff, if it has one


@dataclass(frozen=True)
class RunResult:
    """A finished run: its audit numbers and its plan (kept for the best ones only)."""

    run: Run
    seen_by_owner: float
    seen_by_any: float
    unseen: int
    total_cov: float
    converged: bool
    t_end: float
    steps: int
    wall: float  # s, on the worker
    cpu: float  # s of CPU the worker process spent on the run (wall - cpu: waiting for a core)
    worker: str
    mission: Mission  # the team the run planned (generated or perturbed starts)
    plan: PlanResult | None  # the best run of each fleet size only (fetched at the end)


@dataclass
class SweepResult:
    """Every finished run by index (a partial sweep lacks some), and how it ended."""

    options: SweepOptions
    runs: list[Run]
    results: dict[int, RunResult] = field(default_factory=dict)
    interrupted: bool = False
    where: str = ""

    @property
    def complete(self) -> bool:
        return len(self.results) == len(self.runs)

    def ordered(self) -> list[RunResult]:
        return [self.results[r.index] for r in self.runs if r.index in self.results]

    def best_per_combination(self) -> list[RunResult]:
        """The best run (most seen by any agent, then highest Cov, then lowest seed) of every
        (agents, D) combination with a finished run, by agents then D."""
        best: dict[tuple[int, float], RunResult] = {}
        for r in self.ordered():
            k = (r.run.agents, r.run.D)
            if k not in best or _rank(r) > _rank(best[k]):
                best[k] = r
        return [best[k] for k in sorted(best)]

    def best_per_fleet(self) -> dict[int, RunResult]:
        out: dict[int, RunResult] = {}
        for r in self.best_per_combination():
            if r.run.agents not in out or _rank(r) > _rank(out[r.run.agents]):
                out[r.run.agents] = r
        return out

    def recommendation(self) -> RunResult | None:
        """The best run of the smallest fleet whose best run reaches the target, or None."""
        for _, r in sorted(self.best_per_fleet().items()):
            if r.seen_by_any >= self.options.target_seen:
                return r
        return None


def _rank(r: RunResult) -> tuple[float, float, int]:
    """Higher is better: a sweep run by seen share then Cov, a start by Cov; then lower seed."""
    if r.run.kind == "start":
        return (r.total_cov, 0.0, -r.run.seed)
    return (r.seen_by_any, r.total_cov, -r.run.seed)


# ----------------------------------------------------------------------------- the runs


def fleet_mission(mission: Mission, landmarks: Landmarks, agents: int, D: float, seed: int,
                  keep_standoff: bool) -> Mission:
    """The mission with a generated team of ``agents`` at stand-off D (the layout's own
    stand-off, if it gives one, when ``keep_standoff``) and footprint D, seeded."""
    base = mission.layout or AgentLayout(agents)
    standoff = base.standoff if keep_standoff else None
    layout = dataclasses.replace(base, count=agents, standoff=standoff)
    m = dataclasses.replace(mission, footprint=dataclasses.replace(mission.footprint, D=D),
                            layout=layout)
    return dataclasses.replace(m, agents=generate_agents(m, layout, landmarks, seed))


def sweep_runs(mission: Mission, options: SweepOptions) -> list[Run]:
    """Every combination, in the order of sweep.csv: agents, then D, then seed."""
    if mission.events:
        raise InputError(f"{mission.source}: events: a sweep sizes a fixed team; expected a "
                         "mission without events")
    if not options.agents or min(options.agents) < 1:
        raise InputError(f"--agents: expected fleet sizes >= 1, got {list(options.agents)}")
    if options.seeds < 1:
        raise InputError(f"--seeds: expected at least 1, got {options.seeds}")
    if not 0 < options.target_seen <= 1:
        raise InputError(f"--target-seen: expected a share in (0, 1], got {options.target_seen:g}")
    Ds = options.D if options.D is not None else (mission.footprint.D,)
    if any(d <= 0 for d in Ds):
        raise InputError(f"--D: expected stand-offs > 0 m, got {list(Ds)}")
    runs = []
    for n in options.agents:
        for d in Ds:
            for s in range(options.seeds):
                runs.append(Run(len(runs), "sweep", n, float(d), s))
    return runs


def run_mission(run: Run, sh: Shared) -> Mission:
    """The team that ``run`` plans."""
    if run.kind == "start":
        return perturb_agents(sh.mission, sh.landmarks, _plan_seed(sh), run.seed)
    return fleet_mission(sh.mission, sh.landmarks, run.agents, run.D, run.seed, sh.keep_standoff)


def _plan_seed(sh: Shared) -> int:
    return sh.mission.planner.seed if sh.plan_seed is None else sh.plan_seed


def _plan_run(run: Run, sh: Shared) -> tuple[Mission, PlanResult]:
    m = run_mission(run, sh)
    seed = _plan_seed(sh) if run.kind == "start" else run.seed
    return m, plan(m, sh.landmarks, seed=seed, duration=sh.duration, record_every=sh.record_every)


def run_task(run: Run, sh: Shared, key: str) -> RunResult:
    """One task on a worker: plan ``run`` to convergence, then audit it (sweep runs). The
    result carries no plan: the worker keeps the plan while it is the best of its fleet
    size among this worker's runs of sweep ``key`` (see :func:`fetch_plan`)."""
    t0, c0 = time.perf_counter(), time.process_time()
    m, res = _plan_run(run, sh)
    if run.kind == "sweep":
        by_owner, by_any = seen_shares(res, m, sh.landmarks, sh.surface)
        unseen = int((~by_any).sum())
        so, sa = float(by_owner.mean()), float(by_any.mean())
    else:
        so = sa = float("nan")
        unseen = -1
    out = RunResult(run, so, sa, unseen, float(res.total), bool(res.converged), float(res.t_end),
                    int(res.steps), time.perf_counter() - t0, time.process_time() - c0,
                    _dask.worker_name(), m, None)
    _dask.keep_best(key, run.agents, run.index, _score(out), res)
    return out


def replan(run: Run, sh: Shared, key: str) -> PlanResult:
    """The plan of ``run`` again, for one its worker no longer holds (the worker died, or
    kept a later run that was cancelled before the client saw it): the same plan, as the
    runs are deterministic."""
    return _plan_run(run, sh)[1]


def audit_tolerance(lm: Landmarks, surface: Surface | None) -> float:
    """The occlusion tolerance of the audit: max(5 cm, twice the landmark spacing, or the
    reconstructed surface's spacing), m."""
    if surface is not None and surface.spacing:
        return max(0.05, 2.0 * surface.spacing)
    d, _ = cKDTree(lm.positions).query(lm.positions, k=2)
    return max(0.05, 2.0 * float(np.median(d[:, 1])))


def seen_shares(res: PlanResult, m: Mission, lm: Landmarks, surface: Surface | None
                ) -> tuple[np.ndarray, np.ndarray]:
    """(M,) bool twice: landmarks seen from their owner's final pose, and from any agent's,
    with the audit's camera model: each agent's camera (field of view; range default
    [0.5 D, 1.5 D]; its view direction within the camera's pitch limits)."""
    tol = audit_tolerance(lm, surface)
    specs = {a.name: a for a in m.agents}
    by_owner = np.zeros(len(lm), dtype=bool)
    by_any = np.zeros(len(lm), dtype=bool)
    for i, name in enumerate(res.names):
        if not res.present[i]:
            continue
        a = specs.get(name)
        D = a.footprint.D if a is not None else m.footprint.D
        mc = a.camera if a is not None else m.camera
        rng = mc.range if mc.range is not None else (0.5 * D, 1.5 * D)
        cam = Camera(mc.fov_deg, *rng)
        u = camera_directions(res.directions[i][None], *mc.pitch_rad())[0]
        seen, _ = seen_mask(res.positions[i], u, lm.positions, lm.normals, cam, surface, tol)
        by_any |= seen
        by_owner |= seen & (res.owner == i)
    return by_owner, by_any


def audit_surface(mission: Mission, lm: Landmarks) -> Surface:
    """The structure for the audit's ray casts, as ``covplan report`` takes it: the mission's
    mesh (in the local frame), else a surface ball-pivoted through the landmarks."""
    from covplan.extract.extract import local_structure
    from covplan.io import _o3d

    if mission.structure is not None and mission.structure.path.exists():
        raw = local_structure(mission.structure.path, mission.structure.options)[0]
        if raw.kind == "mesh" and raw.triangles is not None:
            return Surface(raw.points, raw.triangles, "mesh")
    d, _ = cKDTree(lm.positions).query(lm.positions, k=2)
    spacing = float(np.median(d[:, 1]))
    v, f = _o3d.reconstruct_surface(lm.positions, lm.normals, spacing)
    return Surface(v, f, "reconstructed", spacing)


def _warm() -> None:
    """Once per worker: the planner's compiled kernels loaded (numba's cache), the audit's
    modules imported."""
    from covplan.plan.planner import warm_up

    warm_up()


def execute(runs: list[Run], shared: Shared, cluster: Cluster, options: SweepOptions,
            done: Done | None = None, started: Callable[[str], None] | None = None
            ) -> SweepResult:
    """Run every task on the cluster, the largest fleets first (the longest runs: no worker
    waits alone on one at the end); then fetch the best plan of each fleet size from its
    worker. Ctrl-C (KeyboardInterrupt) cancels the pending runs and returns what finished,
    marked ``interrupted``, with the best plans of the finished runs."""
    out = SweepResult(options, runs)
    with _dask.client(cluster.scheduler, cluster.workers, warm=_warm,
                      tls=cluster.tls, insecure=cluster.insecure) as c, \
            _dask.session(c, shared, f"covplan-{uuid.uuid4().hex}") as s:
        out.where = _dask.describe(c)
        if started is not None:
            started(out.where)
        if done is not None:
            done(0, len(runs))
        stream = s.map(run_task, runs, [r.agents for r in runs])
        try:
            with contextlib.closing(stream):  # leaving early cancels the pending runs
                for k, r in stream:
                    out.results[k] = r
                    if done is not None:
                        done(len(out.results), len(runs))
        except KeyboardInterrupt:
            out.interrupted = True
        best = list(out.best_per_fleet().values())
        plans = s.take([(r.run.agents, r.run.index, r.worker) for r in best])
        lost = [k for k, p in enumerate(plans) if p is None]
        for k, p in zip(lost, s.on(replan, [(best[k].run, best[k].worker) for k in lost]),
                        strict=True):
            plans[k] = p
        for r, p in zip(best, plans, strict=True):
            out.results[r.run.index] = dataclasses.replace(r, plan=p)
    return out


def _score(r: RunResult) -> tuple[tuple[float, float, int], int]:
    """The order of :meth:`SweepResult.best_per_fleet` (ties: the lower run)."""
    return (_rank(r), -r.run.index)


def sweep(mission: Mission, landmarks: Landmarks, options: SweepOptions,
          cluster: Cluster = Cluster(), done: Done | None = None,
          started: Callable[[str], None] | None = None) -> SweepResult:
    """Plan and audit every combination of ``options`` for ``mission`` on ``cluster``."""
    runs = sweep_runs(mission, options)
    # every fleet is generated here first: a layout that does not fit fails before any task
    keep = options.D is None
    for r in runs:
        fleet_mission(mission, landmarks, r.agents, r.D, r.seed, keep)
    shared = Shared(mission, landmarks, audit_surface(mission, landmarks), options.duration,
                    keep_standoff=keep)
    return execute(runs, shared, cluster, options, done, started)


@dataclass(frozen=True)
class StartsResult:
    """Best of K starts: every run (index = run), the kept one, and where they ran."""

    runs: list[RunResult]
    kept: int
    where: str

    @property
    def best(self) -> RunResult:
        return self.runs[self.kept]


def best_of_starts(mission: Mission, landmarks: Landmarks, starts: int, *, seed: int | None = None,
                   duration: float | None = None, record_every: int = 1,
                   cluster: Cluster = Cluster(), done: Done | None = None) -> StartsResult:
    """Plan ``mission`` from ``starts`` starts (run 0: as given) and keep the highest total
    Cov (ties: the lowest run). Ctrl-C stops it with no result (KeyboardInterrupt)."""
    if starts < 1:
        raise InputError(f"--starts: expected at least 1, got {starts}")
    runs = [Run(k, "start", len(mission.agents) or (mission.layout.count if mission.layout else 0),
                mission.footprint.D, k) for k in range(starts)]
    shared = Shared(mission, landmarks, None, duration, record_every, seed)
    res = execute(runs, shared, cluster, SweepOptions(agents=(runs[0].agents,)), done)
    if res.interrupted:
        raise KeyboardInterrupt
    ordered = res.ordered()
    kept = max(range(len(ordered)), key=lambda k: _rank(ordered[k]))
    return StartsResult(ordered, kept, res.where)
