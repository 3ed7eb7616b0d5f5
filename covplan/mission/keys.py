"""What the mission format's JSON Schema says of each key: metadata on the section dataclasses.

``key(doc, default, ...)`` is :func:`dataclasses.field` plus the key's description (units
included), its range or choices and, where the type hint does not tell the YAML's shape, a
JSON Schema fragment. A dataclass's ``SCHEMA`` class variable adds keywords to its object
(``Event``: exactly one of leave and join). :mod:`covplan.mission.schema` writes the schema
from the dataclasses' type hints and this metadata; no part of the file is written by hand.

The parsers keep their own checks and error texts; ``tests/test_schema.py`` probes every key,
bound and choice of the generated schema against them, so the two cannot drift apart.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any

from covplan.io.files import CSV_COLUMNS, NAME_PATTERN

META = "covplan.mission"  # the metadata key on a dataclass field
MISSING: Any = dataclasses.MISSING


def key(doc: str, default: Any = MISSING, *, factory: Any = MISSING, required: bool = False,
        ge: float | None = None, gt: float | None = None, le: float | None = None,
        lt: float | None = None, enum: tuple[str, ...] | None = None,
        schema: dict[str, Any] | None = None, nullable: bool | None = None,
        yaml: bool = True, yaml_default: Any = MISSING) -> Any:
    """A dataclass field that is a mission key.

    doc: what the key means, with its unit. required: the YAML must give it.
    ge, gt, le, lt: the number's bounds (minimum, exclusiveMinimum, maximum, exclusiveMaximum).
    enum: the allowed strings. schema: the key's JSON Schema, for shapes the type hint does not
    tell (it may name dataclasses, e.g. ``{"$ref": Agent}``). nullable: whether ``null`` is
    accepted (default: when the hint allows None, or the key is a section mapping).
    yaml: False for a field no YAML key sets directly. yaml_default: the default as written in
    YAML when it differs from the field's default (e.g. ``auto`` for None).
    """
    m = meta(doc, required=required, ge=ge, gt=gt, le=le, lt=lt, enum=enum, schema=schema,
             nullable=nullable, yaml=yaml, yaml_default=yaml_default)
    return dataclasses.field(default=default, default_factory=factory, metadata={META: m})


def meta(doc: str, *, required: bool = False, ge: float | None = None, gt: float | None = None,
         le: float | None = None, lt: float | None = None, enum: tuple[str, ...] | None = None,
         schema: dict[str, Any] | None = None, nullable: bool | None = None, yaml: bool = True,
         yaml_default: Any = MISSING) -> dict[str, Any]:
    """The metadata of :func:`key` alone, for a dataclass of a lower package (``io.geo.Geo``)."""
    return {"doc": doc, "required": required, "ge": ge, "gt": gt, "le": le, "lt": lt,
            "enum": enum, "schema": schema, "nullable": nullable, "yaml": yaml,
            "yaml_default": yaml_default}


def _any_case(word: str) -> str:
    """An ECMA-262 pattern of ``word`` in any letter case (JSON Schema patterns have no flags)."""
    return "".join(f"[{c.lower()}{c.upper()}]" if c.isalpha() else re.escape(c) for c in word)


#: Shapes several keys share, referred to by name (``{"$ref": "vector3"}``).
SHARED: dict[str, dict[str, Any]] = {
    "vector3": {"description": "[x, y, z], m, ENU", "type": "array", "minItems": 3,
                "maxItems": 3, "items": {"type": "number"}},
    "name": {"description": "letters, digits, '_', '-' or '.' (1-64, starting with a letter or "
                            "digit; safe as a file name), not a column name of covplan's CSV files",
             "type": "string", "pattern": f"^{NAME_PATTERN}$",
             "not": {"pattern": "^(" + "|".join(_any_case(c) for c in sorted(CSV_COLUMNS)) + ")$"}},
}
