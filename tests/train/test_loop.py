import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from scanalign.cli.main import app
from scanalign.errors import InputError
from scanalign.net.flow2pose import Flow2PoseNet
from scanalign.net.weights import load_weights, save_weights
from scanalign.train.loop import Trainer, curriculum, train
from scanalign.train.sampler import batch_indices
from tests.train.conftest import tiny_config


def _losses(run):
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return {r["step"]: r["total"] for r in records if "total" in r}


def test_a_few_steps_reduce_the_loss(tiny_dataset, tmp_path):
    # One scene and its swapped twin make every batch the same two samples: overfitting
    # them must lower the loss.
    run = train(tiny_config(tiny_dataset, tmp_path / "run", steps=30, batch_size=2, lr=2e-3,
                            warmup_steps=1, train_pairs=1))
    losses = _losses(run)
    first = sum(losses[s] for s in range(1, 4)) / 3
    last = sum(losses[s] for s in range(28, 31)) / 3
    assert last < 0.9 * first, (first, last)
    model = load_weights(run / "last.safetensors")
    assert sum(p.numel() for p in model.parameters()) > 0


class _Killed(Exception):
    pass


def _kill_at(step):
    def progress(stage, done, total, status):
        if done == step:
            raise _Killed()
    return progress


def test_killed_run_resumes_exactly(tiny_dataset, tmp_path):
    straight = train(tiny_config(tiny_dataset, tmp_path / "straight", steps=8))
    cfg = tiny_config(tiny_dataset, tmp_path / "killed", steps=8)
    with pytest.raises(_Killed):
        train(cfg, progress=_kill_at(5))
    # The checkpoint of step 4 survives the kill; step 5 is trained again.
    assert torch.load(cfg.out / "last.pt", weights_only=True)["step"] == 4
    with open(cfg.out / "metrics.jsonl", "a") as log:  # a crash in the middle of a write
        log.write('{"step": 6, "tot')
    resumed = train(tiny_config(tiny_dataset, tmp_path / "killed", steps=8, resume=True))
    assert sorted(_losses(resumed)) == list(range(1, 9))
    assert _losses(resumed) == _losses(straight)
    a, b = load_file(straight / "last.safetensors"), load_file(resumed / "last.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_second_run_into_the_same_folder_is_refused(tiny_dataset, tmp_path):
    train(tiny_config(tiny_dataset, tmp_path / "run", steps=1))
    with pytest.raises(InputError, match="previous run"):
        train(tiny_config(tiny_dataset, tmp_path / "run", steps=1))


def test_a_run_stopped_before_its_first_checkpoint_is_refused_not_deleted(tiny_dataset, tmp_path):
    cfg = tiny_config(tiny_dataset, tmp_path / "run", steps=3, checkpoint_minutes=1e3)
    with pytest.raises(_Killed):
        train(cfg, progress=_kill_at(2))
    assert not (cfg.out / "last.pt").exists() and (cfg.out / "metrics.jsonl").exists()
    log = (cfg.out / "metrics.jsonl").read_bytes()
    # A kill (not Ctrl-C, which checkpoints) left a log but nothing to resume from.
    with pytest.raises(InputError, match="metrics.jsonl: an earlier run's, without its checkpoint"):
        Trainer(cfg)
    assert (cfg.out / "metrics.jsonl").read_bytes() == log
    with pytest.raises(InputError, match="no checkpoint to resume from"):
        train(tiny_config(tiny_dataset, tmp_path / "other", steps=1, resume=True))


def test_init_starts_from_given_weights(tiny_dataset, tmp_path):
    first = train(tiny_config(tiny_dataset, tmp_path / "first", steps=3))
    # lr 0: one step leaves the weights as they were loaded.
    tuned = train(tiny_config(tiny_dataset, tmp_path / "tuned", steps=1, lr=0.0,
                              init=first / "last.safetensors"))
    start, end = load_file(first / "last.safetensors"), load_file(tuned / "last.safetensors")
    assert start.keys() == end.keys()
    assert all(torch.equal(start[k], end[k]) for k in start)
    scratch = load_file(train(tiny_config(tiny_dataset, tmp_path / "scratch", steps=1,
                                          lr=0.0)) / "last.safetensors")
    assert not all(torch.equal(start[k], scratch[k]) for k in start)


def test_init_from_another_architecture_is_refused(tiny_dataset, tmp_path):
    other = tmp_path / "other.safetensors"
    save_weights(Flow2PoseNet(), other, {})
    with pytest.raises(InputError, match="other.safetensors"):
        train(tiny_config(tiny_dataset, tmp_path / "run", steps=1, init=other))


def test_batches_depend_only_on_the_step():
    assert batch_indices(7, 10, 4, seed=3) == batch_indices(7, 10, 4, seed=3)
    assert batch_indices(7, 10, 4, seed=3) != batch_indices(8, 10, 4, seed=3)
    batch = batch_indices(2, 10, 4, seed=3)
    assert len(set(batch)) == 4 and all(0 <= i < 10 for i in batch)
    ranks = batch_indices(2, 10, 4, 3, 0, 2) + batch_indices(2, 10, 4, 3, 1, 2)
    assert sorted(ranks) == sorted(batch)


def test_curriculum_starts_with_small_steps_and_widens_to_all(tmp_path):
    angles = np.array([80.0, 12.0, 45.0, 25.0, 95.0, 60.0, 15.0, 33.0])
    cfg = tiny_config(tmp_path, tmp_path / "run", steps=100, batch_size=2,
                      curriculum_start_deg=30.0, curriculum_fraction=0.5)
    order, pool = curriculum(angles, cfg)
    assert [angles[i] for i in order] == sorted(angles)
    assert pool(0) == 3  # 12, 15 and 25 degrees
    assert pool(25) == 6  # limit 62.5 degrees: up to 60
    assert pool(50) == pool(99) == 8
    off = dataclasses.replace(cfg, curriculum_start_deg=None)
    assert curriculum(angles, off)[1](0) == 8


def test_train_cli_refuses_an_empty_dataset(tmp_path):
    (tmp_path / "data" / "train").mkdir(parents=True)
    result = CliRunner().invoke(app, ["train", "--data", str(tmp_path / "data"), "--out",
                                      str(tmp_path / "run"), "--no-render"])
    assert result.exit_code == 2
    assert "holds no pair scenes" in result.output and str(tmp_path / "data" / "train") in result.output


def test_train_cli_refuses_a_malformed_scene(tiny_dataset, tmp_path):
    import shutil
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    (data / "train" / "00000" / "depth0.png").write_bytes(b"broken")
    result = CliRunner().invoke(app, ["train", "--data", str(data), "--out", str(tmp_path / "run"),
                                      "--steps", "2", "--batch-size", "4", "--size", "64x48",
                                      "--workers", "0"])
    assert result.exit_code == 2
    assert "00000" in result.output and "depth0.png" in result.output


@pytest.mark.parametrize(("option", "value", "message"), [
    ("--lr", "-1", "--lr -1.0: must be a positive number"),
    ("--lr", "nan", "--lr nan: must be a positive number"),
    ("--val-every", "0", "--val-every 0: must be at least 1"),
    ("--val-pairs", "0", "--val-pairs 0: must be at least 1"),
    ("--train-pairs", "0", "--train-pairs 0: must be at least 1"),
    ("--workers", "-1", "--workers -1: must be 0 or more"),
    ("--threads", "-1", "--threads -1: must be 0 or more"),
    ("--device", "tpu", "--device tpu: expected one of auto, cpu, cuda"),
    ("--device", "cuda:1", "--device cuda:1: expected one of auto, cpu, cuda"),
    ("--size", "16x16", "--size 16x16: the network needs at least 32 pixels each way"),
    ("--checkpoint-minutes", "-2", "--checkpoint-minutes -2.0: must be 0"),
    ("--reprojected-fraction", "1.5", "--reprojected-fraction 1.5: must be in [0, 1]"),
])
def test_train_cli_refuses_bad_option_values(option, value, message, tiny_dataset, tmp_path):
    result = CliRunner().invoke(app, ["train", "--data", str(tiny_dataset), "--out",
                                      str(tmp_path / "run"), "--no-render", option, value])
    assert result.exit_code == 2 and message in result.output, result.output
    assert len(result.output.splitlines()) == 1 and not (tmp_path / "run").exists()


def test_train_cli_refuses_a_file_as_run_folder(tiny_dataset, tmp_path):
    (tmp_path / "run").write_text("notes")
    result = CliRunner().invoke(app, ["train", "--data", str(tiny_dataset), "--out",
                                      str(tmp_path / "run"), "--no-render"])
    assert result.exit_code == 2 and "is a file, not a run folder" in result.output
    assert (tmp_path / "run").read_text() == "notes"


def test_two_process_gloo_training_runs(tiny_dataset, tmp_path):
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           "-m", "scanalign", "train", "--data", str(tiny_dataset), "--out", str(run),
           "--steps", "2", "--batch-size", "2", "--size", "64x48", "--workers", "0",
           "--threads", "1", "--val-every", "1000"]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert torch.load(run / "last.pt", weights_only=True)["step"] == 2
    assert 1 in _losses(run)
    assert (run / "last.safetensors").is_file()


