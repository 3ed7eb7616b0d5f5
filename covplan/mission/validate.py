"""The shared checks of every section's parser: one-line errors naming the file and key path."""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import Any

from covplan.errors import InputError
from covplan.io.files import kind_of


class _V:
    """Validation context: the file being read, for messages."""

    def __init__(self, source: Path) -> None:
        self.source = source

    def fail(self, key: str, msg: str) -> InputError:
        return InputError(f"{self.source}: {key}: {msg}" if key else f"{self.source}: {msg}")

    def mapping(self, value: Any, key: str, allowed: tuple[str, ...],
                required: tuple[str, ...] = ()) -> dict[str, Any]:
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a mapping, got {kind_of(value)}")
        for k in value:
            if not isinstance(k, str) or k not in allowed:
                near = _nearest(str(k), allowed)
                hint = f" (did you mean '{near}'?)" if near else ""
                where = f"{key}.{k}" if key else str(k)
                raise self.fail(where, f"unknown key{hint}; expected one of {', '.join(allowed)}")
        for k in required:
            if k not in value:
                raise self.fail(_join(key, k), "missing required key")
        return value

    def number(self, d: dict[str, Any], key: str, path: str, default: float | None, *,
               lo: float | None = None, hi: float | None = None, lo_open: bool = False,
               integer: bool = False, optional: bool = False) -> Any:
        where = _join(path, key)
        if key not in d or (d[key] is None and optional):
            if default is None and not optional:
                raise self.fail(where, "missing required key")
            return default
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(where, f"expected a number, got {kind_of(v)}")
        if integer and (not float(v).is_integer()):
            raise self.fail(where, f"expected a whole number, got {v}")
        if not math.isfinite(v):
            raise self.fail(where, f"expected a finite number, got {v}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise self.fail(where, f"expected a number {'>' if lo_open else '>='} {lo:g}, got {v}")
        if hi is not None and v > hi:
            raise self.fail(where, f"expected a number <= {hi:g}, got {v}")
        return int(v) if integer else float(v)

    def vector(self, v: Any, where: str, n: int = 3) -> tuple[float, ...]:
        if not isinstance(v, (list, tuple)):
            raise self.fail(where, f"expected {n} numbers, got {kind_of(v)}")
        if len(v) != n:
            raise self.fail(where, f"expected {n} numbers, got {len(v)}")
        out = []
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise self.fail(f"{where}[{i}]", f"expected a number, got {kind_of(x)}")
            if not math.isfinite(x):
                raise self.fail(f"{where}[{i}]", f"expected a finite number, got {x}")
            out.append(float(x))
        return tuple(out)

    def choice(self, d: dict[str, Any], key: str, path: str, default: str,
               options: tuple[str, ...]) -> str:
        v = d.get(key, default)
        if v not in options:
            near = _nearest(str(v), options)
            hint = f" (did you mean '{near}'?)" if near else ""
            raise self.fail(_join(path, key), f"expected one of {', '.join(options)}, got {v!r}{hint}")
        return str(v)

    def boolean(self, d: dict[str, Any], key: str, path: str, default: bool) -> bool:
        v = d.get(key, default)
        if not isinstance(v, bool):
            raise self.fail(_join(path, key), f"expected true or false, got {kind_of(v)}")
        return v

    def string(self, d: dict[str, Any], key: str, path: str, default: str | None = None) -> str:
        if key not in d:
            if default is None:
                raise self.fail(_join(path, key), "missing required key")
            return default
        v = d[key]
        if not isinstance(v, str) or not v:
            raise self.fail(_join(path, key), f"expected a non-empty string, got {kind_of(v)}")
        return v

    def path(self, v: Any, where: str) -> Path:
        if not isinstance(v, str) or not v:
            raise self.fail(where, f"expected a file path, got {kind_of(v)}")
        p = Path(v)
        return p if p.is_absolute() else (self.source.parent / p)


def _nearest(word: str, options: tuple[str, ...]) -> str | None:
    """The option closest to ``word`` (case-insensitive), or None."""
    lower = {o.lower(): o for o in options}
    near = difflib.get_close_matches(word.lower(), list(lower), n=1, cutoff=0.5)
    if not near:
        near = [o for o in lower if o[0] == word.lower()[:1]][:1]
    return lower[near[0]] if near else None


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key
