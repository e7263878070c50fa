"""Exploratory (session 17): pass trajectories of the refined pose (q's Procrustes first pose, up to 5 passes on the refinement weights, $SCANALIGN_REFINE_WEIGHTS to override), on the validation pairs or the clean benchmark steps. Run from the repository root: python runs/flow2pose_u/passes.py val|steps out.json; then analyse.py out.json"""
import json, sys
from pathlib import Path
import numpy as np
from scanalign.geometry.transforms import relative_pose, rotation_error_deg, rotation_angle_deg, invert
from scanalign.io.dataset import list_scenes
from scanalign.io.pairs import read_pair
from scanalign.io.sequence import read_sequence
from scanalign.register.network import NetworkPoseEstimator
from scanalign.reproject import reproject_view, restrict_to, pixels_needed

est = NetworkPoseEstimator(Path('weights_train/flow2pose.safetensors'))
print(est.refine_path, flush=True)
def one(a, b, model):
    return est._forward([(a, b)], model=model)[0][0]["procrustes"]
def pairs():
    if sys.argv[1] == 'val':
        for s in list_scenes(Path('data/flow2pose_r'), 'test'):
            p = read_pair(s)
            yield 'val', p.view0, p.view1
    else:
        for folder in sorted(Path('data/benchmark/sequences').iterdir()):
            if "640" in folder.name or "sensor" in folder.name or not folder.is_dir():
                continue
            views = read_sequence(folder).views
            for k in range(len(views)):
                yield folder.name, views[k], views[(k + 1) % len(views)]
rows = []
for name, v0, v1 in pairs():
    R = relative_pose(v0.R, v0.t, v1.R, v1.t)[:3, :3]
    T = est._forward([(v0, v1)])[0][0]["procrustes"]
    errs, res, stop = [rotation_error_deg(T[:3, :3], R)], [], None
    needed = pixels_needed(v0, v1)
    for k in range(5):
        seen = reproject_view(v1, invert(T), v0.K, v0.shape)
        if seen.mask.sum() < needed:
            stop = f"seen{k}"; break
        if k == 0:
            r = one(v0, seen, est.refine_model)
        else:
            cut = restrict_to(v0, seen.mask)
            if cut.mask.sum() < needed:
                stop = f"cut{k}"; break
            r = one(cut, seen, est.refine_model)
        T = T @ r
        res.append(rotation_angle_deg(r[:3, :3])); errs.append(rotation_error_deg(T[:3, :3], R))
    rows.append({"name": name, "errs": errs, "res": res, "stop": stop})
    if len(rows) % 50 == 0: print(len(rows), flush=True)
json.dump(rows, open(sys.argv[2], "w"))
