"""The JSON Schema of the mission format, written from the section dataclasses.

Each dataclass is a ``definitions`` entry: its fields' type hints give the JSON types (float: number,
int: integer, bool, str, tuples: arrays of fixed or any length, ``X | None``: null allowed,
another dataclass: a reference, ``dict[str, X]``: a mapping), and the metadata of
:func:`covplan.mission.keys.key` gives the descriptions, bounds, choices, defaults and the
shapes a hint does not tell. The schema ships as ``mission.schema.json`` next to this module
(``covplan schema`` prints it); ``tests/test_schema.py`` checks that the shipped file is this
generation (``--update-golden`` rewrites it) and that it agrees with the parsers.

The dialect is draft-07, the newest that editors' YAML support (yaml-language-server, hence
VS Code's YAML extension) validates: ``definitions``, and no keyword beside a ``$ref`` (draft-07
ignores them), so a reference with a description or a constraint is wrapped in ``allOf``.

What a JSON Schema cannot say stays with the parsers alone: separations between starts, joins
and obstacles, the cross-field checks (alpha > beta, min < max, dt <= duration, time order of
events, the names in fly.vehicles and events), and NaN or infinite numbers (JSON has none).
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from pathlib import Path
from typing import Any

from covplan.io.geo import Geo
from covplan.mission.geo import GEO_KEYS
from covplan.mission.keys import META, MISSING, SHARED
from covplan.mission.mission import Mission

DIALECT = "http://json-schema.org/draft-07/schema#"
DEFS = "#/definitions/"
FILE = "mission.schema.json"
SHIPPED = Path(__file__).with_name(FILE)

#: Dataclasses of lower packages, with their keys' metadata.
FOREIGN: dict[type, dict[str, dict[str, Any]]] = {Geo: GEO_KEYS}


class _Writer:
    """One generation: the definitions written so far and the shared shapes referred to."""

    def __init__(self) -> None:
        self.defs: dict[str, Any] = {}
        self.shared: set[str] = set()

    def ref(self, cls: type) -> dict[str, Any]:
        name = cls.__name__
        if name not in self.defs:
            self.defs[name] = None  # reserve: recursive references end here
            self.defs[name] = self.object(cls)
        return {"$ref": f"{DEFS}{name}"}

    def resolve(self, frag: Any) -> Any:
        """A metadata fragment with its dataclasses and shared names made references."""
        if isinstance(frag, dict):
            if "$ref" in frag:
                target = frag["$ref"]
                rest = {k: self.resolve(v) for k, v in frag.items() if k != "$ref"}
                if isinstance(target, type):
                    return {**self.ref(target), **rest}
                if target in SHARED:
                    self.shared.add(target)
                    return {"$ref": f"{DEFS}{target}", **rest}
            return {k: self.resolve(v) for k, v in frag.items()}
        if isinstance(frag, list):
            return [self.resolve(v) for v in frag]
        return frag

    def properties(self, cls: type) -> tuple[dict[str, Any], list[str]]:
        hints = typing.get_type_hints(cls)
        props: dict[str, Any] = {}
        required: list[str] = []
        for f in dataclasses.fields(cls):
            m = FOREIGN[cls][f.name] if cls in FOREIGN else f.metadata.get(META)
            if m is None:
                raise TypeError(f"{cls.__name__}.{f.name}: a mission key without metadata; "
                                f"declare it with covplan.mission.keys.key(...)")
            if not m["yaml"]:
                continue
            frag = m["schema"]
            if frag is not None and "flatten" in frag:  # keys of the same mapping
                sub, req = self.properties(frag["flatten"])
                props.update(sub)
                required += req
                continue
            props[f.name] = self.key(f, hints[f.name], m)
            if m["required"]:
                required.append(f.name)
        return props, required

    def object(self, cls: type) -> dict[str, Any]:
        props, required = self.properties(cls)
        doc = (cls.__doc__ or "").strip().split("\n\n")[0]
        out: dict[str, Any] = {"description": " ".join(doc.split()), "type": "object",
                               "properties": props, "additionalProperties": False}
        if required:
            out["required"] = required
        out.update(self.resolve(getattr(cls, "SCHEMA", {})))
        return out

    def key(self, f: dataclasses.Field, hint: Any, m: dict[str, Any]) -> dict[str, Any]:
        inner, optional = _unwrap(hint)
        body = self.resolve(m["schema"]) if m["schema"] is not None else self.type(inner)
        if m["enum"] is not None:
            body = {"enum": list(m["enum"])}
        bounds = {"minimum": m["ge"], "exclusiveMinimum": m["gt"], "maximum": m["le"],
                  "exclusiveMaximum": m["lt"]}
        body.update({k: v for k, v in bounds.items() if v is not None})
        # A mapping may be null (an empty section), as may a key whose hint allows None.
        nullable = m["nullable"]
        if nullable is None:
            nullable = optional or dataclasses.is_dataclass(inner) or typing.get_origin(inner) is dict
        if nullable:
            body = {"anyOf": [body, {"type": "null"}]}
        out: dict[str, Any] = {"description": m["doc"], **body}
        default = m["yaml_default"]
        if default is MISSING and f.default is not MISSING and \
                isinstance(f.default, (bool, int, float, str, type(None))):
            default = f.default
        if default is not MISSING:
            out["default"] = default
        return out

    def type(self, hint: Any) -> dict[str, Any]:
        origin, args = typing.get_origin(hint), typing.get_args(hint)
        if hint is bool:
            return {"type": "boolean"}
        if hint is int:
            return {"type": "integer"}
        if hint is float:
            return {"type": "number"}
        if hint is str:
            return {"type": "string", "minLength": 1}
        if origin is tuple:
            if len(args) == 2 and args[1] is Ellipsis:
                return {"type": "array", "items": self.type(args[0])}
            if args == (float, float, float):
                self.shared.add("vector3")
                return {"$ref": f"{DEFS}vector3"}
            return {"type": "array", "minItems": len(args), "maxItems": len(args),
                    "items": self.type(args[0])}
        if origin is dict and args[0] is str:
            return {"type": "object", "additionalProperties": self.type(args[1])}
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            return self.ref(hint)
        raise TypeError(f"no JSON Schema for the type {hint!r}; give the key a schema=")


def _unwrap(hint: Any) -> tuple[Any, bool]:
    """(the type, whether None is allowed) of ``X | None``."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return hint, False


