"""Is a pose inside the structure? Ray parity on a closed mesh (the machinery extract uses to
orient faces), for the checks of every pose that enters a plan: a drone must not start or
join inside the building it is to survey."""

from __future__ import annotations

import numpy as np

from covplan.errors import InputError
from covplan.extract.extract import is_watertight, local_structure
from covplan.io import _o3d
from covplan.mission import Mission


def poses_inside_structure(mission: Mission) -> list[tuple[str, str]]:
    """(mission key, agent name) of every start and join inside the mission's structure when
    that structure is a closed mesh; [] when it is a cloud or an open mesh (no inside to
    test by parity) or there is no structure."""
    if mission.structure is None:
        return []
    # In the mission's local frame: the structure's offset subtracted, as extract does.
    raw, _, _ = local_structure(mission.structure.path, mission.structure.options)
    if raw.kind != "mesh" or raw.triangles is None or not is_watertight(raw.points, raw.triangles):
        return []
    poses = [(f"agents[{k}]", a) for k, a in enumerate(mission.agents)]
    poses += [(f"events[{k}].join", e.join) for k, e in enumerate(mission.events) if e.join]
    q = np.array([a.position for _, a in poses], dtype=np.float64)
    occ = _o3d.mesh_occupancy(raw.points, raw.triangles, q, nsamples=5)
    return [(w, a.name) for (w, a), o in zip(poses, occ, strict=True) if o > 0.5]


def check_outside_structure(mission: Mission) -> None:
    """Raise InputError naming the first agent that starts (or joins) inside the structure."""
    inside = poses_inside_structure(mission)
    if inside:
        where, name = inside[0]
        raise InputError(f"{mission.source}: {where}.position: agent '{name}' starts inside the "
                         f"structure ({mission.structure.path.name}, a closed mesh); expected a "  # type: ignore[union-attr]
                         "start outside it")
