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
import os
import sys
from typing import Any


def _load() -> Any:
    # isort: off
    # Importing the command modules registers their commands, in pipeline order for --help.
    from covplan.cli import extract, plan, smooth, fly, sim, run, report, sweep, export, upload, schema  # noqa: F401
    from covplan.cli import agent, watch  # noqa: F401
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
        _interrupted_exit()
    except SystemExit as exc:
        if exc.code == 130:  # a Ctrl-C caught by a command's errors() block or by typer
            from covplan.cli._app import INTERRUPT_SAID

            if not INTERRUPT_SAID.is_set():  # typer turns it into exit 130 silently
                sys.stderr.write("interrupted\n")
            _interrupted_exit()
        raise
    finally:
        # The interpreter's last garbage collection walks numba's compiler objects: 0.5-1 s
        # of every exit (and of a Ctrl-C's) on a busy machine. Nothing left needs collecting.
        gc.disable()
        gc.freeze()


def _interrupted_exit() -> None:
    """Exit 130 now. CPython 3.11 marks a KeyboardInterrupt as unhandled when it passes
    through code run by exec() of a string (dataclasses and typer build functions that way
    while they import), even if it is caught later, and then ends the process by re-sending
    itself SIGINT at exit (status -2 instead of 130). Every output is already cleaned up
    by the blocks the interrupt unwound, so nothing is lost by skipping finalisation."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(130)
