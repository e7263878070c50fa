import torch

from scanalign.net.nconv import NConv2d
from scanalign.net.pyramid import FeaturePyramid


def masked_pair(seed: int = 0):
    """Random (2, 3, 32, 40) data, a random mask, and the data changed under the mask."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(2, 3, 32, 40, generator=g)
    mask = (torch.rand(2, 1, 32, 40, generator=g) > 0.4).float()
    other = torch.where(mask > 0, x, 1e3 * torch.randn(x.shape, generator=g))
    return x, other, mask


class TestNConv2d:
    def test_data_under_the_mask_changes_nothing(self):
        torch.manual_seed(0)
        layer = NConv2d(3, 8, stride=2)
        x, other, mask = masked_pair()
        y, conf = layer(x, mask)
        y_other, conf_other = layer(other, mask)
        assert torch.equal(y, y_other) and torch.equal(conf, conf_other)

    def test_constant_signal_is_reproduced_where_any_input_is_valid(self):
        torch.manual_seed(0)
        layer = NConv2d(3, 4)
        _, _, mask = masked_pair()
        y, conf = layer(torch.full((2, 3, 32, 40), 2.5), mask)
        reached = conf > 0
        # A weighted average of equal values is that value (the bias starts at 0).
        assert torch.allclose(y[reached], torch.tensor(2.5), atol=1e-5)
        assert torch.allclose(y[~reached], torch.tensor(0.0))

    def test_confidence_is_one_inside_full_data_and_zero_without_data(self):
        layer = NConv2d(1, 2)
        mask = torch.zeros(1, 1, 9, 9)
        mask[..., :, :5] = 1
        _, conf = layer(torch.randn(1, 1, 9, 9), mask)
        assert torch.allclose(conf[..., 1:-1, 1:4], torch.tensor(1.0))
        assert torch.equal(conf[..., :, 6:], torch.zeros_like(conf[..., :, 6:]))
        assert (conf >= 0).all() and (conf <= 1 + 1e-6).all()


class TestMaskedPyramid:
    def test_no_feature_at_any_level_sees_masked_data(self):
        torch.manual_seed(0)
        pyramid = FeaturePyramid(3, (8, 12, 16), masked=True)
        x, other, mask = masked_pair(1)
        for a, b in zip(pyramid(x, mask), pyramid(other, mask), strict=True):
            assert torch.equal(a, b)

    def test_levels_have_the_strides_and_widths(self):
        pyramid = FeaturePyramid(1, (8, 12, 16), masked=False)
        shapes = [f.shape for f in pyramid(torch.rand(2, 1, 32, 40))]
        assert shapes == [(2, 8, 16, 20), (2, 12, 8, 10), (2, 16, 4, 5)]
