"""Benchmark `covplan extract` on a 1,000,000-point noisy cylinder (r 1 m, h 2 m, 5 mm noise).

    python bench/extract.py [--points 1000000] [--voxel 0.01] [--k 20]

Prints seconds per stage. When PCL's command-line tools are installed (Debian package
pcl-tools: pcl_voxel_grid, pcl_normal_estimation) it runs them on the same cloud, side by
side, and prints the ratio covplan / PCL. PCL's normals are not oriented; covplan's are.
Figures only: nothing here is asserted.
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
import make_examples as mx  # noqa: E402

from covplan.extract.extract import extract  # noqa: E402
from covplan.io.landmarks import write_landmarks  # noqa: E402
from covplan.mission import ExtractOptions  # noqa: E402


def write_pcd(path: Path, pts: np.ndarray) -> None:
    head = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
            f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA binary\n")
    path.write_bytes(head.encode() + pts.astype("<f4").tobytes())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--voxel", type=float, default=0.01)
    ap.add_argument("--k", type=int, default=20)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="covplan-bench-"))
    v, f = mx.prism(mx.circle(1.0, 128), 0.0, 2.0, levels=4)
    pts = mx.scan(v, f, args.points, 0.005, seed=1)
    ply, pcd = tmp / "cyl.ply", tmp / "cyl.pcd"
    mx.write_ply_cloud(ply, pts, "bench")
    write_pcd(pcd, pts)
    print(f"cloud: {len(pts)} points, voxel {args.voxel} m, k {args.k}")

    extract(ply, ExtractOptions(voxel=0.2, k=args.k))  # load numba's compiled kernels
    t = time.perf_counter()
    r = extract(ply, ExtractOptions(voxel=args.voxel, k=args.k))
    write_landmarks(tmp / "lm.ply", r.landmarks)
    ours = time.perf_counter() - t
    for stage, sec in r.seconds.items():
        if stage != "total":
            print(f"  covplan {stage:<8} {sec:7.3f} s")
    o = r.orientation
    print(f"covplan extract: {ours:.3f} s for {len(r.landmarks)} oriented landmarks "
          f"({o.ambiguous} ambiguous: {o.by_rays} by rays, {o.by_neighbours} by neighbours)")

    if shutil.which("pcl_voxel_grid") and shutil.which("pcl_normal_estimation"):
        leaf = f"{args.voxel},{args.voxel},{args.voxel}"
        t = time.perf_counter()
        subprocess.run(["pcl_voxel_grid", str(pcd), str(tmp / "vg.pcd"), "-leaf", leaf],
                       check=True, capture_output=True)
        t1 = time.perf_counter()
        subprocess.run(["pcl_normal_estimation", str(tmp / "vg.pcd"), str(tmp / "n.pcd"),
                        "-k", str(args.k)], check=True, capture_output=True)
        t2 = time.perf_counter()
        pcl = t2 - t
        print(f"  pcl voxel_grid         {t1 - t:7.3f} s")
        print(f"  pcl normal_estimation  {t2 - t1:7.3f} s")
        print(f"PCL (unoriented normals): {pcl:.3f} s")
        print(f"ratio covplan / PCL: {ours / pcl:.2f} (goal <= 1.5)")
    else:
        print("PCL tools not installed (apt-get install pcl-tools): no side-by-side figure")
    shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
