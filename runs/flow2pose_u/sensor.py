"""Views within 1 deg of align on the benchmark's sensor sets (data/benchmark/sequences), the refined pose at PASSES passes: python runs/flow2pose_u/sensor.py PASSES [prefix...]"""
import sys
from pathlib import Path
import numpy as np
import scanalign.reproject as rp
from scanalign.evaluate.sequences import evaluate_sequence
from scanalign.evaluate.report import view_errors_deg
passes = int(sys.argv[1])
rp.refine_by_reprojection.__defaults__ = (passes,)
prefixes = sys.argv[2:] or ["8x45-sensor-", "5x72-sensor-", "4x90-sensor-"]
total = 0
for prefix in prefixes:
    evs = [evaluate_sequence(f, Path("weights_train/flow2pose.safetensors"))
           for f in sorted(Path("data/benchmark/sequences").glob(prefix + "0*"))]
    e = view_errors_deg(evs)
    n = int((e < 1).sum()); total += n
    print(prefix, f"{n}/{e.size}", [int((view_errors_deg([v]) < 1).sum()) for v in evs], flush=True)
print("total", total)
