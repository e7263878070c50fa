"""A contact sheet of pair scenes: per row image 0, image 1, depth 0, normals 0, sparse
and dense flow 0->1 colour-coded, so a dataset can be checked by eye.

Run: python -m scanalign.synth.contact_sheet DATASET/train out.png [--pairs 6]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from scanalign.errors import InputError
from scanalign.io.outputs import check_output_paths, check_suffixes, input_files
from scanalign.io.pairs import read_pair
from scanalign.io.png import write_png
from scanalign.scan import FlowField, PairScene

COLUMNS = ("image 0", "image 1", "depth 0", "normals 0", "flow 0->1", "dense flow 0->1")


def flow_colours(field: FlowField, max_magnitude: float) -> np.ndarray:
    """(H, W, 2) flow -> (H, W, 3) uint8 RGB: hue = direction, brightness = magnitude."""
    fx, fy = field.flow[..., 0], field.flow[..., 1]
    hsv = np.zeros((*fx.shape, 3), np.uint8)
    hsv[..., 0] = ((np.degrees(np.arctan2(fy, fx)) % 360) / 2).astype(np.uint8)
    hsv[..., 1] = 255
    hsv[..., 2] = np.clip(np.hypot(fx, fy) / max(max_magnitude, 1e-6) * 255, 0, 255)
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    rgb[~field.valid] = 0
    return rgb


def depth_colours(depth: np.ndarray) -> np.ndarray:
    """(H, W) range -> (H, W, 3) uint8 RGB, near = bright; black where no data."""
    mask = depth > 0
    out = np.zeros((*depth.shape, 3), np.uint8)
    if mask.any():
        lo, hi = depth[mask].min(), depth[mask].max()
        gray = np.uint8(255 - np.clip((depth - lo) / max(hi - lo, 1e-9), 0, 1) * 215)
        out = cv2.cvtColor(cv2.applyColorMap(gray, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)
        out[~mask] = 0
    return out


def pair_row(pair: PairScene) -> np.ndarray:
    """One row of tiles (H, 6 W, 3) uint8 RGB for a pair scene."""
    v0, v1 = pair.view0, pair.view1
    normals = np.clip((v0.normals * [1, 1, -1] + 1) * 127.5, 0, 255).astype(np.uint8)
    normals[~v0.mask] = 0
    dense = pair.flowdense01 or pair.flow01
    scale = float(np.abs(dense.flow[dense.valid]).max()) if dense.valid.any() else 1.0
    tiles = [np.repeat(v0.image[..., None], 3, 2), np.repeat(v1.image[..., None], 3, 2),
             depth_colours(v0.depth), normals, flow_colours(pair.flow01, scale),
             flow_colours(dense, scale)]
    return np.concatenate(tiles, axis=1)


def contact_sheet(folders: list[Path]) -> np.ndarray:
    """(rows H + header, 6 W, 3) uint8 RGB sheet of the pair scenes in `folders`."""
    rows = [pair_row(read_pair(folder)) for folder in folders]
    sheet = np.concatenate(rows, axis=0)
    width = sheet.shape[1] // len(COLUMNS)
    header = np.full((18, sheet.shape[1], 3), 255, np.uint8)
    for k, name in enumerate(COLUMNS):
        cv2.putText(header, name, (k * width + 4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    return np.concatenate([header, sheet], axis=0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("split_folder", type=Path, help="a split folder of pair scenes")
    parser.add_argument("out", type=Path, help="PNG to write")
    parser.add_argument("--pairs", type=int, default=6)
    parser.add_argument("--first", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        written = write_contact_sheet(args.split_folder, args.out, args.first, args.pairs)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} ({written} pairs)")
    return 0


def write_contact_sheet(split_folder: Path, out: Path, first: int, count: int) -> int:
    """The sheet of pair scenes first .. first + count - 1 of `split_folder`, written to
    `out` (a PNG that is no input); returns how many pairs it shows."""
    check_suffixes({"contact sheet": (out, ".png")})
    check_output_paths([out], input_files(split_folder))
    if not split_folder.is_dir():
        raise InputError(f"{split_folder}: is not a folder of pair scenes")
    folders = sorted(p for p in split_folder.iterdir() if p.is_dir() and p.name.isdigit())
    start = max(first, 0)
    folders = folders[start:start + max(count, 0)]
    if not folders:
        raise InputError(f"{split_folder}: no pair scenes to show")
    write_png(out, contact_sheet(folders))
    return len(folders)


if __name__ == "__main__":
    sys.exit(main())
