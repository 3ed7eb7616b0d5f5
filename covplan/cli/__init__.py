"""covplan's command line: parse, load, call one library function, write, report.

One module per command; :mod:`covplan.cli._app` holds the app, the consoles and the error
handling they share. Every :class:`covplan.errors.CovplanError` becomes one line on stderr and
its exit code.
"""

from __future__ import annotations

# isort: off
# Importing the command modules registers their commands, in pipeline order for --help.
from covplan.cli import extract, plan, smooth, fly, sim, run, report, export, upload  # noqa: F401
# isort: on
from covplan.cli._app import app


def main() -> None:
    app()

