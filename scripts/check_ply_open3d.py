#!/usr/bin/env python3
"""Check that PLY files written by `iternet` open in Open3D (optional: `pip install open3d`).

Usage: python3 scripts/check_ply_open3d.py A.ply [B.ply ...]
Prints point count, colour range and bounds per file; with two or more files also the median
nearest-neighbour distance from the first to the second (Open3D's KD-tree), as an
independent check of `iternet cloud --pose`.
"""
import sys

import numpy as np
import open3d as o3d


def main(paths):
    clouds = []
    for p in paths:
        pc = o3d.io.read_point_cloud(p)
        n = len(pc.points)
        if n == 0:
            sys.exit(f"{p}: Open3D read no points")
        cols = np.asarray(pc.colors)
        print(f"{p}: {n} points, colours {'yes' if pc.has_colors() else 'no'} "
              f"(range {cols.min():.3f}..{cols.max():.3f}), normals {'yes' if pc.has_normals() else 'no'}, "
              f"bounds {np.asarray(pc.get_min_bound()).round(3)}..{np.asarray(pc.get_max_bound()).round(3)}")
        clouds.append(pc)
    if len(clouds) >= 2:
        d = np.asarray(clouds[0].compute_point_cloud_distance(clouds[1]))
        d = d[d < 0.10]
        print(f"median NN distance {paths[0]} -> {paths[1]} over the overlap (< 10 cm): "
              f"{1000 * np.median(d):.2f} mm ({len(d)} points)")


if __name__ == "__main__":
    main(sys.argv[1:])
