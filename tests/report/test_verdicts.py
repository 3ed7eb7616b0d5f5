"""The verdict panel's rules and its one number format, on hand-made audit documents."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from covplan.report.audit import REASONS
from covplan.report.verdicts import (
    VerdictOptions,
    certificate_verdict,
    num,
    pct,
    safety_verdict,
    seen_verdict,
    tracking_errors,
    tracking_verdict,
)

OPT = VerdictOptions()


def test_numbers_have_one_format():
    assert [num(x) for x in (3.0268, 0.004412, 5.0, 5, 1616.55, 0.0, 2.5)] == [
        "3.03", "0.00441", "5", "5", "1617", "0", "2.5"]
    assert pct(1.0) == "100.0 %" and pct(0.07347) == "7.3 %" and pct(0.9999) == "99.9 %"
    assert num(None) == "-" and pct(None) == "-"


@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_num_is_plain_and_close(x):
    s = num(x)
    assert "e" not in s and "[" not in s
    assert abs(float(s) - x) <= 0.005 * abs(x) + 1e-12 + (0.5 if abs(x) >= 100 else 0)


def _safety(d_pair, d_struct, rho=0.5, passed=True, failures=()):
    k = {"between_agents": d_pair, "pair": ["a", "b"], "t": 1.0, "to_structure": d_struct,
         "structure_agent": "a", "structure_t": 2.0}
    return {"rho": rho, "planned": k, "smoothed": dict(k), "tolerance": 0.01,
            "passed": passed, "failures": list(failures)}


def test_safety_levels_against_rho():
    assert safety_verdict(_safety(3.0, 1.6), OPT).level == "green"
    v = safety_verdict(_safety(0.52, 1.6), OPT)  # passes, under rho + 10 %
    assert v.level == "amber" and "0.52 m" in v.summary
    v = safety_verdict(_safety(0.3, 1.6, passed=False, failures=["planned: a and b"]), OPT)
    assert v.level == "red" and "planned: a and b" in v.details
    assert "rho 0.5 m" in v.thresholds and "0.55 m" in v.thresholds
    assert safety_verdict(_safety(3.0, 1.6, rho=0.0), OPT).level == "amber"


def test_certificate_says_why_it_failed():
    doc = {"converged": False, "reason": "time limit", "voronoi": {
        "max_vis_gap": 0.5, "min_gain": 0.01, "max_gradient": 0.2, "gradient_tol": 0.01,
        "passed": False}}
    v = certificate_verdict(doc, ["max vis gap 0.5 over min_gain 0.01"])
    assert v.level == "red" and v.summary == "failed: max vis gap 0.5 over min_gain 0.01"
    assert "False" not in v.summary + "".join(v.details)
    ok = certificate_verdict({**doc, "converged": True}, [])
    assert ok.level == "green" and ok.summary.startswith("passed")


def test_tracking_per_vehicle_against_D():
    t = np.linspace(0, 10, 101)
    ref = np.column_stack([t, np.zeros_like(t), np.ones_like(t)])
    near = ref + [0.1, 0, 0]
    far = ref + [0.0, 0.0, 0.5]
    far[-1] = ref[-1] + [0, 0, 0.05]
    flight = {"a": {"t": t, "ref": ref, "pos": near}, "b": {"t": t, "ref": ref, "pos": far}}
    flight["a"]["pos"][3] = np.nan  # an unknown position does not count
    e = tracking_errors(flight)
    assert abs(e["a"]["max"] - 0.1) < 1e-9 and abs(e["b"]["final"] - 0.05) < 1e-9
    assert tracking_verdict({"a": e["a"]}, {"a": 2.5}, OPT).level == "green"  # 4 % of D
    v = tracking_verdict(e, {"a": 2.5, "b": 2.5}, OPT)  # b: 20 % of D
    assert v.level == "amber" and "(b, 20 % of D)" in v.summary
    assert tracking_verdict(e, {"a": 1.0, "b": 1.0}, OPT).level == "red"
    assert tracking_verdict({}, {}, OPT).level == "grey"


def test_seen_levels_and_reasons():
    why = dict.fromkeys(REASONS, 0) | {"too_far": 30, "occluded": 10}
    cov = {"landmarks": 400, "seen_by_owner": 0.9, "seen_by_any": 0.95, "unseen": 20,
           "unseen_by_owner_why": why, "standoff_outside_band": ["uav2"]}
    v = seen_verdict(cov, REASONS, OPT)
    assert v.level == "amber" and v.summary.startswith("90.0 % of 400") and "too far" in v.summary
    assert any("too far 30, occluded 10" in d for d in v.details)
    assert any(d.endswith(": uav2") for d in v.details)
    assert seen_verdict({**cov, "seen_by_owner": 0.11}, REASONS, OPT).level == "red"
    assert seen_verdict({**cov, "seen_by_owner": 1.0, "unseen_by_owner_why":
                         dict.fromkeys(REASONS, 0)}, REASONS, OPT).level == "green"
