#!/usr/bin/env python3
"""Where the demo's fused cloud is wrong (README "Set-up", issue #10's fused accuracy).

Reads an `iternet demo` output (scene.ply, poses.json, dataset/) and compares the fused cloud
with the renderer's ground-truth surface samples (gt_points.ply, moved into the first camera):

- the distance distribution (mean = the demo's "accuracy", median, percentiles, the mean
  without the worst points) and its breakdown by view, by distance from the first camera and
  by predicted label;
- the accuracy after the best single scale about the first camera (how much is metric scale);
- the labels of the fused points against the nearest ground-truth point within 10 cm (point
  accuracy and mIoU over the classes present), as fused and after a projective vote in which
  every point takes the majority label of the placed views whose fused depth sees it.

    iternet demo --out demo
    python3 scripts/demo_fused_error.py demo

Needs numpy, scipy and pillow.
"""
import glob
import json
import os
import sys

import numpy as np
from PIL import Image
from scipy.spatial import cKDTree

from plyio import read_ply

TAU = 0.1
VISIBILITY = 0.05  # a view sees a point when its fused depth there is within 5 %
LABELS = 41  # NYU-40 ids and 0 = void (DESIGN §1)


def xyz(v):
    return np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64)


def label_scores(pred, gt_labels, dist, nearest):
    near = dist <= TAU
    g, p = gt_labels[nearest[near]], pred[near].astype(int)
    keep = g > 0
    g, p = g[keep], p[keep]
    ious = [((g == c) & (p == c)).sum() / ((g == c) | (p == c)).sum() for c in np.unique(g)]
    return len(g), 100 * (g == p).mean(), 100 * np.mean(ious), len(ious)


def main(out):
    cloud = read_ply(os.path.join(out, "scene.ply"))
    points = xyz(cloud)
    scene = sorted(glob.glob(os.path.join(out, "dataset", "scenes", "*")))[0]
    gt = read_ply(os.path.join(scene, "gt_points.ply"))
    cameras = sorted(glob.glob(os.path.join(scene, "views", "*", "camera.json")))
    first = json.load(open(cameras[0]))
    world_from_first = np.array(first["T_world_from_camera"], dtype=np.float64)
    gt_first = (np.linalg.inv(world_from_first) @ np.c_[xyz(gt), np.ones(len(gt))].T).T[:, :3]
    tree = cKDTree(gt_first)
    dist, nearest = tree.query(points)

    print(f"{len(points)} fused points: accuracy (mean) {100 * dist.mean():.2f} cm, median "
          f"{100 * np.median(dist):.2f} cm, precision at {TAU} m {100 * (dist <= TAU).mean():.1f} %")
    print("percentiles: " + ", ".join(f"p{q} {100 * np.percentile(dist, q):.1f} cm"
                                      for q in (50, 75, 90, 95, 99)))
    worst = np.sort(dist)[::-1]
    for share in (0.01, 0.05, 0.10, 0.20):
        k = int(share * len(dist))
        print(f"  without the worst {100 * share:.0f} %: {100 * worst[k:].mean():.2f} cm")
    if "view" in cloud.dtype.names:
        for v in np.unique(cloud["view"]):
            m = cloud["view"] == v
            print(f"view {v}: {m.sum()} points, mean {100 * dist[m].mean():.2f} cm, "
                  f"precision {100 * (dist[m] <= TAU).mean():.1f} %")
    distance = np.linalg.norm(points, axis=1)
    for lo, hi in ((0, 1.5), (1.5, 2.5), (2.5, 3.5), (3.5, 5), (5, np.inf)):
        m = (distance >= lo) & (distance < hi)
        if m.any():
            print(f"{lo}–{hi} m from the first camera: {100 * m.mean():.1f} % of the points, mean "
                  f"{100 * dist[m].mean():.2f} cm, {100 * dist[m].sum() / dist.sum():.1f} % of the error")
    labels = cloud["label"].astype(int)
    for c in sorted(np.unique(labels), key=lambda c: -dist[labels == c].sum())[:8]:
        m = labels == c
        print(f"label {c}: {100 * m.mean():.1f} % of the points, mean {100 * dist[m].mean():.2f} cm, "
              f"{100 * dist[m].sum() / dist.sum():.1f} % of the error")
    best = min((tree.query(points * s)[0].mean(), s) for s in np.arange(0.90, 1.101, 0.01))
    print(f"best single scale about the first camera: ×{best[1]:.2f} → {100 * best[0]:.2f} cm")

    gt_labels = gt["label"].astype(int)
    n, acc, miou, classes = label_scores(labels, gt_labels, dist, nearest)
    print(f"labels as fused: {n} points within {TAU} m of the truth, accuracy {acc:.2f} %, "
          f"mIoU {miou:.2f} % over {classes} classes")
    votes = np.zeros((len(points), LABELS))
    votes[np.arange(len(points)), labels] = 0.5  # a tie keeps the point's own label
    poses = json.load(open(os.path.join(out, "poses.json")))
    k = first["intrinsics"]
    for i, pose in enumerate(poses):
        if pose.get("T_first_from_view") is None:
            continue
        depth_png = glob.glob(os.path.join(out, "views", f"{i:02d}_*_depth_fused.png"))
        label_png = sorted(glob.glob(os.path.join(out, "views", f"{i:02d}_*_labels_k*.png")))
        label_png = [p for p in label_png if not p.endswith("_color.png")]
        if not depth_png or not label_png:
            continue
        depth = np.array(Image.open(depth_png[0])).astype(np.float64) / 1000
        view_labels = np.array(Image.open(label_png[-1])).astype(int)
        h, w = depth.shape
        s = w / k["width"]
        q = (np.linalg.inv(np.array(pose["T_first_from_view"])) @ np.c_[points, np.ones(len(points))].T).T
        z = q[:, 2]
        front = z > 0.05
        zs = np.where(front, z, 1.0)
        u = np.round((q[:, 0] / zs * k["fx"] + k["cx"] + 0.5) * s - 0.5).astype(int)
        v = np.round((q[:, 1] / zs * k["fy"] + k["cy"] + 0.5) * s - 0.5).astype(int)
        inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        seen = np.zeros(len(points), bool)
        d = depth[v[inside], u[inside]]
        seen[inside] = (d > 0) & (np.abs(d - z[inside]) <= VISIBILITY * z[inside])
        lu = np.clip(((u + 0.5) / s).astype(int), 0, view_labels.shape[1] - 1)
        lv = np.clip(((v + 0.5) / s).astype(int), 0, view_labels.shape[0] - 1)
        np.add.at(votes, (np.nonzero(seen)[0], view_labels[lv[seen], lu[seen]]), 1.0)
    voted = votes.argmax(1)
    n, acc, miou, classes = label_scores(voted, gt_labels, dist, nearest)
    print(f"labels after the views' vote ({100 * (voted != labels).mean():.1f} % changed): "
          f"accuracy {acc:.2f} %, mIoU {miou:.2f} % over {classes} classes")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
