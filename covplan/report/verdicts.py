"""The report's verdicts: what a person must know before anything flies, judged.

Four verdicts lead report.html, the terminal output of ``covplan report`` and audit.yaml
(``verdicts``), each ``green``, ``amber`` or ``red`` (``grey``: nothing to judge, e.g. no
flight yet) with its thresholds stated:

- certificate: the plan converged to a Voronoi tessellation (Definition 4) and says so
  (plan.yaml's ``converged`` and ``voronoi.passed``), else why not; a reconfiguration in
  flight whose certificate did not pass makes it amber;
- safety: per kind of track (planned, smoothed, flown) the closest pair of agents and the
  closest approach to the structure, against rho;
- tracking: per vehicle of a flight, the distance between the flown position and its
  reference (max, mean, final), against the vehicle's D;
- seen: the share of landmarks their owner sees (from the planned final pose, and from the
  flown one), and why the rest are unseen (the audit's first failing test).

One number format everywhere (``pct``, ``num``, ``metres``): shares as ``97.5 %``, lengths
with three significant figures and their unit, names joined by commas. Pure Python on the
audit's document; no drawing here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LEVELS = ("green", "amber", "red", "grey")


@dataclass(frozen=True)
class VerdictOptions:
    """Thresholds of the verdict panel.

    seen_green, seen_amber: shares (0..1) of landmarks seen by their owner at or above which
    seen is green, amber (below: red). safety_margin: fraction of rho (0.1 = 10 %): a
    closest approach that passes (>= rho less smooth's 1 % tolerance) but is under
    (1 + safety_margin) rho is amber. tracking_green, tracking_amber: the largest tracking
    error of a vehicle as a fraction of its D (0.1 = 10 % of D, in m) at or under which
    tracking is green, amber (above: red)."""

    seen_green: float = 0.95
    seen_amber: float = 0.80
    safety_margin: float = 0.10
    tracking_green: float = 0.10
    tracking_amber: float = 0.25


@dataclass(frozen=True)
class Verdict:
    """One line of the panel: key (certificate, safety, tracking, seen), title (in words),
    level (one of LEVELS), summary (one line), details (lines), thresholds (one line)."""

    key: str
    title: str
    level: str
    summary: str
    details: tuple[str, ...]
    thresholds: str

    def as_doc(self) -> dict:
        return {"what": self.key, "verdict": self.level, "summary": self.summary,
                "details": list(self.details), "thresholds": self.thresholds}


# ----------------------------------------------------------------------------- numbers


def num(x: float | None, digits: int = 3) -> str:
    """``x`` to ``digits`` significant figures in plain notation, trailing zeros dropped
    (3.0268 -> '3.03', 0.004412 -> '0.00441', 5.0 -> '5'); a number with more integer
    digits keeps them all (1616.55 -> '1617'); None -> '-'."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    x = float(x)
    if math.isinf(x):
        return "∞" if x > 0 else "-∞"
    if x == 0:
        return "0"
    mag = math.floor(math.log10(abs(x)))
    if mag >= digits - 1:  # as many figures as the integer part has
        return f"{round(x):d}"
    decimals = digits - 1 - mag
    s = f"{x:.{decimals}f}"
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def metres(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{num(x, digits)} m"


def seconds(x: float | None) -> str:
    return "-" if x is None else f"{num(x)} s"


def degrees(x: float | None) -> str:
    return "-" if x is None else f"{num(x)}°"


def pct(x: float | None) -> str:
    """A share (0..1) as a percentage with one decimal: 0.07347 -> '7.3 %'; 1.0 -> '100.0 %'.
    Never rounds up to 100.0 % what is not all."""
    if x is None:
        return "-"
    v = 100.0 * float(x)
    s = f"{v:.1f}"
    if s == "100.0" and x < 1.0:
        s = "99.9"
    return f"{s} %"


def names(xs) -> str:  # type: ignore[no-untyped-def]
    """A list of names as 'a, b' ('-' when empty), never a Python list."""
    xs = [str(x) for x in (xs or [])]
    return ", ".join(xs) if xs else "-"


def reason_words(key: str) -> str:
    return key.replace("_", " ")


# ----------------------------------------------------------------------------- verdicts


def certificate_verdict(plan_doc: dict, failures: list[str],
                        reconfigurations: list | None = None) -> Verdict:
    """From plan.yaml and ``covplan.plan.folder.certificate_failures`` of it."""
    vor = plan_doc.get("voronoi") if isinstance(plan_doc.get("voronoi"), dict) else {}
    details = [f"max visibility gap {num(vor.get('max_vis_gap'))} (allowed: min_gain "
               f"{num(vor.get('min_gain'))})",
               f"largest gradient of a free agent {num(vor.get('max_gradient'))} (allowed: "
               f"gradient_tol {num(vor.get('gradient_tol'))})"]
    if "sight_violations" in vor:
        details.append(f"landmarks out of their owner's sight: {vor['sight_violations']}")
    reason = str(plan_doc.get("reason") or "").strip()
    if reason:
        details.append(f"the planner: {reason}")
    thresholds = ("green: the plan converged and its Voronoi certificate passed (every "
                  "landmark held by an agent that sees it best, every free agent still); "
                  "amber: a re-planning in flight was not certified; red: not certified")
    if failures:
        return Verdict("certificate", "Certificate", "red",
                       "failed: " + "; ".join(failures), tuple(details), thresholds)
    bad = [r for r in (reconfigurations or []) if getattr(r, "passed", None) is False]
    if bad:
        when = ", ".join(f"t = {seconds(r.t)}" for r in bad)
        return Verdict("certificate", "Certificate", "amber",
                       f"passed for the plan; re-planning in flight not certified at {when}",
                       tuple(details), thresholds)
    return Verdict("certificate", "Certificate", "green",
                   "passed: the plan is a Voronoi tessellation (Definition 4)",
                   tuple(details), thresholds)


def safety_verdict(safety: dict, opt: VerdictOptions) -> Verdict:
    """From audit.yaml's ``safety`` section."""
    rho = float(safety.get("rho", 0.0))
    tol = float(safety.get("tolerance", 0.01))
    need = rho * (1.0 - tol)
    margin = rho * (1.0 + opt.safety_margin)
    details = []
    closest = math.inf
    for kind in ("planned", "smoothed", "flown"):
        k = safety.get(kind)
        if not isinstance(k, dict):
            continue
        parts = []
        if k.get("between_agents") is not None:
            a, b = k["pair"]
            parts.append(f"closest pair {a}–{b} {metres(k['between_agents'])} at "
                         f"t = {seconds(k['t'])}")
            closest = min(closest, float(k["between_agents"]))
        else:
            parts.append("no pair of agents in the air together")
        if k.get("to_structure") is not None and math.isfinite(float(k["to_structure"])):
            parts.append(f"closest to the structure {metres(k['to_structure'])} "
                         f"({k['structure_agent']}, t = {seconds(k['structure_t'])})")
            closest = min(closest, float(k["to_structure"]))
        details.append(f"{kind}: " + "; ".join(parts))
    details += [str(f) for f in safety.get("failures", [])]
    thresholds = (f"rho {metres(rho)}; green: every distance >= {metres(margin)} (rho + "
                  f"{num(100 * opt.safety_margin)} %); amber: >= {metres(need)} (rho less "
                  f"the {num(100 * tol)} % tolerance); red: closer")
    if rho <= 0:
        return Verdict("safety", "Safety", "amber",
                       f"not checked: rho is 0 (closest {metres(closest)})", tuple(details),
                       "rho 0: the mission keeps no distance between agents or from the "
                       "structure; amber")
    if not safety.get("passed", True) or closest < need:
        return Verdict("safety", "Safety", "red",
                       f"failed: {metres(closest)} against rho {metres(rho)}", tuple(details),
                       thresholds)
    if closest < margin:
        return Verdict("safety", "Safety", "amber",
                       f"passed narrowly: closest {metres(closest)}, rho {metres(rho)}",
                       tuple(details), thresholds)
    return Verdict("safety", "Safety", "green",
                   f"passed: closest {metres(closest)}, rho {metres(rho)}", tuple(details),
                   thresholds)


def tracking_errors(flight: dict[str, dict[str, np.ndarray]] | None
                    ) -> dict[str, dict[str, float | None]]:
    """Per vehicle of a flight: the distance (m) between the flown position and its reference
    on the rows where the position is known: max, mean, final (the last such row)."""
    out: dict[str, dict[str, float | None]] = {}
    for name, f in (flight or {}).items():
        ok = np.isfinite(f["pos"]).all(axis=1) & np.isfinite(f["ref"]).all(axis=1)
        if not ok.any():
            out[name] = {"max": None, "mean": None, "final": None}
            continue
        e = np.linalg.norm(f["pos"][ok] - f["ref"][ok], axis=1)
        out[name] = {"max": float(e.max()), "mean": float(e.mean()), "final": float(e[-1])}
    return out


def tracking_verdict(errors: dict[str, dict[str, float | None]], D: dict[str, float],
                     opt: VerdictOptions) -> Verdict:
    """``errors`` of ``tracking_errors``; D per vehicle (m; a spare without one: the
    largest)."""
    g, a = opt.tracking_green, opt.tracking_amber
    thresholds = (f"the distance between the flown position and its reference; green: max "
                  f"<= {num(100 * g)} % of D, amber: <= {num(100 * a)} % of D, red: more")
    if not errors:
        return Verdict("tracking", "Tracking", "grey", "not flown: no flight folder",
                       (), thresholds)
    dmax = max(D.values()) if D else 1.0
    worst, details, level = 0, [], "green"
    rank = {"green": 0, "amber": 1, "red": 2, "grey": 0}
    for name, e in errors.items():
        d = D.get(name, dmax)
        if e["max"] is None:
            details.append(f"{name}: no measured position")
            continue
        lv = "green" if e["max"] <= g * d else ("amber" if e["max"] <= a * d else "red")
        if rank[lv] > rank[level]:
            level = lv
        worst = max(worst, e["max"] / d)
        details.append(f"{name}: max {metres(e['max'])}, mean {metres(e['mean'])}, final "
                       f"{metres(e['final'])} (D {metres(d)})")
    worst_name = max((n for n in errors if errors[n]["max"] is not None),
                     key=lambda n: errors[n]["max"] / D.get(n, dmax), default=None)
    if worst_name is None:
        return Verdict("tracking", "Tracking", "grey", "no measured positions in the flight",
                       tuple(details), thresholds)
    e = errors[worst_name]
    summary = (f"largest error {metres(e['max'])} ({worst_name}, "
               f"{num(100 * worst)} % of D)")
    return Verdict("tracking", "Tracking", level, summary, tuple(details), thresholds)


def seen_verdict(coverage: dict, reasons: tuple[str, ...], opt: VerdictOptions) -> Verdict:
    """From audit.yaml's ``coverage`` section."""
    share = float(coverage["seen_by_owner"])
    flown = coverage.get("seen_by_owner_flown")
    low = min(share, float(flown)) if flown is not None else share
    n = int(coverage["landmarks"])
    why = coverage.get("unseen_by_owner_why", {})
    unseen_owner = sum(int(why.get(k, 0)) for k in reasons)
    details = [f"seen by their owner from the planned final poses: {pct(share)} of {n} "
               "landmarks"]
    if flown is not None:
        details.append(f"seen by their owner from the flown final poses: {pct(flown)}")
    details.append(f"seen by any agent: {pct(coverage['seen_by_any'])}; no agent sees "
                   f"{coverage['unseen']} (unseen.ply)")
    if unseen_owner:
        parts = [f"{reason_words(k)} {why[k]}" for k in reasons if why.get(k)]
        details.append(f"why their owner does not see {unseen_owner} (first failing test): "
                       + ", ".join(parts))
    if coverage.get("standoff_outside_band"):
        details.append("median stand-off outside the camera's distance band: "
                       + names(coverage["standoff_outside_band"]))
    level = ("green" if low >= opt.seen_green else
             "amber" if low >= opt.seen_amber else "red")
    thresholds = (f"share of landmarks their owner sees; green: >= {pct(opt.seen_green)}, "
                  f"amber: >= {pct(opt.seen_amber)}, red: less")
    summary = f"{pct(share)} of {n} landmarks seen by their owner"
    if flown is not None:
        summary += f" ({pct(flown)} from the flown poses)"
    if unseen_owner:
        top = max(reasons, key=lambda k: int(why.get(k, 0)))
        summary += f"; mostly {reason_words(top)}"
    return Verdict("seen", "Seen", level, summary, tuple(details), thresholds)


HOW_TO_READ = (
    "Coverage (Cov) is the sum over the landmarks of the footprint value f of (15): f is at "
    "most 0 and is 0 only for a landmark seen from exactly D along its normal, looking back at "
    "it, so coverage is negative and rises towards 0 as the team's views improve (with "
    "footprint.model: camera f is positive, at most D²). Compare coverage within one "
    "mission, not across missions. D (m) is the footprint's best stand-off distance: the "
    "camera's distance band is [0.5 D, 1.5 D] unless the mission sets camera.range. rho (m) "
    "is the safety distance agents keep from each other (and from the structure when "
    "collision.structure is on). A landmark is seen when it is in the camera's field of "
    "view, within the band, faces the camera and nothing of the structure is in between; the "
    "audit names the first test an unseen one fails.")
