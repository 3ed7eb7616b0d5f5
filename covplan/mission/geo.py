"""``geo:``: where the world frame is on Earth (a WGS84 anchor), or ``from-structure``."""

from __future__ import annotations

from typing import Any

from covplan.io.geo import Geo
from covplan.mission.keys import meta
from covplan.mission.validate import _V

#: The keys of ``geo:`` (the dataclass lives in covplan.io.geo, below the mission schema).
GEO_KEYS = {
    "lat": meta("deg, WGS84 latitude of the world origin", required=True, ge=-90, le=90),
    "lon": meta("deg, WGS84 longitude of the world origin", required=True, ge=-180, le=180),
    "alt": meta("m above mean sea level of the world origin (z = 0)"),
    "heading": meta("deg clockwise from true north of the world's +x axis (90: +x is east, ENU)",
                    ge=0, lt=360),
}


def _parse_geo(v: _V, raw: Any) -> Geo | None:
    if raw is None:
        return None
    if isinstance(raw, str):
        raise v.fail("geo", f"expected a mapping (lat, lon, alt, heading) or from-structure, got "
                     f"{raw!r}")
    d = v.mapping(raw, "geo", ("lat", "lon", "alt", "heading"), required=("lat", "lon"))
    heading = v.number(d, "heading", "geo", 90.0)
    if not 0.0 <= heading < 360.0:
        raise v.fail("geo.heading", f"expected degrees in [0, 360), got {heading:g}")
    return Geo(v.number(d, "lat", "geo", None, lo=-90.0, hi=90.0),
               v.number(d, "lon", "geo", None, lo=-180.0, hi=180.0),
               v.number(d, "alt", "geo", 0.0), heading)
