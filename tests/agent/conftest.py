"""paper_sim's landmarks and `covplan plan`'s result on them, once for the agent tests."""

from __future__ import annotations

import pytest
from agent_helpers import PAPER

from covplan.extract.extract import extract
from covplan.io.landmarks import write_landmarks
from covplan.mission import load_mission
from covplan.plan.planner import plan


@pytest.fixture(scope="session")
def paper(tmp_path_factory):
    """(mission, landmarks, landmark PLY path, plan result) of paper_sim."""
    m = load_mission(PAPER)
    lm = extract(m.structure.path, m.structure.options).landmarks
    path = tmp_path_factory.mktemp("paper_agents") / "landmarks.ply"
    write_landmarks(path, lm)
    r = plan(m, lm)
    assert r.converged
    return m, lm, path, r
