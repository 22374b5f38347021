#!/usr/bin/env python3
"""Pose errors of an `iternet reconstruct` run on Redwood photos against `trajectory.log`.

    redwood_pose_errors.py OUT/poses.json [TRAJECTORY_LOG]

Each view's `T_first_from_view` is compared with trajectory.log's `T_0^-1 T_k` (frame k from
the view's name, e.g. "00004"); prints one line per view: rotation error (degrees) and
translation error (cm). TRAJECTORY_LOG defaults to ../shared/data/rgbd-frames/redwood/.
Needs numpy; a benchmark helper, never a dependency.
"""
import json
import sys

import numpy as np


def read_trajectory(path):
    lines = [l for l in open(path).read().split("\n") if l.strip()]
    poses = {}
    for i in range(0, len(lines) - 4, 5):
        frame = int(lines[i].split()[0])
        poses[frame] = np.array([[float(x) for x in lines[i + k].split()] for k in range(1, 5)])
    return poses


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    traj = sys.argv[2] if len(sys.argv) > 2 else "../shared/data/rgbd-frames/redwood/trajectory.log"
    truth = read_trajectory(traj)
    views = json.load(open(sys.argv[1]))
    def frame(name):
        digits = name[-5:]
        return int(digits) if digits.isdigit() and int(digits) in truth else None

    frames = [frame(v["view"]) for v in views]
    if frames[0] is None:
        sys.exit(f"the first view {views[0]['view']} is not a frame of {traj}")
    first = np.linalg.inv(truth[frames[0]])
    for v, f in zip(views, frames):
        if f is None:
            print(f"{v['view']}: not in {traj}")
            continue
        if v["T_first_from_view"] is None:
            print(f"{v['view']}: unplaced")
            continue
        est = np.array(v["T_first_from_view"])
        d = np.linalg.inv(first @ truth[f]) @ est
        angle = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
        print(f"{v['view']}: {angle:.2f} deg {100 * np.linalg.norm(d[:3, 3]):.1f} cm")


if __name__ == "__main__":
    main()