def test_a_scene_without_flow_is_refused(tiny_dataset, tmp_path):
    import shutil

    from scanalign.train.data import PairDataset
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    (data / "train" / "00001" / "flow0.png").unlink()
    with pytest.raises(InputError, match="00001.*flow0.png"):
        PairDataset(data, "train", (64, 48))[1]


def test_a_frozen_flow_trains_only_the_pose_heads(tiny_dataset, tmp_path):
    first = train(tiny_config(tiny_dataset, tmp_path / "first", steps=2))
    frozen = train(tiny_config(tiny_dataset, tmp_path / "frozen", steps=3, lr=2e-3, warmup_steps=1,
                               init=first / "last.safetensors", freeze_flow=True))
    start, end = load_file(first / "last.safetensors"), load_file(frozen / "last.safetensors")
    flow = [k for k in start if k.startswith("flow_net.")]
    pose = [k for k in start if not k.startswith("flow_net.")]
    assert flow and pose
    assert all(torch.equal(start[k], end[k]) for k in flow)
    assert not all(torch.equal(start[k], end[k]) for k in pose)


def test_a_frozen_flow_needs_weights_to_start_from(tiny_dataset, tmp_path):
    with pytest.raises(InputError, match="--init"):
        train(tiny_config(tiny_dataset, tmp_path / "run", steps=1, freeze_flow=True))


