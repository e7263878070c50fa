"""Pair scenes -> network tensors, the same crop and normalisation as `align` uses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset, get_worker_info

from scanalign.errors import InputError
from scanalign.geometry.transforms import relative_pose, rotation_angle_deg
from scanalign.io.dataset import list_scenes
from scanalign.io.pairs import read_pair
from scanalign.io.views import read_view_meta
from scanalign.preprocess import flow_to_network, prepare_pair
from scanalign.scan import FlowField, PairScene
from scanalign.train.reprojected import reprojected_pair

NETWORK_INPUTS = ("image0", "image1", "normals0", "normals1", "vertices0", "vertices1",
                  "mask0", "mask1")


def network_inputs(batch: dict, device: torch.device) -> dict[str, torch.Tensor]:
    """The eight input maps of Flow2PoseNet.forward from a sample batch."""
    return {key: batch[key].to(device) for key in NETWORK_INPUTS}


def _flow_tensors(field: FlowField | None, crop, shape):
    """(2, h, w) flow in network pixels and (1, h, w) validity; zeros when absent."""
    if field is None:
        return np.zeros((2, *shape), np.float32), np.zeros((1, *shape), np.float32)
    flow, valid = flow_to_network(field.flow, field.valid, crop)
    return flow.transpose(2, 0, 1), valid[None].astype(np.float32)


def pair_to_sample(pair: PairScene, size: tuple[int, int]) -> dict[str, torch.Tensor]:
    """One training sample at network size (width, height) = `size`.

    Keys (h, w = size[1], size[0]): image0/1 (1, h, w), normals0/1, vertices0/1 (3, h, w)
    (vertices in the unit cube), mask0/1 (1, h, w); flow01/flow10 (2, h, w) sparse ground
    truth with valid01/valid10 (1, h, w); dense_flow01 + dense_valid01; R_gt (3, 3) and
    t_gt (3,): the pose T_1_from_0 in normalised space.
    """
    v0, v1 = pair.view0, pair.view1
    if not (v0.has_pose and v1.has_pose):
        raise InputError("pair scene lacks R/t ground truth in its data JSON")
    if pair.flow01 is None:
        # Without it the flow and alignment losses of the sample would silently be 0.
        raise InputError("pair scene lacks its ground-truth flow (flow0.png)")
    net = prepare_pair(v0, v1, size)
    T_norm = net.normalisation.pose_to_normalised(relative_pose(v0.R, v0.t, v1.R, v1.t))
    shape = (size[1], size[0])
    flow01, valid01 = _flow_tensors(pair.flow01, net.crop, shape)
    flow10, valid10 = _flow_tensors(pair.flow10, net.crop, shape)
    dense01, dense_valid01 = _flow_tensors(pair.flowdense01, net.crop, shape)
    arrays = {
        "image0": net.image[0], "image1": net.image[1],
        "normals0": net.normals[0], "normals1": net.normals[1],
        "vertices0": net.vertices[0], "vertices1": net.vertices[1],
        "mask0": net.mask[0], "mask1": net.mask[1],
        "flow01": flow01, "valid01": valid01 * net.mask[0],
        "flow10": flow10, "valid10": valid10 * net.mask[1],
        "dense_flow01": dense01, "dense_valid01": dense_valid01 * net.mask[0],
        "R_gt": T_norm[:3, :3].astype(np.float32), "t_gt": T_norm[:3, 3].astype(np.float32),
    }
    return {key: torch.from_numpy(np.ascontiguousarray(value)) for key, value in arrays.items()}


def swapped(pair: PairScene) -> PairScene:
    """The same scene seen from view 1 to view 0."""
    return PairScene(pair.view1, pair.view0, pair.flow10, pair.flow01, pair.flowdense10,
                     pair.flowdense01)


class PairDataset(Dataset):
    """The pair scenes of one split of a dataset folder, as network samples.

    With `swap_views`, indices n .. 2n - 1 are the scenes with their views swapped, which
    doubles the pairs and balances the direction of rotation. With a
    `reprojected_fraction`, that share of the samples (drawn per index from `seed`, so
    the same every epoch and on resume) become reprojected pairs (train/reprojected.py);
    their step angle stays the scene's for the curriculum.
    """

    def __init__(self, root: Path, split: str, size: tuple[int, int], limit: int | None = None,
                 swap_views: bool = False, reprojected_fraction: float = 0.0, seed: int = 0):
        self.scenes = list_scenes(Path(root), split)[:limit]
        if not self.scenes:
            raise InputError(f"{Path(root) / split}: holds no pair scenes (00000/, 00001/, ...)")
        self.size = size
        self.swap_views = swap_views
        self.reprojected_fraction, self.seed = reprojected_fraction, seed

    def __len__(self) -> int:
        return len(self.scenes) * (2 if self.swap_views else 1)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        scene_index = index % len(self.scenes)
        pair = read_pair(self.scenes[scene_index])
        if index >= len(self.scenes):
            if pair.flow10 is None:  # pair_to_sample would name the swapped pair's flow0.png
                raise InputError(f"{self.scenes[scene_index]}: pair scene lacks its ground-truth "
                                 "flow flow1.png, which its swapped sample needs")
            pair = swapped(pair)
        try:
            if self.reprojected_fraction > 0:
                # Seeds must be non-negative here; the same draw for any seed >= 0.
                rng = np.random.default_rng((self.seed % 2 ** 32, index))
                if rng.random() < self.reprojected_fraction:
                    # One ray-casting thread in a loader worker: the others train.
                    threads = 1 if get_worker_info() is not None else 0
                    pair = reprojected_pair(pair, rng, threads=threads)
            sample = pair_to_sample(pair, self.size)
        except InputError as err:
            raise InputError(f"{self.scenes[scene_index]}: {err}") from None
        sample["index"] = torch.tensor(index)
        return sample

    def step_angles_deg(self) -> np.ndarray:
        """(len(self),) the rotation between the two views of each sample, in degrees,
        from the ground-truth poses of the data JSONs (a swapped pair has the same)."""
        angles = np.array([scene_step_angle_deg(folder) for folder in self.scenes])
        return np.tile(angles, 2 if self.swap_views else 1)


def scene_step_angle_deg(folder: Path) -> float:
    """Rotation angle (degrees) of T_1_from_0 of a pair scene; InputError without R, t."""
    metas = [read_view_meta(folder, k) for k in (0, 1)]
    if not all("R" in meta for meta in metas):
        raise InputError(f"{folder}: pair scene lacks R/t ground truth in its data JSON")
    R01 = metas[1]["R"] @ metas[0]["R"].T
    return rotation_angle_deg(R01)
