"""Pair scenes on disk (FORMAT.md): two views plus flow0/flow1 (and flowdense0/1) PNGs."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scanalign.errors import InputError
from scanalign.io.png import read_png, write_png
from scanalign.io.views import (
    decode_scaled,
    encode_scaled,
    encoding_range,
    read_view,
    read_view_meta,
    write_view,
)
from scanalign.scan import FlowField, PairScene, View

_RANGE_KEYS = ("minFlowX", "maxFlowX", "minFlowY", "maxFlowY")


def decode_flow(raw: np.ndarray, value_range, mask: np.ndarray) -> FlowField:
    """raw: (H, W, 3) uint16 R, G, B = (flowX, flowY, 0). Valid where mask and (R, G) != 0."""
    lox, hix, loy, hiy = value_range
    flow = np.stack([decode_scaled(raw[..., 0], lox, hix), decode_scaled(raw[..., 1], loy, hiy)], -1)
    valid = mask & ((raw[..., 0] != 0) | (raw[..., 1] != 0))
    flow[~valid] = 0.0
    return FlowField(flow=flow, valid=valid, value_range=tuple(value_range))


def flow_encoding_range(field: FlowField) -> tuple[float, float, float, float]:
    """The field's own range if it still covers the data with raw (R, G) != 0, else a new one."""
    vx, vy = field.flow[field.valid, 0], field.flow[field.valid, 1]
    if vx.size == 0:
        return (-1.0, 1.0, -1.0, 1.0)
    if field.value_range is not None:
        lox, hix, loy, hiy = field.value_range
        rx, ry = encode_scaled(vx, lox, hix), encode_scaled(vy, loy, hiy)
        inside = vx.min() >= lox and vx.max() <= hix and vy.min() >= loy and vy.max() <= hiy
        if inside and ((rx != 0) | (ry != 0)).all():
            return tuple(field.value_range)
    return (*encoding_range(vx), *encoding_range(vy))


def encode_flow(field: FlowField, value_range) -> np.ndarray:
    """FlowField -> (H, W, 3) uint16 R, G, B, zero where invalid."""
    lox, hix, loy, hiy = value_range
    raw = np.zeros((*field.valid.shape, 3), np.uint16)
    raw[..., 0] = encode_scaled(field.flow[..., 0], lox, hix)
    raw[..., 1] = encode_scaled(field.flow[..., 1], loy, hiy)
    raw[~field.valid] = 0
    return raw


def _read_flow(folder: Path, name: str, meta: dict, view: View) -> FlowField | None:
    path = folder / name
    if not path.is_file():
        return None
    missing = [key for key in _RANGE_KEYS if key not in meta]
    if missing:
        raise InputError(f"{path}: its data JSON lacks {', '.join(missing)}")
    raw = read_png(path, np.uint16, 3)
    if raw.shape[:2] != view.shape:
        raise InputError(f"{path}: size {raw.shape[1]}x{raw.shape[0]} differs from its view's")
    return decode_flow(raw, tuple(meta[key] for key in _RANGE_KEYS), view.mask)


def read_pair(folder: Path, dense: bool = True) -> PairScene:
    """Read a pair scene folder: views 0 and 1 and whichever flows are present."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder")
    views = [read_view(folder, k) for k in (0, 1)]
    if views[0].shape != views[1].shape:
        raise InputError(f"{folder}: views 0 and 1 have different sizes")
    metas = [read_view_meta(folder, k) for k in (0, 1)]
    flows = [_read_flow(folder, f"flow{k}.png", metas[k], views[k]) for k in (0, 1)]
    dense_flows = [None, None]
    if dense:
        dense_flows = [_read_flow(folder, f"flowdense{k}.png", metas[k], views[k]) for k in (0, 1)]
    return PairScene(views[0], views[1], flows[0], flows[1], dense_flows[0], dense_flows[1])


def write_pair(folder: Path, pair: PairScene) -> None:
    """Write a pair scene into an existing folder. The flow ranges cover the sparse and
    the dense flow of a view, which share one data JSON."""
    folder = Path(folder)
    for k, view, sparse, dense in (
        (0, pair.view0, pair.flow01, pair.flowdense01),
        (1, pair.view1, pair.flow10, pair.flowdense10),
    ):
        extra = {}
        fields = [f for f in (sparse, dense) if f is not None]
        if fields:
            value_range = _joint_range(fields)
            extra = dict(zip(_RANGE_KEYS, value_range))
            if sparse is not None:
                write_png(folder / f"flow{k}.png", encode_flow(sparse, value_range))
            if dense is not None:
                write_png(folder / f"flowdense{k}.png", encode_flow(dense, value_range))
        write_view(folder, k, view, extra)


def _joint_range(fields: list[FlowField]):
    if len(fields) == 1:
        return flow_encoding_range(fields[0])
    ranges = np.array([flow_encoding_range(f) for f in fields])
    if fields[0].value_range is not None and all(
        f.value_range == fields[0].value_range for f in fields
    ) and all(tuple(r) == fields[0].value_range for r in ranges):
        return fields[0].value_range
    return (ranges[:, 0].min(), ranges[:, 1].max(), ranges[:, 2].min(), ranges[:, 3].max())
