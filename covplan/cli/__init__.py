"""covplan's command line: parse, load, call one library function, write, report.

One module per command; :mod:`covplan.cli._app` holds the app, the consoles and the error
handling they share. Every :class:`covplan.errors.CovplanError` becomes one line on stderr and
its exit code.

The commands (typer, rich and the command modules) load when ``app`` is first used, not on
``import covplan.cli``: ``main`` then catches a Ctrl-C that arrives while they load (about a
second on a busy machine) as it does during a command: "interrupted", exit 130.
"""

from __future__ import annotations

import gc
import sys
from typing import Any


def _load() -> Any:
    # isort: off
    # Importing the command modules registers their commands, in pipeline order for --help.
    from covplan.cli import extract, plan, smooth, fly, sim, run, report, sweep, export, upload  # noqa: F401
    # isort: on
    from covplan.cli._app import app

    return app


def __getattr__(name: str) -> Any:
    if name == "app":
        return _load()
    raise AttributeError(f"module 'covplan.cli' has no attribute {name!r}")


def main() -> None:
    try:
        _load()()
    except KeyboardInterrupt:  # outside a command's errors() block (start-up)
        sys.stderr.write("interrupted\n")
        raise SystemExit(130) from None
    finally:
        # The interpreter's last garbage collection walks numba's compiler objects: 0.5-1 s
        # of every exit (and of a Ctrl-C's) on a busy machine. Nothing left needs collecting.
        gc.disable()
        gc.freeze()
