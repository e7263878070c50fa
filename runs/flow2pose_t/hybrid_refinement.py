"""Exploratory (session 16): q's Procrustes pose refined by q's or by run t's passes, on
the validation pairs (data/flow2pose_r/test) and the benchmark's turntable steps
(data/benchmark/sequences). Run from the repository root:
python runs/flow2pose_t/hybrid_refinement.py val|steps"""
import sys
from pathlib import Path

import numpy as np

from scanalign.geometry.transforms import relative_pose, rotation_error_deg
from scanalign.io.dataset import list_scenes
from scanalign.io.pairs import read_pair
from scanalign.io.sequence import read_sequence
from scanalign.register.network import NetworkPoseEstimator
from scanalign.reproject import refine_by_reprojection

q = NetworkPoseEstimator(Path('weights_train/flow2pose.safetensors'))
t = NetworkPoseEstimator(Path('runs/flow2pose_t/best.safetensors'))
def passes(est):
    return lambda a, b: est._forward([(a, b)])[0][0]["procrustes"]
def pairs():
    if sys.argv[1] == 'val':
        for s in list_scenes(Path('data/flow2pose_r'), 'test'):
            p = read_pair(s)
            yield 'val', p.view0, p.view1
    else:
        for folder in sorted(Path('data/benchmark/sequences').iterdir()):
            name = folder.name.rsplit('-', 1)[0]
            if '640' in name:
                continue
            views = read_sequence(folder).views
            for k in range(len(views)):
                yield name, views[k], views[(k + 1) % len(views)]
rows = {}
for name, v0, v1 in pairs():
    R = relative_pose(v0.R, v0.t, v1.R, v1.t)[:3, :3]
    start = q._forward([(v0, v1)])[0][0]["procrustes"]
    e = [rotation_error_deg(refine_by_reprojection(v0, v1, start, passes(est))[:3, :3], R)
         for est in (q, t)]
    rows.setdefault(name, []).append(e)
for name, e in rows.items():
    e = np.array(e)
    q_col, t_col = e[:, 0], e[:, 1]
    print(f"{name:12s} n={len(e)}  q-passes <5: {100 * np.mean(q_col < 5):5.1f} "
          f"<2: {100 * np.mean(q_col < 2):5.1f} med {np.median(q_col):.2f} | "
          f"t-passes <5: {100 * np.mean(t_col < 5):5.1f} <2: {100 * np.mean(t_col < 2):5.1f} "
          f"med {np.median(t_col):.2f}")
