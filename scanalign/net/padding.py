"""Pad inputs to a multiple of the pyramid's stride and undo it (bottom/right only)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


class InputPadder:
    """Pads (B, C, H, W) maps on the bottom and right to (Hp, Wp), multiples of `stride`.

    Padding only at the far sides keeps pixel coordinates (and so flows) unchanged.
    """

    def __init__(self, height: int, width: int, stride: int):
        self.height, self.width = height, width
        self.padded_height = -(-height // stride) * stride
        self.padded_width = -(-width // stride) * stride

    def pad(self, x: torch.Tensor, mode: str = "constant") -> torch.Tensor:
        """(B, C, H, W) -> (B, C, Hp, Wp); 'constant' pads zeros, 'replicate' the edge."""
        pads = (0, self.padded_width - self.width, 0, self.padded_height - self.height)
        return F.pad(x, pads, mode=mode)

    def unpad(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, Hp, Wp) -> (B, C, H, W)."""
        return x[..., : self.height, : self.width]
