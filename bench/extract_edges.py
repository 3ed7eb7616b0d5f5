"""Normal accuracy at edges on the four bundled survey structures (examples/*_scan.laz).

    python bench/extract_edges.py [--voxel 0.4] [--k 10]

For each structure (L block, courtyard building, tapering tower with nacelle, bridge pier):
the share of wall and roof landmarks (true normal less than 60 deg below the horizon) whose
normal is within 30 deg of the true one (the outward normal of the nearest mesh face), and the
share pointing inwards (more than 120 deg off: a landmark right on an edge that takes the
other face's normal is 90 deg off, and that one points outwards), for
- covplan on the noisy scan (5 mm noise, ~80 points/m^2, building class only),
- covplan on the mesh,
- Open3D's kNN PCA on covplan's voxel grid of the scan (sign-less, so its angle is folded to
  at most 90 deg: an upper bound of what orienting it could give).
The scan is handed to extract as a float32 PLY in local coordinates, so the same script
measures an older covplan that reads no LAZ. Prints the seconds of each extract() call (the
whole extraction, in this process), and, when Debian's pcl-tools is installed, the seconds of
pcl_voxel_grid + pcl_normal_estimation on the same scan (two processes, unoriented normals)
and the ratio. Figures only: nothing here is asserted.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(ROOT / "tests"))
import make_examples as mx  # noqa: E402
from cp_helpers import angles_deg, true_normals  # noqa: E402

from covplan.extract.extract import extract  # noqa: E402
from covplan.extract.geometry import voxel_centroids  # noqa: E402
from covplan.io import _o3d  # noqa: E402
from covplan.mission import ExtractOptions  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))
from extract import write_pcd  # noqa: E402


def pcl_seconds(tmp: Path, pts: np.ndarray, voxel: float, k: int) -> float | None:
    """Seconds of PCL's voxel grid + kNN normal estimation on ``pts``; None without PCL."""
    if not (shutil.which("pcl_voxel_grid") and shutil.which("pcl_normal_estimation")):
        return None
    pcd = tmp / "pcl_in.pcd"
    write_pcd(pcd, pts)
    t = time.perf_counter()
    subprocess.run(["pcl_voxel_grid", str(pcd), str(tmp / "vg.pcd"), "-leaf",
                    f"{voxel},{voxel},{voxel}"], check=True, capture_output=True)
    subprocess.run(["pcl_normal_estimation", str(tmp / "vg.pcd"), str(tmp / "n.pcd"), "-k",
                    str(k)], check=True, capture_output=True)
    return time.perf_counter() - t


def scan_points(name: str) -> np.ndarray:
    """The building-class points of examples/NAME_scan.laz in the mesh's local frame."""
    import laspy

    las = laspy.read(str(ROOT / "examples" / f"{name}_scan.laz"))
    pts = np.column_stack([las.x, las.y, las.z])[np.asarray(las.classification) == 6]
    return pts - (np.array(mx.PIER_UTM) if name == "pier" else 0.0)


def shares(v: np.ndarray, f: np.ndarray, pos: np.ndarray, nrm: np.ndarray,
           signless: bool = False) -> tuple[float, float]:
    tn = true_normals(v, f, pos)
    wr = tn[:, 2] > -np.sin(np.radians(60))
    ang = angles_deg(nrm, tn)[wr]
    if signless:
        ang = np.minimum(ang, 180 - ang)
    return float((ang < 30).mean()), float((ang > 120).mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--voxel", type=float, default=0.4)
    ap.add_argument("--k", type=int, default=10)
    args = ap.parse_args()
    opts = ExtractOptions(voxel=args.voxel, k=args.k)
    tmp = Path(tempfile.mkdtemp(prefix="covplan-edges-"))
    o3d = _o3d.o3d()
    warm = tmp / "warm.ply"
    mx.write_ply_cloud(warm, scan_points("pier"), "bench")
    extract(warm, opts)  # load numba's compiled kernels
    print(f"voxel {args.voxel} m, k {args.k}; share of wall+roof landmarks within 30 deg "
          "(share inwards)")
    print(f"{'structure':<10} {'scan':>16} {'mesh':>16} {'open3d PCA':>11} {'scan s':>7} "
          f"{'PCL s':>6} {'ratio':>5} {'points':>7} {'landmarks':>9}")
    for name, build in mx.SURVEY.items():
        v, f = build()
        pts = scan_points(name)
        ply = tmp / f"{name}.ply"
        mx.write_ply_cloud(ply, pts, "bench")
        t = time.perf_counter()
        r = extract(ply, opts)
        sec = time.perf_counter() - t
        s_in, s_out = shares(v, f, r.landmarks.positions, r.landmarks.normals)
        mx.write_ply_mesh(tmp / f"{name}_m.ply", v, f)
        rm = extract(tmp / f"{name}_m.ply", opts)
        m_in, m_out = shares(v, f, rm.landmarks.positions, rm.landmarks.normals)
        cen, _ = voxel_centroids(pts, args.voxel)
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cen))
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(args.k))
        o_in, _ = shares(v, f, cen, np.asarray(pc.normals), signless=True)
        pcl = pcl_seconds(tmp, pts, args.voxel, args.k)
        ratio = f"{sec / pcl:5.2f}" if pcl else "    -"
        print(f"{name:<10} {s_in:8.4f} ({s_out:.4f}) {m_in:8.4f} ({m_out:.4f}) {o_in:11.4f} "
              f"{sec:7.2f} {pcl or float('nan'):6.2f} {ratio} {len(pts):7d} "
              f"{len(r.landmarks):9d}")
    shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