def test_the_log_records_the_learning_rate_each_step_used(tiny_dataset, tmp_path):
    from scanalign.train.loop import learning_rate_factor

    cfg = tiny_config(tiny_dataset, tmp_path / "run", steps=3, warmup_steps=2)
    records = [json.loads(line) for line in (train(cfg) / "metrics.jsonl").read_text().splitlines()]
    lrs = {r["step"]: r["lr"] for r in records if "lr" in r}
    assert lrs == {s: pytest.approx(cfg.lr * learning_rate_factor(s - 1, cfg)) for s in (1, 2, 3)}


def test_resume_refuses_options_that_define_the_run(tiny_dataset, tmp_path):
    cfg = tiny_config(tiny_dataset, tmp_path / "run", steps=2)
    train(cfg)
    with pytest.raises(InputError, match=r"config.json: the run was started with lr 0.001; "
                                         r"--resume with 0.01"):
        train(dataclasses.replace(cfg, lr=1e-2, resume=True))
    with pytest.raises(InputError, match=r"started with freeze_flow False"):
        train(dataclasses.replace(cfg, freeze_flow=True, init=cfg.out / "last.safetensors", resume=True))
    train(dataclasses.replace(cfg, steps=3, resume=True))  # a run may be extended
    assert sorted(_losses(cfg.out)) == [1, 2, 3]


