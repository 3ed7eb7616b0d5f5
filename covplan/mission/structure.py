"""``structure:``: the mesh or cloud that extract reads, and its extraction settings."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from covplan.io.files import kind_of
from covplan.mission.keys import key
from covplan.mission.validate import _V, _join


@dataclass(frozen=True)
class Crop:
    """Axis-aligned keep box for landmarks, m, ENU; ``None`` leaves that side open."""

    x_min: float | None = key("m, keep landmarks with x >= this (null: open)", None)
    x_max: float | None = key("m, keep landmarks with x <= this; above x_min (null: open)", None)
    y_min: float | None = key("m, keep landmarks with y >= this (null: open)", None)
    y_max: float | None = key("m, keep landmarks with y <= this; above y_min (null: open)", None)
    z_min: float | None = key("m, keep landmarks with z >= this (null: open)", None)
    z_max: float | None = key("m, keep landmarks with z <= this; above z_min (null: open)", None)

    def is_empty(self) -> bool:
        return all(getattr(self, k) is None for k in _CROP_KEYS)


_CROP_KEYS = ("x_min", "x_max", "y_min", "y_max", "z_min", "z_max")


@dataclass(frozen=True)
class ExtractOptions:
    """Settings of ``covplan extract``.

    voxel: m, edge of the voxel grid (level of detail; one landmark per occupied voxel).
    k: neighbours for the PCA normal of each landmark (eq. 13-14).
    crop: optional keep box applied after extraction.
    max_landmarks: refuse to write more landmarks than this (a guard); None = no guard.
    offset: (3,) m, the local origin subtracted from the input's coordinates (in float64,
      before anything is cast to float32); None = auto: the bounding-box minimum, each axis
      rounded towards zero to 100 m (a scan near the origin keeps its coordinates).
    classes: keep only points of these ASPRS classes (LAS/LAZ; 6 = building); None = all.
    drop_underside: drop landmarks whose outward normal points more than 60 deg below the
      horizon and that lie within one voxel of the structure's lowest point (its ground face,
      which no drone sees).
    """

    voxel: float = key("m, edge of the voxel grid: one landmark per occupied voxel", 0.1, gt=0)
    k: int = key("neighbours for the PCA normal of each landmark (eq. 13-14)", 10, ge=3)
    crop: Crop = key("axis-aligned keep box (m, ENU) applied after extraction", factory=Crop)
    max_landmarks: int | None = key("refuse to write more landmarks than this (null: no guard)",
                                    None, ge=1)
    offset: tuple[float, float, float] | None = key(
        "[x, y, z] m, the local origin subtracted from the input's coordinates; auto: the "
        "bounding-box minimum, each axis rounded towards zero to 100 m", None, yaml_default="auto",
        nullable=False,
        schema={"anyOf": [{"const": "auto"}, {"$ref": "vector3"}]})
    classes: tuple[int, ...] | None = key(
        "keep only points of these ASPRS classes (LAS/LAZ; 6 = building); null: all", None,
        schema={"type": "array", "minItems": 1,
                "items": {"type": "integer", "minimum": 0, "maximum": 255}})
    drop_underside: bool = key("drop the structure's ground face (landmarks facing more than 60 "
                               "deg down within one voxel of its lowest point)", True)


@dataclass(frozen=True)
class Structure:
    """What extract reads: ``path`` (mesh or cloud) and its extraction settings."""

    path: Path = key("the mesh (.ply, .obj, .stl) or cloud (.ply, .las, .laz, .e57) to extract "
                     "landmarks from, relative to the mission file", required=True,
                     schema={"type": "string", "minLength": 1})
    options: ExtractOptions = key("the extraction settings: keys of the same mapping",
                                  schema={"flatten": ExtractOptions})


def parse_extract_options(v: _V, d: dict[str, Any], where: str) -> ExtractOptions:
    voxel = v.number(d, "voxel", where, 0.1, lo=0.0, lo_open=True)
    k = v.number(d, "k", where, 10, lo=3, integer=True)
    cd = v.mapping(d.get("crop"), _join(where, "crop"), _CROP_KEYS)
    crop = Crop(**{c: v.number(cd, c, _join(where, "crop"), None, optional=True) for c in _CROP_KEYS})
    for axis in "xyz":
        lo, hi = getattr(crop, f"{axis}_min"), getattr(crop, f"{axis}_max")
        if lo is not None and hi is not None and lo >= hi:
            raise v.fail(_join(where, f"crop.{axis}_max"),
                         f"expected {axis}_max > {axis}_min, got {hi:g} <= {lo:g}")
    max_lm = v.number(d, "max_landmarks", where, None, lo=1, integer=True, optional=True)
    offset = None
    raw_off = d.get("offset", "auto")
    if raw_off != "auto":
        if isinstance(raw_off, str):
            raise v.fail(_join(where, "offset"), f"expected auto or 3 numbers, got {raw_off!r}")
        offset = v.vector(raw_off, _join(where, "offset"))
    classes = None
    if d.get("classes") is not None:
        raw_cls = d["classes"]
        if not isinstance(raw_cls, list) or not raw_cls:
            raise v.fail(_join(where, "classes"),
                         f"expected a non-empty list of ASPRS class numbers, got {kind_of(raw_cls)}")
        for i, c in enumerate(raw_cls):
            if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c <= 255:
                raise v.fail(f"{_join(where, 'classes')}[{i}]",
                             f"expected an ASPRS class number 0-255, got {kind_of(c)}")
        classes = tuple(sorted(set(raw_cls)))
    drop = v.boolean(d, "drop_underside", where, True)
    return ExtractOptions(voxel, k, crop, max_lm, offset, classes, drop)


def parse_structure(v: _V, raw: Any) -> Structure | None:
    """The ``structure:`` section, or None when the mission has none."""
    if raw is None:
        return None
    sd = v.mapping(raw, "structure",
                   ("path", "voxel", "k", "crop", "max_landmarks", "offset", "classes",
                    "drop_underside"), required=("path",))
    return Structure(v.path(sd["path"], "structure.path"),
                     parse_extract_options(v, sd, "structure"))
