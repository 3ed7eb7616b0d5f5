"""covplan.plan.local: four AgentModels, each integrating only itself on the team as it
hears it, exchanging by the planner's rule, reach `covplan plan`'s Cov (no transport)."""

from __future__ import annotations

import numpy as np

from covplan.plan.local import AgentModel


def test_four_local_models_reach_the_plans_cov(paper):
    m, lm, _path, ref = paper
    team = [AgentModel(m, lm, a.name) for a in m.agents]
    owner = team[0].initial_owner.copy()
    assert all(np.array_equal(a.initial_owner, owner) for a in team)  # computed alike
    assert sorted(np.concatenate([a.mine for a in team]).tolist()) == list(range(len(lm)))
    certified = False
    for step in range(int(m.planner.duration / m.planner.dt)):
        for a in team:
            for b in team:
                a.set_pose(b.me, b.P[b.me], b.U[b.me])
            _done, due = a.advance(1)
            if due:
                j, _ = a.partner()
                if j is None:
                    continue
                take = team[j].accept(a.mine, a.vis(a.me, a.mine))
                owner[a.mine[take]] = j
                moved = int(take.sum())
                for k in (a.me, j):
                    team[k].set_mine(np.flatnonzero(owner == k))
                a.exchanged(j, moved)
        if step % 50 == 0 and all(a.still() and a.quiet() for a in team) and \
                all(c[0] and c[1] for c in (a.certificate() for a in team)):
            certified = True
            break
    assert certified
    total = sum(a.cov() for a in team)
    assert abs(total - ref.total) <= 0.01 * abs(ref.total), (total, ref.total)
