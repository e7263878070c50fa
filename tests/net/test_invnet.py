import pytest
import torch

from scanalign.net.config import InvNetConfig
from scanalign.net.invnet import InvNet
from tests.net.helpers import pair_inputs

SMALL = InvNetConfig(image_channels=(8, 8, 12, 16), normal_channels=(8, 8, 12, 16),
                     vertex_channels=(8, 8, 12, 16), max_displacement=2,
                     estimator_channels=(16, 8), upsampler_channels=8)


class TestInvNet:
    @pytest.mark.parametrize("size", [(37, 45), (32, 40), (17, 23)])
    def test_output_shapes_for_any_input_size(self, size):
        torch.manual_seed(0)
        net = InvNet(SMALL)
        out = net(**pair_inputs(2, *size))
        assert out.flow.shape == (2, 2, *size)
        assert out.strides == (16, 8, 4, 2, 1)
        padded = [-(-n // 16) * 16 for n in size]
        for flow, stride in zip(out.flows, out.strides, strict=True):
            assert flow.shape == (2, 2, padded[0] // stride, padded[1] // stride)
        assert torch.equal(out.flow, out.flows[-1][..., : size[0], : size[1]])

    def test_default_architecture_size(self):
        net = InvNet()
        count = sum(p.numel() for p in net.parameters())
        assert 1.5e6 < count < 1.8e6
        out = net(**pair_inputs(1, 32, 40))
        assert out.strides == (32, 16, 8, 4, 2, 1) and out.flow.shape == (1, 2, 32, 40)

    def test_geometry_under_the_masks_changes_nothing(self):
        torch.manual_seed(0)
        net = InvNet(SMALL)
        inputs = pair_inputs(1, 32, 40)
        other = dict(inputs)
        for name in ("normals0", "vertices0", "normals1", "vertices1"):
            mask = inputs["mask" + name[-1]]
            other[name] = torch.where(mask > 0, inputs[name], torch.randn_like(inputs[name]))
        assert torch.equal(net(**inputs).flow, net(**other).flow)

    def test_gradients_reach_every_parameter(self):
        torch.manual_seed(0)
        net = InvNet(SMALL)
        out = net(**pair_inputs(1, 32, 40))
        sum(f.square().mean() for f in out.flows).backward()
        assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())

    def test_mismatched_inputs_are_named(self):
        inputs = pair_inputs(1, 32, 40)
        inputs["normals1"] = inputs["normals1"][:, :2]
        with pytest.raises(ValueError, match=r"normals1 must be \(B, 3, H, W\).*\(1, 2, 32, 40\)"):
            InvNet(SMALL)(**inputs)

    def test_both_directions_equal_the_pair_and_its_swap(self):
        torch.manual_seed(0)
        net = InvNet(SMALL).eval()
        inputs = pair_inputs(2, 32, 40)
        swapped = {name[:-1] + str(1 - int(name[-1])): x for name, x in inputs.items()}
        with torch.no_grad():
            both = net(**inputs, both_directions=True)
            forward, backward = net(**inputs).flow, net(**swapped).flow
        assert both.flow.shape == (4, 2, 32, 40)
        assert torch.allclose(both.flow[:2], forward, atol=1e-5)
        assert torch.allclose(both.flow[2:], backward, atol=1e-5)
        assert not torch.allclose(forward, backward, atol=1e-3)
