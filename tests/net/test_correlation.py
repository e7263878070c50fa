import torch

from scanalign.net.correlation import cost_volume, cost_volume_reference, normalise


class TestCostVolume:
    def test_equals_the_naive_reference(self):
        g = torch.Generator().manual_seed(0)
        f0, f1 = torch.randn(2, 5, 6, 7, generator=g), torch.randn(2, 5, 6, 7, generator=g)
        fast = cost_volume(f0, f1, 2)
        assert fast.shape == (2, 25, 6, 7)
        assert torch.allclose(fast, cost_volume_reference(f0, f1, 2), atol=1e-6)

    def test_gradients_equal_the_naive_reference(self):
        g = torch.Generator().manual_seed(1)
        inputs = [torch.randn(2, 4, 5, 9, generator=g, dtype=torch.float64, requires_grad=True)
                  for _ in range(2)]
        weights = torch.randn(2, 9, 5, 9, generator=g, dtype=torch.float64)
        grads = []
        for volume in (cost_volume, cost_volume_reference):
            (volume(*inputs, 1) * weights).sum().backward()
            grads.append([x.grad.clone() for x in inputs])
            for x in inputs:
                x.grad = None
        for fast, naive in zip(*grads, strict=True):
            assert torch.allclose(fast, naive, atol=1e-10)

    def test_a_shifted_copy_peaks_at_its_shift_with_cosine_one(self):
        f1 = torch.randn(1, 8, 12, 12)
        f0 = torch.roll(f1, shifts=(-1, 2), dims=(2, 3))  # f0(x, y) = f1(x - 2, y + 1)
        costs = cost_volume(f0, f1, 3)
        k = (1 + 3) * 7 + (-2 + 3)  # dy = +1, dx = -2
        interior = costs[0, :, 4:-4, 4:-4]
        assert torch.allclose(interior[k], torch.tensor(1.0), atol=1e-5)
        assert (interior.argmax(0) == k).all()

    def test_scale_of_the_features_does_not_matter(self):
        f0, f1 = torch.randn(1, 4, 5, 5), torch.randn(1, 4, 5, 5)
        assert torch.allclose(cost_volume(f0, f1, 1), cost_volume(1e-3 * f0, 7 * f1, 1),
                              atol=1e-5)


class TestNormalise:
    def test_equals_unit_length_of_the_centred_features(self):
        feat = torch.randn(2, 6, 5, 7, generator=torch.Generator().manual_seed(1))
        centred = feat - feat.mean((2, 3), keepdim=True)
        assert torch.allclose(normalise(feat), torch.nn.functional.normalize(centred, dim=1),
                              atol=1e-6)

    def test_a_constant_map_stays_zero_without_nan(self):
        out = normalise(torch.full((1, 3, 4, 4), 2.5))
        assert torch.equal(out, torch.zeros_like(out))
