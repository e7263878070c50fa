import json

import cv2
import numpy as np
import pytest

from scanalign.errors import InputError
from scanalign.geometry.transforms import make_transform
from scanalign.io.rgbd import depth_frames, read_rgbd_recording
from tests.conftest import intrinsics


def _recording(folder, names, poses=None):
    """A 32x24 recording whose frame `name` has depth 1000 + its index in `names` (mm)."""
    K = intrinsics(32, 24, focal=30)
    (folder / "color").mkdir()
    (folder / "depth").mkdir()
    (folder / "intrinsic.json").write_text(json.dumps(
        {"width": 32, "height": 24, "intrinsic_matrix": K.T.reshape(-1).tolist()}))
    for i, name in enumerate(names):
        cv2.imwrite(str(folder / "color" / name), np.full((24, 32, 3), 90, np.uint8))
        cv2.imwrite(str(folder / "depth" / name), np.full((24, 32), 1000 + i, np.uint16))
    if poses is not None:
        lines = []
        for i, T in enumerate(poses):
            lines += [f"{i} {i} {len(poses)}"] + [" ".join(map(str, row)) for row in T]
        (folder / "trajectory.log").write_text("\n".join(lines) + "\n")
    return folder


def test_frames_are_ordered_by_number_not_by_text(tmp_path):
    names = [f"{i}.png" for i in range(12)]  # text order: 0, 1, 10, 11, 2, ...
    folder = _recording(tmp_path, names)
    assert [p.name for p in depth_frames(folder)] == names
    views = read_rgbd_recording(folder)
    z = [float(np.median(v.vertices()[..., 2])) for v in views]
    assert np.allclose(z, [1.0 + i / 1000 for i in range(12)], atol=1e-5)


def test_a_scaled_trajectory_pose_is_refused(tmp_path):
    scaled = make_transform(2.0 * np.eye(3), [0, 0, 0])
    folder = _recording(tmp_path, ["0.png", "1.png"], [np.eye(4), scaled])
    with pytest.raises(InputError, match=r"trajectory.log: pose 1 \(line 7\) is not a rigid"):
        read_rgbd_recording(folder)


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


def test_frames_whose_names_differ_are_refused(tmp_path):
    # Colour 2 missing and colour 3 added: paired by position, colour 3 would meet depth 2.
    folder = _recording(tmp_path, ["0.png", "1.png", "2.png"])
    (folder / "color" / "2.png").rename(folder / "color" / "3.png")
    with pytest.raises(InputError, match=r"color/3.png: paired with .*depth/2.png, whose name differs"):
        read_rgbd_recording(folder)


def test_a_folder_named_like_a_frame_is_not_a_frame(tmp_path):
    folder = _recording(tmp_path, ["0.png", "1.png"])
    (folder / "color" / "zz.png").mkdir()
    assert len(read_rgbd_recording(folder)) == 2


def test_a_truncated_jpeg_is_refused(tmp_path):
    folder = _recording(tmp_path, ["0.png", "1.png"])
    ok, jpeg = cv2.imencode(".jpg", np.random.default_rng(0).integers(0, 255, (24, 32), np.uint8))
    (folder / "color" / "1.png").unlink()
    (folder / "color" / "1.jpg").write_bytes(jpeg.tobytes()[: len(jpeg) * 6 // 10])
    with pytest.raises(InputError, match=r"color/1.jpg: JPEG is truncated"):
        read_rgbd_recording(folder)


def test_a_row_major_intrinsic_is_named(tmp_path):
    folder = _recording(tmp_path, ["0.png", "1.png"])
    K = intrinsics(32, 24, focal=30)
    (folder / "intrinsic.json").write_text(json.dumps(
        {"width": 32, "height": 24, "intrinsic_matrix": K.reshape(-1).tolist()}))
    with pytest.raises(InputError, match="intrinsic.json: intrinsic_matrix is in row-major order"):
        read_rgbd_recording(folder)


def test_a_trajectory_that_is_not_text_is_refused(tmp_path):
    folder = _recording(tmp_path, ["0.png", "1.png"], [np.eye(4), np.eye(4)])
    (folder / "trajectory.log").write_bytes(bytes(range(128, 256)))
    with pytest.raises(InputError, match="trajectory.log: not a text file"):
        read_rgbd_recording(folder)


def test_a_damaged_trajectory_line_is_named_by_its_line_in_the_file(tmp_path):
    folder = _recording(tmp_path, ["0.png", "1.png"], [np.eye(4), np.eye(4)])
    lines = (folder / "trajectory.log").read_text().splitlines()
    lines[2] = "0 1 x 0"   # the second row of frame 0's matrix
    (folder / "trajectory.log").write_text("\n" + "\n".join(lines) + "\n")   # and a blank first line
    with pytest.raises(InputError, match=r"trajectory.log: line 4: non-numeric pose row"):
        read_rgbd_recording(folder)


def test_trajectory_metadata_lines_are_not_read_as_frame_numbers(tmp_path):
    # Writers fill them differently: Redwood's "0 0 1", "0 0 2", ... is read in file order.
    first = make_transform(np.eye(3), [0.1, 0, 0])
    folder = _recording(tmp_path, ["0.png", "1.png"], [first, np.eye(4)])
    text = (folder / "trajectory.log").read_text().replace("0 0 2", "0 0 1", 1).replace("1 1 2", "0 0 2", 1)
    (folder / "trajectory.log").write_text(text)
    views = read_rgbd_recording(folder)
    assert np.allclose(views[0].t, [-0.1, 0, 0]) and np.allclose(views[1].t, 0)


def test_two_trajectories_are_refused(tmp_path):
    folder = _recording(tmp_path, ["0.png", "1.png"], [np.eye(4), np.eye(4)])
    (folder / "other.log").write_text((folder / "trajectory.log").read_text())
    with pytest.raises(InputError, match=r"holds 2 trajectory .log files \(other.log, trajectory.log\)"):
        read_rgbd_recording(folder)


def test_a_missing_colour_frame_is_named(tmp_path):
    folder = _recording(tmp_path, ["0.png", "1.png", "2.png"])
    (folder / "color" / "1.png").unlink()
    with pytest.raises(InputError, match=r"2 colour images but 3 depth images; .*depth/1.png has no partner"):
        read_rgbd_recording(folder)


def test_a_recording_without_its_colour_folder_is_named_so(tmp_path):
    from scanalign.io.rgbd import read_scans

    folder = _recording(tmp_path, ["0.png", "1.png"])
    for frame in (folder / "color").iterdir():
        frame.unlink()
    (folder / "color").rmdir()
    with pytest.raises(InputError, match="has depth/ but no color/: an RGB-D recording needs both"):
        read_scans(folder)
