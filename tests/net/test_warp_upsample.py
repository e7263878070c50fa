import torch

from scanalign.geometry.torch_ops import warp
from scanalign.net.padding import InputPadder
from scanalign.net.upsample import GuidedUpsampler


class TestWarp:
    def test_a_known_flow_reproduces_the_shifted_image(self):
        image1 = torch.rand(1, 1, 32, 40)
        flow = torch.zeros(1, 2, 32, 40)
        flow[:, 0], flow[:, 1] = 3.0, -2.0  # x + F = (x + 3, y - 2)
        warped, valid = warp(image1, flow)
        assert torch.allclose(warped[0, 0, 2:, :-3], image1[0, 0, :-2, 3:], atol=1e-5)
        assert valid[0, 0, 2:, :-3].all() and not valid[0, 0, :2].any()

    def test_half_pixel_flow_averages_neighbours(self):
        image1 = torch.rand(1, 1, 8, 8)
        flow = torch.zeros(1, 2, 8, 8)
        flow[:, 0] = 0.5
        warped, _ = warp(image1, flow)
        expected = 0.5 * (image1[..., :-1] + image1[..., 1:])
        assert torch.allclose(warped[..., :-1], expected, atol=1e-5)


class TestGuidedUpsampler:
    def test_constant_flow_doubles_for_any_guide(self):
        torch.manual_seed(0)
        up = GuidedUpsampler(guide_channels=5, hidden=8)
        flow = torch.tensor([1.5, -0.25]).view(1, 2, 1, 1).expand(2, 2, 6, 7)
        fine = up(flow, torch.randn(2, 5, 6, 7))
        assert fine.shape == (2, 2, 12, 14)
        assert torch.allclose(fine, 2 * flow[:, :, :1, :1].expand(2, 2, 12, 14), atol=1e-5)

    def test_equal_weights_on_a_ramp_give_the_parent_value(self):
        up = GuidedUpsampler(guide_channels=1, hidden=4)
        torch.nn.init.zeros_(up.mask[-1].weight)
        torch.nn.init.zeros_(up.mask[-1].bias)
        flow = torch.arange(12.0).view(1, 1, 3, 4).repeat(1, 2, 1, 1)
        fine = up(flow, torch.zeros(1, 1, 3, 4))
        # Equal weights (1/9) on a linear ramp: the 3x3 mean is the parent's own value, x 2.
        assert torch.allclose(fine[0, 0, 2:4, 2:4], torch.full((2, 2), 2 * 5.0), atol=1e-5)


class TestInputPadder:
    def test_pads_to_the_stride_and_crops_back(self):
        padder = InputPadder(37, 45, 32)
        x = torch.rand(1, 3, 37, 45)
        padded = padder.pad(x)
        assert padded.shape == (1, 3, 64, 64)
        assert torch.equal(padder.unpad(padded), x)
