"""Hyperparameters of the network, as small frozen dataclasses (stored with the weights)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class InvNetConfig:
    """INV-Net: three feature pyramids, cost volumes, coarse-to-fine flow, guided upsampling.

    Pyramid level l (1-based) has stride 2**l; `*_channels[l - 1]` is its width.
    The flow is estimated from the coarsest level down to `finest_level` (stride
    2**finest_level), then upsampled by learned convex steps of 2 to full resolution.
    """

    image_channels: tuple[int, ...] = (16, 32, 48, 64, 80)
    normal_channels: tuple[int, ...] = (16, 24, 32, 48, 64)
    vertex_channels: tuple[int, ...] = (16, 24, 32, 48, 64)
    max_displacement: int = 4
    estimator_channels: tuple[int, ...] = (72, 64, 48, 32)
    finest_level: int = 2
    upsampler_channels: int = 32
    flow_scale: float = 20.0

    def __post_init__(self):
        widths = {len(self.image_channels), len(self.normal_channels), len(self.vertex_channels)}
        if len(widths) != 1:
            raise ValueError(f"pyramids need the same number of levels, got {self}")
        if not 1 <= self.finest_level < self.levels:
            raise ValueError(f"finest_level must be in [1, {self.levels - 1}],"
                             f" got {self.finest_level}")

    @property
    def levels(self) -> int:
        return len(self.image_channels)

    @property
    def stride(self) -> int:
        """Input sizes are padded to a multiple of this (the coarsest level's stride)."""
        return 2**self.levels


@dataclass(frozen=True)
class PoseNetConfig:
    """Pose heads (1, 2, 3 Step regressors) and the closed-form Procrustes pose.

    `procrustes_iterations` robust re-weightings (Cauchy on the residual) follow the
    first weighted solve; `fb_sigma` (pixels) scales the forward-backward weights.
    Only `channels` and `hidden` shape the weights; the rest are inference settings.
    """

    channels: tuple[int, ...] = (16, 32, 48, 64, 96)
    hidden: int = 128
    procrustes_iterations: int = 3
    fb_sigma: float = 1.5

    def __post_init__(self):
        if not self.channels or self.hidden < 1 or self.procrustes_iterations < 0:
            raise ValueError(f"invalid pose head config {self}")


def config_to_dict(flow: InvNetConfig, pose: PoseNetConfig) -> dict:
    """Both configs as plain JSON-able dicts: {"flow": {...}, "pose": {...}}."""
    return {"flow": asdict(flow), "pose": asdict(pose)}


def config_from_dict(data: dict) -> tuple[InvNetConfig, PoseNetConfig]:
    """Inverse of `config_to_dict` (lists become tuples); raises on unknown fields."""
    def tuples(d: dict) -> dict:
        return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}

    return InvNetConfig(**tuples(data["flow"])), PoseNetConfig(**tuples(data["pose"]))
