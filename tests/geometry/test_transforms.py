import numpy as np
import torch

from scanalign.geometry import torch_ops
from scanalign.geometry.transforms import (
    apply,
    axis_angle_to_matrix,
    euler_to_matrix,
    invert,
    is_rigid,
    make_transform,
    matrix_to_euler,
    random_rotation,
    relative_pose,
    rotation_angle_deg,
    rotation_error_deg,
)


def test_euler_round_trip_over_random_rotations():
    rng = np.random.default_rng(1)
    for _ in range(200):
        R = random_rotation(rng)
        angles = matrix_to_euler(R)
        assert np.allclose(euler_to_matrix(angles), R, atol=1e-9)


def test_euler_order_is_rx_ry_rz():
    theta, rho, phi = 0.3, -0.2, 0.5
    R = euler_to_matrix(np.array([theta, rho, phi]))
    expected = (axis_angle_to_matrix([1, 0, 0], theta) @ axis_angle_to_matrix([0, 1, 0], rho)
                @ axis_angle_to_matrix([0, 0, 1], phi))
    assert np.allclose(R, expected)


def test_torch_euler_matches_numpy():
    angles = np.array([[0.3, -0.2, 0.5], [1.0, 0.4, -2.0]])
    R = torch_ops.euler_to_matrix(torch.tensor(angles))
    for i in range(2):
        assert np.allclose(R[i].numpy(), euler_to_matrix(angles[i]))


def test_relative_pose_from_two_extrinsics_recovers_known_transform():
    rng = np.random.default_rng(2)
    R0, t0 = random_rotation(rng), rng.normal(size=3)
    T_1_from_0 = make_transform(random_rotation(rng), rng.normal(size=3))
    T_cam0_from_world = make_transform(R0, t0)
    T_cam1_from_world = T_1_from_0 @ T_cam0_from_world
    T = relative_pose(R0, t0, T_cam1_from_world[:3, :3], T_cam1_from_world[:3, 3])
    assert np.allclose(T, T_1_from_0)
    world = rng.normal(size=(10, 3))
    v0, v1 = apply(T_cam0_from_world, world), apply(T_cam1_from_world, world)
    assert np.allclose(apply(T, v0), v1)


def test_invert_composes_to_identity():
    rng = np.random.default_rng(3)
    T = make_transform(random_rotation(rng), rng.normal(size=3))
    assert np.allclose(invert(T) @ T, np.eye(4))


def test_rotation_angle_of_known_rotations():
    for deg in (0.0, 1e-4, 10.0, 90.0, 179.9):
        R = axis_angle_to_matrix([1, 2, 3], np.radians(deg))
        assert np.isclose(rotation_angle_deg(R), deg, atol=1e-6)
        assert np.isclose(torch_ops.rotation_angle(torch.tensor(R)[None]).item(), np.radians(deg),
                          atol=1e-6)
    assert np.isclose(rotation_error_deg(np.eye(3), axis_angle_to_matrix([0, 0, 1], 0.2)),
                      np.degrees(0.2))


def test_warp_by_known_flow_reproduces_shifted_image():
    image = torch.rand(1, 1, 12, 16, dtype=torch.float64)
    flow = torch.zeros(1, 2, 12, 16, dtype=torch.float64)
    flow[:, 0] = 3.0  # view-0 pixel x reads view 1 at x + 3
    flow[:, 1] = -2.0
    warped, valid = torch_ops.warp(image, flow)
    assert torch.allclose(warped[0, 0, 2:, :-3], image[0, 0, :-2, 3:])
    assert valid[0, 0, 2:, :-3].all() and not valid[0, 0, :, -3:].any()


def test_warp_keeps_invalid_pixels_out():
    image = torch.ones(1, 1, 8, 8)
    mask = torch.ones(1, 1, 8, 8)
    mask[..., 4] = 0
    image[..., 4] = 100.0
    flow = torch.full((1, 2, 8, 8), 0.5)
    warped, valid = torch_ops.warp(image, flow, mask)
    assert warped.max() <= 1.0 + 1e-6
    assert not valid[0, 0, :, 3].any() and not valid[0, 0, :, 4].any()


def test_channel_norm_is_the_length_over_channels_with_zero_gradient_at_zero():
    x = torch.tensor([[[[3.0, 0.0]], [[4.0, 0.0]]]], requires_grad=True)  # (1, 2, 1, 2)
    lengths = torch_ops.channel_norm(x)
    assert lengths.shape == (1, 1, 1, 2)
    assert torch.allclose(lengths, torch.tensor([[[[5.0, 0.0]]]]))
    lengths.sum().backward()
    assert torch.allclose(x.grad[0, :, 0, 0], torch.tensor([0.6, 0.8]))
    assert torch.equal(x.grad[0, :, 0, 1], torch.zeros(2))  # no NaN from the zero vector


def test_a_rigid_transform_is_known_at_the_precision_a_report_keeps():
    from scanalign.io.pointcloud import rounded

    rng = np.random.default_rng(0)
    for _ in range(20):
        far = make_transform(random_rotation(rng), rng.normal(size=3) * 1e6)
        assert is_rigid(rounded(far))   # 10 digits of 1e6 leave the rotation 1e-3 apart
    scaled = make_transform(2.0 * np.eye(3), np.zeros(3))
    assert not is_rigid(scaled)
    projective = np.eye(4)
    projective[3, 0] = 0.5
    assert not is_rigid(projective)
