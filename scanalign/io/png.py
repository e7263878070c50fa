"""PNG reading and writing with explicit bit depth, channel count and channel order."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from scanalign.errors import InputError
from scanalign.io.atomic import write_bytes
from scanalign.io.files import read_image


def read_png(path: Path, dtype: type, channels: int | tuple[int, ...]) -> np.ndarray:
    """Read a PNG and check its depth and channels; colour comes back in R, G, B order.

    channels: the allowed channel counts (1 -> (H, W), 3 -> (H, W, 3)).
    """
    path = Path(path)
    data = read_image(path, cv2.IMREAD_UNCHANGED)
    if data is None:
        raise InputError(f"{path}: not a readable PNG")
    if data.dtype != dtype:
        bits = {np.uint8: 8, np.uint16: 16}[dtype]
        raise InputError(f"{path}: expected a {bits}-bit PNG, got {data.dtype.itemsize * 8}-bit")
    allowed = (channels,) if isinstance(channels, int) else channels
    got = 1 if data.ndim == 2 else data.shape[2]
    if got not in allowed:
        raise InputError(f"{path}: expected {' or '.join(map(str, allowed))} channel(s), got {got}")
    if got >= 3:
        data = cv2.cvtColor(data, cv2.COLOR_BGRA2RGB if got == 4 else cv2.COLOR_BGR2RGB)
    return data


def write_png(path: Path, data: np.ndarray) -> None:
    """Write (H, W) or (H, W, 3) R, G, B uint8/uint16 data atomically."""
    if data.ndim == 3:
        data = cv2.cvtColor(data, cv2.COLOR_RGB2BGR)
    ok, encoded = cv2.imencode(".png", data)
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    write_bytes(Path(path), encoded.tobytes())
