"""``sweep:``: the settings of ``covplan sweep`` kept with the mission (its cluster's TLS)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from covplan.mission.keys import key
from covplan.mission.validate import _V


@dataclass(frozen=True)
class Sweep:
    """Settings of ``covplan sweep``. security: the security file (a YAML mapping of ``ca``,
    ``cert`` and ``key`` PEM files, relative to it; the README's cluster recipe) of this
    client's TLS identity, used with a ``tls://`` ``--scheduler`` when ``--security`` is not
    given (the embedded cluster needs none); relative to the mission file."""

    security: Path | None = key(
        "the TLS security file (ca, cert, key) for a tls:// --scheduler when --security is not "
        "given, relative to the mission file (null: none)", None,
        schema={"type": "string", "minLength": 1})


def _parse_sweep(v: _V, raw: Any) -> Sweep:
    d = v.mapping(raw, "sweep", ("security",))
    sec = d.get("security")
    return Sweep(v.path(sec, "sweep.security") if sec is not None else None)
