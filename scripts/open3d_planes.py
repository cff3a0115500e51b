#!/usr/bin/env python3
"""Plane extraction with Open3D's segment_plane on corpus clouds, scored like the Rust bench.

Usage: open3d_planes.py FILE.txt...   (files written by the segmentation bench's --open3d
option: one point per line, `x y z truth_plane`, truth_plane -1 when the point is not on a
true plane). Planes are extracted as the planner does: repeatedly the largest plane
(distance 3 cm, 3-point RANSAC, 1000 iterations), its inliers removed, up to 16 planes or
until a plane has fewer than 1 % of the points. A true plane with at least 300 points counts
as found when half of its points are inliers of one extracted plane whose normal is within
5 degrees of the truth's (the truth normal is fitted to its points).
"""
import sys
import time

import numpy as np
import open3d as o3d


def truth_normal(p):
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    return vt[2]


def run(path):
    data = np.loadtxt(path)
    pts, truth = data[:, :3], data[:, 3].astype(int)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    remaining = np.arange(len(pts))
    planes = []
    t0 = time.perf_counter()
    while len(planes) < 16 and len(remaining) >= max(40, 0.01 * len(pts)):
        sub = pcd.select_by_index(remaining.tolist())
        model, inl = sub.segment_plane(distance_threshold=0.03, ransac_n=3, num_iterations=1000)
        if len(inl) < max(40, 0.01 * len(pts)):
            break
        idx = remaining[np.asarray(inl)]
        planes.append((np.asarray(model[:3]) / np.linalg.norm(model[:3]), idx))
        mask = np.ones(len(remaining), bool)
        mask[np.asarray(inl)] = False
        remaining = remaining[mask]
    dt = (time.perf_counter() - t0) * 1e3
    seen = found = 0
    for t in sorted(set(truth[truth >= 0])):
        members = np.nonzero(truth == t)[0]
        if len(members) < 300:
            continue
        seen += 1
        n = truth_normal(pts[members])
        mset = set(members.tolist())
        ok = any(
            abs(np.dot(pn, n)) >= np.cos(np.radians(5.0))
            and 2 * len(mset.intersection(idx.tolist())) >= len(members)
            for pn, idx in planes
        )
        found += ok
    print(f"open3d {path.split('/')[-1]:<28} points {len(pts):>7} planes {len(planes):>2} "
          f"plane recall {found}/{seen} time {dt:.0f} ms")
    return found, seen


def main():
    tf = ts = 0
    for p in sys.argv[1:]:
        f, s = run(p)
        tf, ts = tf + f, ts + s
    print(f"open3d ALL plane recall {tf}/{ts} = {tf / max(ts, 1):.3f} (open3d {o3d.__version__})")


if __name__ == "__main__":
    main()
