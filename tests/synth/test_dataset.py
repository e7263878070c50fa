"""Datasets on disk: byte-exact reproduction, worker and shard independence, resume,
manifest, refusal of foreign folders."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from scanalign.errors import InputError
from scanalign.io.pairs import read_pair
from scanalign.synth.dataset import render_dataset
from scanalign.synth.objects import LIBRARY
from scanalign.synth.render import Realism
from scanalign.synth.sampling import PairOptions

OPTIONS = PairOptions(width=48, height=40, light="mixed")
SENSOR = Realism(depth_noise=0.01, grazing_deg=70, dropout=0.05)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference")
    render_dataset(out, "train", 4, OPTIONS, seed=3, workers=1)
    return out


def test_scenes_are_complete_pair_folders(reference):
    scenes = sorted(p.name for p in (reference / "train").iterdir())
    assert scenes == ["00000", "00001", "00002", "00003"]
    pair = read_pair(reference / "train" / "00002")
    assert pair.flow01 is not None and pair.flowdense10 is not None
    scene = json.loads((reference / "train" / "00002" / "scene.json").read_text())
    assert scene["index"] == 2 and scene["light_mode"] in ("consistent", "inconsistent")


def test_same_seed_gives_the_same_bytes_with_any_workers_and_shards(reference, tmp_path):
    render_dataset(tmp_path / "a", "train", 4, OPTIONS, seed=3, workers=1)
    render_dataset(tmp_path / "b", "train", 4, OPTIONS, seed=3, workers=2)
    for shard in ((0, 2), (1, 2)):
        render_dataset(tmp_path / "c", "train", 4, OPTIONS, seed=3, shard=shard)
    expected = _files(reference)
    for name in ("a", "b", "c"):
        assert _files(tmp_path / name) == expected, name


def test_other_seed_other_scenes(reference, tmp_path):
    render_dataset(tmp_path, "train", 1, OPTIONS, seed=4)
    assert (tmp_path / "train/00000/image0.png").read_bytes() != \
        (reference / "train/00000/image0.png").read_bytes()


def test_manifest_records_the_run_and_disjoint_objects(reference, tmp_path):
    manifest = json.loads((reference / "dataset.json").read_text())
    entry = manifest["splits"]["train"]
    assert entry["seed"] == 3 and entry["count"] == 4 and entry["size"] == [48, 40]
    assert entry["light"] == "mixed" and entry["angle_range_deg"] == [10.0, 60.0]
    assert manifest["generator"] == "scanalign.synth" and "generator_version" in manifest
    train = {s.name for s in LIBRARY["train"]}
    test = {s.name for s in LIBRARY["test"]}
    assert set(manifest["objects"]["train"]) == train and not train & test
    assert len(train) + len(test) >= 30 and len(test) >= 8


def test_resume_skips_finished_scenes_and_replaces_partial_ones(tmp_path):
    render_dataset(tmp_path, "test", 3, OPTIONS, seed=1)
    before = _files(tmp_path)
    (tmp_path / "test/00001/image0.png").unlink()
    for name in ("image1.png", "data0.json"):
        (tmp_path / "test/00001" / name).unlink()
    (tmp_path / "test/00001").rename(tmp_path / "test/.00001.partial")
    with pytest.raises(InputError, match="--resume"):
        render_dataset(tmp_path, "test", 3, OPTIONS, seed=1)
    assert render_dataset(tmp_path, "test", 3, OPTIONS, seed=1, resume=True) == 1
    assert _files(tmp_path) == before


def test_refuses_foreign_folders_and_changed_settings(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="no dataset.json"):
        render_dataset(tmp_path, "train", 1, OPTIONS)
    render_dataset(tmp_path / "ds", "train", 1, OPTIONS, seed=0)
    with pytest.raises(InputError, match="seed"):
        render_dataset(tmp_path / "ds", "train", 1, OPTIONS, seed=1, resume=True)
    with pytest.raises(InputError, match="count"):
        render_dataset(tmp_path / "ds", "train", 0, OPTIONS)


def test_a_split_can_grow_with_resume(tmp_path):
    render_dataset(tmp_path, "train", 2, OPTIONS, seed=5)
    first = (tmp_path / "train/00001/flow0.png").read_bytes()
    assert render_dataset(tmp_path, "train", 3, OPTIONS, seed=5, resume=True) == 1
    assert (tmp_path / "train/00001/flow0.png").read_bytes() == first
    manifest = json.loads((tmp_path / "dataset.json").read_text())
    assert manifest["splits"]["train"]["count"] == 3


def test_sensor_fraction_gives_faults_to_some_scenes_and_leaves_the_others_exact(reference, tmp_path):
    render_dataset(tmp_path, "train", 4, OPTIONS, seed=3, realism=SENSOR, sensor_fraction=0.5)
    faulty = {scene: json.loads((tmp_path / "train" / scene / "scene.json").read_text())["sensor"]
              for scene in ("00000", "00001", "00002", "00003")}
    assert 0 < sum(faulty.values()) < 4
    for scene, is_faulty in faulty.items():
        if not is_faulty:
            assert _files(tmp_path / "train" / scene) == _files(reference / "train" / scene)
            continue
        pair = read_pair(tmp_path / "train" / scene)
        exact = read_pair(reference / "train" / scene)
        kept = pair.view0.mask & exact.view0.mask
        assert pair.view0.mask.sum() < exact.view0.mask.sum()
        # Normals come from the faulty depth, as a sensor's would: not the exact ones.
        cosine = np.sum(pair.view0.normals[kept] * exact.view0.normals[kept], axis=1)
        assert np.median(np.degrees(np.arccos(np.clip(cosine, -1, 1)))) > 2.0
    manifest = json.loads((tmp_path / "dataset.json").read_text())
    assert manifest["splits"]["train"]["sensor_fraction"] == 0.5


def test_sensor_fraction_outside_0_to_1_is_refused(tmp_path):
    with pytest.raises(InputError, match="sensor fraction"):
        render_dataset(tmp_path, "train", 1, OPTIONS, sensor_fraction=1.5)


def test_a_sensor_fraction_split_is_the_same_with_any_workers_and_refuses_another_fraction(tmp_path):
    render_dataset(tmp_path / "a", "train", 4, OPTIONS, seed=3, realism=SENSOR, sensor_fraction=0.5)
    render_dataset(tmp_path / "b", "train", 4, OPTIONS, seed=3, realism=SENSOR, sensor_fraction=0.5,
                   workers=2)
    assert _files(tmp_path / "a") == _files(tmp_path / "b")
    with pytest.raises(InputError, match="sensor_fraction"):
        render_dataset(tmp_path / "a", "train", 5, OPTIONS, seed=3, realism=SENSOR,
                       sensor_fraction=0.25, resume=True)


@pytest.mark.parametrize("realism, fraction", [(Realism(), 0.5), (SENSOR, 0.0)])
def test_a_split_without_faults_is_recorded_as_exact_however_asked_for(reference, tmp_path,
                                                                      realism, fraction):
    render_dataset(tmp_path, "train", 4, OPTIONS, seed=3, realism=realism, sensor_fraction=fraction)
    assert _files(tmp_path) == _files(reference)
