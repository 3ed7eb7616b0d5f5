"""The options of a command that runs on Dask (`sweep`, `plan --starts`): where, and how safely."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from covplan.cli._app import err
from covplan.errors import InputError
from covplan.sweep import _dask
from covplan.sweep._dask import Tls

Security = Annotated[Path | None, typer.Option(
    help="With a tls:// --scheduler: a YAML file naming this client's TLS identity, `ca`, "
    "`cert` and `key` (PEM files, paths relative to it); see the README's cluster recipe. "
    "Default: the mission's sweep.security.")]
Insecure = Annotated[bool, typer.Option(
    "--insecure", help="Accept a plain tcp:// --scheduler that is not on this machine (anyone "
    "who reaches it can run code on every worker).")]


def check_cluster(scheduler: str | None, security: Path | None, insecure: bool,
                  mission_security: Path | None = None) -> Tls | None:
    """The TLS identity of ``--security`` (else of the mission's ``sweep.security``,
    ``mission_security``, with a ``--scheduler``; None without either), the file read and the
    ``--scheduler`` address checked before anything else is done, and before any
    connection: one line on bad input or a scheduler covplan must not talk to."""
    if security is None and scheduler is not None:
        security = mission_security  # the embedded cluster needs none: then it is not read
    if security is not None and scheduler is None:
        raise InputError("--security: needs --scheduler tls://host:port (the embedded cluster "
                         "runs on this machine only)")
    tls = _dask.read_security(security) if security is not None else None
    if scheduler is not None and _dask.check_scheduler(scheduler, tls, insecure):
        err.print(f"[yellow]warning:[/] --insecure: plain tcp:// to {escape(scheduler)}: "
                  "anyone who reaches it can run code on every worker", soft_wrap=True)
    return tls
