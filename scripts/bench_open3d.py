#!/usr/bin/env python3
"""Side-by-side registration benchmark: iternet vs Open3D on the same ~200k-point pair.

Optional dependency: `pip install open3d` (on Debian also `apt-get install libusb-1.0-0 libgomp1`).

Usage: python3 scripts/bench_open3d.py [--iternet target/release/iternet] [--threads 2]

Runs `iternet bench register --export DIR --json F` (two views of the benchmark room, 10° and
20 cm apart, exact depth, colour and labels), then times on the same clouds with the same
number of threads (OMP_NUM_THREADS): Open3D point-to-plane ICP and colored ICP (Park 2017) from
identity with the same coarse-to-fine gates as iternet (0.4, 0.2, 0.1, 0.05 m), and FPFH +
RANSAC (5 cm voxels, feature radius 25 cm) with its feature time. Prints times, pose errors and
the ratio of iternet's 7D global alignment time to Open3D's point-to-plane time.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iternet", default="target/release/iternet")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    os.environ["OMP_NUM_THREADS"] = str(a.threads)
    work = tempfile.mkdtemp(prefix="iternet-reg-")
    subprocess.run([a.iternet, "-q", "bench", "register", "--threads", str(a.threads), "--export", work,
                    "--json", os.path.join(work, "ours.json")], check=True)
    ours = {r["method"]: r for r in json.load(open(os.path.join(work, "ours.json")))["results"]}

    import numpy as np
    import open3d as o3d
    src = o3d.io.read_point_cloud(os.path.join(work, "source.ply"))
    tgt = o3d.io.read_point_cloud(os.path.join(work, "target.ply"))
    truth = np.array(json.load(open(os.path.join(work, "truth.json")))["T_target_from_source"])

    def err(T):
        d = np.linalg.inv(truth) @ T
        rot = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
        return rot, 100 * np.linalg.norm(T[:3, 3] - truth[:3, 3])

    rows = []
    t0 = time.time()
    for pc in (src, tgt):
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.05, max_nn=30))
    t_normals = time.time() - t0
    for name, est in [("point-to-plane", o3d.pipelines.registration.TransformationEstimationPointToPlane()),
                      ("colored ICP", o3d.pipelines.registration.TransformationEstimationForColoredICP())]:
        T = np.eye(4)
        t0 = time.time()
        try:
            for gate in (0.4, 0.2, 0.1, 0.05):
                crit = o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=30)
                if name == "colored ICP":
                    r = o3d.pipelines.registration.registration_colored_icp(src, tgt, gate, T, est, crit)
                else:
                    r = o3d.pipelines.registration.registration_icp(src, tgt, gate, T, est, crit)
                T = r.transformation
            secs = time.time() - t0
            rows.append((name, secs, *err(T)))
        except RuntimeError as e:
            rows.append((name, time.time() - t0, float("nan"), float("nan")))
            print(f"{name} failed: {e}")
    # FPFH + RANSAC.
    t0 = time.time()
    s5, t5 = src.voxel_down_sample(0.05), tgt.voxel_down_sample(0.05)
    for pc in (s5, t5):
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.1, max_nn=30))
    fs = o3d.pipelines.registration.compute_fpfh_feature(s5, o3d.geometry.KDTreeSearchParamHybrid(radius=0.25, max_nn=100))
    ft = o3d.pipelines.registration.compute_fpfh_feature(t5, o3d.geometry.KDTreeSearchParamHybrid(radius=0.25, max_nn=100))
    t_feat = time.time() - t0
    t0 = time.time()
    r = o3d.pipelines.registration.registration_ransac_based_on_feature_matching(
        s5, t5, fs, ft, True, 0.075, o3d.pipelines.registration.TransformationEstimationPointToPoint(False), 3,
        [o3d.pipelines.registration.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         o3d.pipelines.registration.CorrespondenceCheckerBasedOnDistance(0.075)],
        o3d.pipelines.registration.RANSACConvergenceCriteria(100000, 0.999))
    rows.append(("FPFH + RANSAC", time.time() - t0, *err(r.transformation)))

    print(f"pair: {len(src.points)} / {len(tgt.points)} points, {a.threads} threads; Open3D normals {t_normals:.2f} s, FPFH features {t_feat:.2f} s")
    for m, r in ours.items():
        if "seconds" in r and "rotation_deg" in r:
            print(f"iternet {m:<16} {r['seconds']:7.2f} s  rot {r['rotation_deg']:.4f}°  trans {100 * r['translation_m']:.3f} cm")
    for name, secs, rot, tr in rows:
        print(f"open3d  {name:<16} {secs:7.2f} s  rot {rot:.4f}°  trans {tr:.3f} cm")
    p2pl = next(r for r in rows if r[0] == "point-to-plane")
    if "7d" in ours and "seconds" in ours["7d"]:
        print(f"ratio iternet 7D time / Open3D point-to-plane time: {ours['7d']['seconds'] / p2pl[1]:.2f} (goal ≤ 1.0)")


if __name__ == "__main__":
    sys.exit(main())