def test_init_made_with_another_configuration_is_refused(tiny_dataset, tmp_path):
    from tests.train.conftest import TINY_FLOW, TINY_POSE

    other = tmp_path / "other.safetensors"
    save_weights(Flow2PoseNet(dataclasses.replace(TINY_FLOW, flow_scale=5.0), TINY_POSE), other, {})
    with pytest.raises(InputError, match=r"other.safetensors: made with another flow network "
                                         r"configuration \(flow_scale 5.0"):
        train(tiny_config(tiny_dataset, tmp_path / "run", steps=1, init=other))


def test_a_swapped_sample_names_the_flow_it_lacks(tiny_dataset, tmp_path):
    import shutil

    from scanalign.train.data import PairDataset
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    (data / "train" / "00001" / "flow1.png").unlink()
    dataset = PairDataset(data, "train", (64, 48), swap_views=True)
    dataset[1]  # the scene as it is has what it needs
    with pytest.raises(InputError, match="00001: pair scene lacks its ground-truth flow flow1.png"):
        dataset[len(dataset.scenes) + 1]


def test_a_damaged_scene_in_a_loader_worker_gives_one_line(tiny_dataset, tmp_path):
    import shutil
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    for scene in (data / "train").iterdir():
        (scene / "depth0.png").write_bytes(b"broken")
    result = CliRunner().invoke(app, ["train", "--data", str(data), "--out", str(tmp_path / "run"),
                                      "--steps", "2", "--batch-size", "4", "--size", "64x48",
                                      "--workers", "1", "--no-render"])
    assert result.exit_code == 2, result.output
    error = [line for line in result.output.splitlines() if "depth0.png" in line]
    assert len(error) == 1 and error[0].startswith("error: ") and "not a readable PNG" in error[0]
    assert "Traceback" not in result.output and "worker" not in result.output


def test_without_a_test_split_the_cli_names_the_weights_it_wrote(tiny_dataset, tmp_path):
    import shutil
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset / "train", data / "train")
    result = CliRunner().invoke(app, ["train", "--data", str(data), "--out", str(tmp_path / "run"),
                                      "--steps", "1", "--batch-size", "2", "--size", "64x48",
                                      "--workers", "0", "--no-render"], env={"COLUMNS": "300"})
    assert result.exit_code == 0, result.output
    assert "no test split: no validation, no best.safetensors" in result.output
    assert not (tmp_path / "run" / "best.safetensors").exists()


def test_a_seed_beyond_64_bits_draws_batches():
    assert len(batch_indices(3, 10, 4, seed=2**70)) == 4
    assert batch_indices(3, 10, 4, seed=-5) == batch_indices(3, 10, 4, seed=-5)


def test_a_write_torn_by_a_kill_is_cleaned_up(tiny_dataset, tmp_path):
    cfg = tiny_config(tiny_dataset, tmp_path / "run", steps=1)
    train(cfg)
    torn = cfg.out / ".last.k3j2x9.pt"  # what io.atomic leaves when killed mid-write
    torn.write_bytes(b"half a checkpoint")
    train(dataclasses.replace(cfg, steps=2, resume=True))
    assert not torn.exists() and (cfg.out / "last.pt").is_file()


def test_resuming_a_finished_run_leaves_its_log_as_it_was(tiny_dataset, tmp_path):
    cfg = tiny_config(tiny_dataset, tmp_path / "run", steps=3, val_every=2)
    train(cfg)
    log = (cfg.out / "metrics.jsonl").read_text()
    assert sum('"validation"' in line for line in log.splitlines()) == 2  # steps 2 and 3
    train(dataclasses.replace(cfg, resume=True))
    assert (cfg.out / "metrics.jsonl").read_text() == log