def mission_schema() -> dict[str, Any]:
    """The JSON Schema (draft-07) of a mission file."""
    w = _Writer()
    top = w.object(Mission)
    top["description"] = ("A covplan mission: a structure, a fleet and the settings of every "
                          "stage. Paths are relative to the mission file.")
    defs = {**{k: SHARED[k] for k in sorted(w.shared)}, **dict(sorted(w.defs.items()))}
    return _no_ref_siblings({"$schema": DIALECT, "title": "covplan mission", **top,
                             "definitions": defs})


def _no_ref_siblings(node: Any) -> Any:
    """``{"$ref": r, k: v}`` as ``{"allOf": [{"$ref": r}], k: v}`` (draft-07 ignores the k)."""
    if isinstance(node, list):
        return [_no_ref_siblings(v) for v in node]
    if not isinstance(node, dict):
        return node
    out = {k: _no_ref_siblings(v) for k, v in node.items()}
    if "$ref" in out and len(out) > 1:
        ref = out.pop("$ref")
        out = {"allOf": [{"$ref": ref}], **out}
    return out


def schema_text() -> str:
    """The schema as the shipped file holds it."""
    return json.dumps(mission_schema(), indent=2, ensure_ascii=False) + "\n"


def shipped_text() -> str:
    return SHIPPED.read_text(encoding="utf-8")

