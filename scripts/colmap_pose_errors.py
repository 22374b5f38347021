#!/usr/bin/env python3
"""Pose errors of a COLMAP sparse model against ground truth (scripts/bench_colmap.sh).

    colmap_pose_errors.py IMAGES_TXT GT_JSON

GT_JSON: {"names": [...], "T_world_from_camera": [4x4, ...]} in view order; the first view
defines the frame (as `iternet eval registration` does). COLMAP's model has no metric scale:
the scale is fitted to the ground-truth camera positions (least squares), which favours it.
Unregistered views count as failures (180 deg / inf). Prints one JSON object.
Pure Python (no numpy): a benchmark helper, never a dependency.
"""
import json
import math
import sys


def quat_to_rot(w, x, y, z):
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(len(b))) for j in range(len(b[0]))] for i in range(len(a))]


def transpose(a):
    return [list(r) for r in zip(*a)]


def inverse(t):
    r = [row[:3] for row in t[:3]]
    p = [t[0][3], t[1][3], t[2][3]]
    rt = transpose(r)
    q = [-sum(rt[i][k] * p[k] for k in range(3)) for i in range(3)]
    return [rt[0] + [q[0]], rt[1] + [q[1]], rt[2] + [q[2]], [0.0, 0.0, 0.0, 1.0]]


def rot_angle_deg(r):
    c = (r[0][0] + r[1][1] + r[2][2] - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def main():
    images_txt, gt_json = sys.argv[1], sys.argv[2]
    gt = json.load(open(gt_json))
    names = gt["names"]
    world_from_cam = gt["T_world_from_camera"]
    est = {}  # name -> T_world_from_camera (COLMAP's arbitrary frame and scale)
    try:
        lines = [l for l in open(images_txt) if not l.startswith("#")]
    except FileNotFoundError:
        lines = []
    for i in range(0, len(lines), 2):
        f = lines[i].split()
        if len(f) < 10:
            continue
        qw, qx, qy, qz, tx, ty, tz = map(float, f[1:8])
        r = quat_to_rot(qw, qx, qy, qz)
        cam_from_world = [r[0] + [tx], r[1] + [ty], r[2] + [tz], [0.0, 0.0, 0.0, 1.0]]
        est[f[9]] = inverse(cam_from_world)
    views = []
    first = names[0]
    if first in est:
        # Relative poses T_first_from_view, estimated and true.
        rel_est = {n: matmul(inverse(est[first]), est[n]) for n in names if n in est}
        rel_gt = {n: matmul(inverse(world_from_cam[0]), world_from_cam[i]) for i, n in enumerate(names)}
        # Least-squares scale of the estimated translations onto the true ones.
        num = den = 0.0
        for n, t in rel_est.items():
            for k in range(3):
                num += t[k][3] * rel_gt[n][k][3]
                den += t[k][3] * t[k][3]
        scale = num / den if den > 1e-12 else 1.0
        for n in names[1:]:
            if n not in rel_est:
                views.append({"view": n, "rot_deg": 180.0, "trans_m": None})
                continue
            e, g = rel_est[n], rel_gt[n]
            dr = matmul(transpose([row[:3] for row in e[:3]]), [row[:3] for row in g[:3]])
            dt = math.sqrt(sum((scale * e[k][3] - g[k][3]) ** 2 for k in range(3)))
            views.append({"view": n, "rot_deg": rot_angle_deg(dr), "trans_m": dt})
    else:
        scale = None
        views = [{"view": n, "rot_deg": 180.0, "trans_m": None} for n in names[1:]]
    ok = sum(1 for v in views if v["trans_m"] is not None and v["rot_deg"] < 5 and v["trans_m"] < 0.1)
    print(json.dumps({"registered": len(est), "views": views, "success": ok, "scale": scale}))


if __name__ == "__main__":
    main()
