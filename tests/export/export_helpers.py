"""Helpers of the export tests: geo-anchored copies of the bundled missions."""

from __future__ import annotations

import yaml
from cp_helpers import ROOT

GEO = {"lat": 47.397742, "lon": 8.545594, "alt": 488.0, "heading": 90.0}


def geo_copy(name: str, folder, **extra) -> object:
    """missions/<name>.yaml with a geo anchor (and paths made absolute) in ``folder``."""
    raw = yaml.safe_load((ROOT / "missions" / f"{name}.yaml").read_text())
    raw["structure"]["path"] = str((ROOT / "missions" / raw["structure"]["path"]).resolve())
    raw["geo"] = dict(GEO, heading=extra.pop("heading", GEO["heading"]))
    for key, val in extra.items():
        raw.setdefault(key, {}).update(val)
    path = folder / f"{name}_geo.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path
