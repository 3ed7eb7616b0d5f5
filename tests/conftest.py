from __future__ import annotations

import os

import pytest
from hypothesis import settings

# The CLI's rich consoles are made at import and take a COLUMNS/LINES found in the environment
# as a fixed size; pytest-xdist's workers set them to 80x24. Without them the consoles read the
# size when they print, so the tests that pass COLUMNS to CliRunner get it on any runner.
os.environ.pop("COLUMNS", None)
os.environ.pop("LINES", None)

# Hypothesis: CI (CI=true in its environment) draws the same examples on every run (derandomize:
# seeded from each test's name, no example database, as on a fresh machine), so a CI failure
# reproduces locally with `CI=true pytest <test>`; it prints the failing example's blob for
# @reproduce_failure. Local runs stay random (and keep their database) to keep finding bugs.
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True, database=None)
if os.environ.get("CI"):
    settings.load_profile("ci")


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--update-golden", action="store_true", default=False,
                     help="rewrite the golden files under tests/golden from the current code")


@pytest.fixture
def update_golden(request: pytest.FixtureRequest) -> bool:
    return bool(request.config.getoption("--update-golden"))


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """Compile the planner's kernels into numba's on-disk cache once per test process, as any
    installed covplan has them after its first plan. On a fresh clone the cache is empty, and
    the first test to plan would otherwise pay the compilation inside its own timing: a
    flight test's re-planning worker process compiling for tens of seconds beside the 50 Hz
    setpoint streams, or a sweep's workers still compiling when a test kills one."""
    from covplan.plan.planner import warm_up

    warm_up()

