import json

import cv2
import numpy as np

from scanalign.geometry.transforms import make_transform
from scanalign.io.rgbd import read_rgbd_recording
from tests.conftest import intrinsics


def test_recording_is_converted_to_range_depth_and_poses(tmp_path):
    K = intrinsics(32, 24, focal=30)
    (tmp_path / "color").mkdir()
    (tmp_path / "depth").mkdir()
    (tmp_path / "intrinsic.json").write_text(json.dumps(
        {"width": 32, "height": 24, "intrinsic_matrix": K.T.reshape(-1).tolist()}))
    T_world_from_cam = make_transform(np.eye(3), [0.5, 0, 0])
    lines = []
    for i in range(2):
        cv2.imwrite(str(tmp_path / "color" / f"{i:06d}.png"), np.full((24, 32, 3), 90, np.uint8))
        cv2.imwrite(str(tmp_path / "depth" / f"{i:06d}.png"), np.full((24, 32), 1500, np.uint16))
        lines += [f"{i} {i} 2"] + [" ".join(map(str, row)) for row in T_world_from_cam]
    (tmp_path / "trajectory.log").write_text("\n".join(lines) + "\n")
    views = read_rgbd_recording(tmp_path)
    assert len(views) == 2
    v = views[0].vertices()
    assert np.allclose(v[..., 2], 1.5, atol=1e-5)  # z-depth 1500 mm
    assert views[0].depth[0, 0] > 1.5  # range off the axis
    assert np.allclose(views[0].normals[5, 5], [0, 0, -1], atol=1e-4)
    # Camera-to-world in the log -> world-to-camera t = -R^T c.
    assert np.allclose(views[0].t, [-0.5, 0, 0])
