"""The one place covplan imports open3d.

open3d's native module links ``libusb-1.0.so.0``, which fresh Debian/Ubuntu images do not
ship. The ``libusb-package`` wheel carries the library; we load it with RTLD_GLOBAL before
importing open3d, so the dynamic linker finds it already resident and no root/apt is needed.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from typing import Any

from covplan.errors import DependencyError


def _preload_libusb() -> None:
    # Always the wheel's copy when present: then the import does not depend on what the
    # system has, and behaves the same on every machine.
    try:
        import libusb_package
    except ImportError:  # pragma: no cover - dependency declared in pyproject
        return
    path = libusb_package.get_library_path()
    if path is not None:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


@lru_cache(maxsize=1)
def o3d() -> Any:
    """Return the imported ``open3d`` module, loading libusb first if the system lacks it."""
    try:
        _preload_libusb()
        import open3d
    except (ImportError, OSError) as exc:
        raise DependencyError(
            f"cannot load open3d ({exc}); reinstall covplan with pip, or install libusb-1.0"
        ) from None
    open3d.utility.set_verbosity_level(open3d.utility.VerbosityLevel.Error)
    return open3d


def read_mesh(path: str) -> tuple[Any, Any]:
    """(vertices (V, 3), triangles (F, 3)) as numpy arrays; empty arrays if none read."""
    import numpy as np

    mesh = o3d().io.read_triangle_mesh(str(path))
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, dtype=np.int64)


def read_cloud(path: str) -> Any:
    """(N, 3) point positions as numpy; empty if the file could not be read."""
    import numpy as np

    pc = o3d().io.read_point_cloud(str(path))
    return np.asarray(pc.points, dtype=np.float64)


def mesh_occupancy(vertices: Any, triangles: Any, queries: Any, nsamples: int = 3) -> Any:
    """(Q,) float occupancy (1 inside, 0 outside) of query points by ray parity, voted over
    ``nsamples`` rays. Independent of triangle winding; assumes a watertight mesh."""
    import numpy as np

    o = o3d()
    scene = o.t.geometry.RaycastingScene()
    scene.add_triangles(o.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
                        o.core.Tensor(np.ascontiguousarray(triangles, dtype=np.uint32)))
    q = o.core.Tensor(np.ascontiguousarray(queries, dtype=np.float32))
    return scene.compute_occupancy(q, nsamples=nsamples).numpy().astype(np.float64)


def ray_scene(vertices: Any, triangles: Any) -> Any:
    """A RaycastingScene holding the triangles, to cast many batches of rays against."""
    import numpy as np

    o = o3d()
    scene = o.t.geometry.RaycastingScene()
    scene.add_triangles(o.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
                        o.core.Tensor(np.ascontiguousarray(triangles, dtype=np.uint32)))
    return scene


def cast(scene: Any, origins: Any, directions: Any) -> Any:
    """(R,) distance along each unit ray to the first triangle of ``scene`` it hits (inf:
    none)."""
    import numpy as np

    o = o3d()
    rays = np.hstack([origins, directions]).astype(np.float32)
    ans = scene.cast_rays(o.core.Tensor(rays))
    return ans["t_hit"].numpy().astype(np.float64)


def first_hits(vertices: Any, triangles: Any, origins: Any, directions: Any) -> Any:
    """(R,) distance along each unit ray to the first triangle it hits (inf: none)."""
    return cast(ray_scene(vertices, triangles), origins, directions)


def reconstruct_surface(points: Any, normals: Any, spacing: float) -> tuple[Any, Any]:
    """A triangle surface through oriented points (ball pivoting at 1.5 and 3 x spacing)."""
    import numpy as np

    o = o3d()
    pc = o.geometry.PointCloud(o.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    pc.normals = o.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    radii = o.utility.DoubleVector([1.5 * spacing, 3.0 * spacing, 6.0 * spacing])
    mesh = o.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(pc, radii)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, dtype=np.int64)
