"""What a run folder may hold, Ctrl-C, and what --resume must match."""

import dataclasses
import json
import os
import shutil
import signal
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from scanalign.cli.main import app
from scanalign.errors import InputError
from scanalign.train.checkpoint import CHECKPOINT_FILE
from scanalign.train.loop import Trainer, TrainingInterrupted, log_records, train
from tests.train.conftest import tiny_config


def _losses(run):
    return {r["step"]: r["total"] for r in log_records(run / "metrics.jsonl") if "total" in r}


def _sigint_during_step(monkeypatch, at_step):
    """Make the training step that starts at `at_step` receive Ctrl-C half-way."""
    original = Trainer._train_step

    def step(self, batch):
        if self.step == at_step:
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, batch)

    monkeypatch.setattr(Trainer, "_train_step", step)


def test_ctrl_c_within_a_step_checkpoints_that_whole_step(tiny_dataset, tmp_path, monkeypatch):
    straight = train(tiny_config(tiny_dataset, tmp_path / "straight", steps=6))
    cfg = tiny_config(tiny_dataset, tmp_path / "run", steps=6, checkpoint_minutes=1e3)
    _sigint_during_step(monkeypatch, at_step=2)
    with pytest.raises(TrainingInterrupted, match="interrupted at step 3"):
        train(cfg)
    # No checkpoint was due (every 1000 minutes): the interrupt saved the third step.
    assert torch.load(cfg.out / CHECKPOINT_FILE, weights_only=True)["step"] == 3
    monkeypatch.undo()
    resumed = train(dataclasses.replace(cfg, resume=True))
    assert _losses(resumed) == _losses(straight)
    a, b = load_file(straight / "last.safetensors"), load_file(resumed / "last.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_ctrl_c_before_a_validation_validates_on_resume(tiny_dataset, tmp_path):
    cfg = tiny_config(tiny_dataset, tmp_path / "run", steps=4, val_every=2, checkpoint_minutes=1e3)

    def interrupt_after_step_2(stage, done, total, status):
        if stage == "train" and done == 2:
            os.kill(os.getpid(), signal.SIGINT)  # between the step and its validation

    with pytest.raises(TrainingInterrupted, match="step 2"):
        train(cfg, progress=interrupt_after_step_2)
    assert not any("validation" in r for r in log_records(cfg.out / "metrics.jsonl"))
    train(dataclasses.replace(cfg, resume=True))
    assert [r["step"] for r in log_records(cfg.out / "metrics.jsonl") if "validation" in r] == [2, 4]


def test_ctrl_c_in_the_last_validation_validates_on_resume(tiny_dataset, tmp_path):
    cfg = tiny_config(tiny_dataset, tmp_path / "run", steps=3, val_every=2, checkpoint_minutes=1e3)

    def interrupt_the_last_validation(stage, done, total, status):
        if stage == "validate" and status == "step 3":
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingInterrupted, match="step 3"):
        train(cfg, progress=interrupt_the_last_validation)
    assert [r["step"] for r in log_records(cfg.out / "metrics.jsonl") if "validation" in r] == [2]
    train(dataclasses.replace(cfg, resume=True))
    assert [r["step"] for r in log_records(cfg.out / "metrics.jsonl") if "validation" in r] == [2, 3]


def test_the_cli_says_where_an_interrupted_run_continues(tiny_dataset, tmp_path, monkeypatch):
    _sigint_during_step(monkeypatch, at_step=0)
    result = CliRunner().invoke(app, ["train", "--data", str(tiny_dataset), "--out",
                                      str(tmp_path / "run"), "--no-render", "--steps", "3",
                                      "--batch-size", "2", "--size", "64x48", "--workers", "0"])
    assert result.exit_code == 130, result.output
    assert "interrupted at step 1" in result.output and "--resume" in result.output
    assert (tmp_path / "run" / CHECKPOINT_FILE).is_file()


def test_init_weights_in_the_run_folder_are_refused_and_kept(tiny_dataset, tmp_path):
    first = train(tiny_config(tiny_dataset, tmp_path / "first", steps=1))
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(first / "last.safetensors", out / "best.safetensors")
    kept = (out / "best.safetensors").read_bytes()
    with pytest.raises(InputError, match="the --init weights are in --out"):
        train(tiny_config(tiny_dataset, out, steps=1, init=out / "best.safetensors"))
    assert (out / "best.safetensors").read_bytes() == kept


@pytest.mark.parametrize("with_config", [False, True])
def test_weights_without_a_checkpoint_are_not_deleted(tiny_dataset, tmp_path, with_config):
    # As a run folder kept without its checkpoint (the shipped runs' folders) holds them.
    out = tmp_path / "out"
    out.mkdir()
    (out / "best.safetensors").write_bytes(b"someone's weights")
    if with_config:
        (out / "config.json").write_text("{}")
    with pytest.raises(InputError, match="best.safetensors: an earlier run's, without its checkpoint"):
        train(tiny_config(tiny_dataset, out, steps=1))
    assert (out / "best.safetensors").read_bytes() == b"someone's weights"


def test_resume_refuses_another_dataset_and_another_init(tiny_dataset, tmp_path):
    cfg = tiny_config(tiny_dataset, tmp_path / "run", steps=2)
    train(cfg)
    other = tmp_path / "other"
    shutil.copytree(tiny_dataset, other)
    manifest = json.loads((other / "dataset.json").read_text())
    manifest["splits"]["train"]["seed"] = 99
    (other / "dataset.json").write_text(json.dumps(manifest))
    with pytest.raises(InputError, match="not the dataset the run in .* started on"):
        train(dataclasses.replace(cfg, data=other, steps=3, resume=True))
    with pytest.raises(InputError, match="started from a random initialisation"):
        train(dataclasses.replace(cfg, steps=3, resume=True, init=cfg.out / "last.safetensors"))
    moved = tmp_path / "moved"  # the same dataset in another place continues
    shutil.copytree(tiny_dataset, moved)
    manifest = json.loads((moved / "dataset.json").read_text())
    manifest["splits"]["test"]["count"] = 3  # a test split extended since: the same training data
    (moved / "dataset.json").write_text(json.dumps(manifest))
    train(dataclasses.replace(cfg, data=moved, steps=3, resume=True))
    recorded = json.loads((cfg.out / "config.json").read_text())
    assert recorded["init"] is None and sorted(_losses(cfg.out)) == [1, 2, 3]


def test_resume_knows_its_init_by_another_path_or_by_its_bytes(tiny_dataset, tmp_path, monkeypatch):
    first = train(tiny_config(tiny_dataset, tmp_path / "first", steps=1))
    shutil.copy(first / "last.safetensors", tmp_path / "init.safetensors")
    monkeypatch.chdir(tmp_path)
    cfg = tiny_config(tiny_dataset, tmp_path / "run", steps=2, init=Path("init.safetensors"))
    train(cfg)
    train(dataclasses.replace(cfg, steps=3, resume=True, init=tmp_path / "init.safetensors"))
    shutil.copy(tmp_path / "init.safetensors", tmp_path / "copy.safetensors")
    train(dataclasses.replace(cfg, steps=4, resume=True, init=tmp_path / "copy.safetensors"))
    other = train(tiny_config(tiny_dataset, tmp_path / "other", steps=2, lr=1e-2))
    with pytest.raises(InputError, match="the run started from --init init.safetensors"):
        train(dataclasses.replace(cfg, steps=5, resume=True, init=other / "last.safetensors"))
    frozen = dataclasses.replace(cfg, out=tmp_path / "frozen", freeze_flow=True)
    train(frozen)
    train(dataclasses.replace(frozen, steps=3, resume=True, init=None))  # the checkpoint has them


def test_a_checkpoint_without_its_schedule_is_refused(tiny_dataset, tmp_path):
    cfg = tiny_config(tiny_dataset, tmp_path / "run", steps=1)
    train(cfg)
    state = torch.load(cfg.out / CHECKPOINT_FILE, weights_only=True)
    del state["scheduler"]
    torch.save(state, cfg.out / CHECKPOINT_FILE)
    with pytest.raises(InputError, match=r"last.pt: not a whole checkpoint \(its scheduler"):
        train(dataclasses.replace(cfg, steps=2, resume=True))


def test_resume_without_a_checkpoint_creates_nothing(tiny_dataset, tmp_path):
    with pytest.raises(InputError, match="no checkpoint to resume from"):
        train(tiny_config(tiny_dataset, tmp_path / "none", steps=1, resume=True))
    assert not (tmp_path / "none").exists()


def _train_cli(*args):
    return CliRunner().invoke(app, ["train", "--no-render", *map(str, args)])


def test_the_cli_refuses_a_run_folder_inside_the_dataset(tiny_dataset):
    result = _train_cli("--data", tiny_dataset, "--out", tiny_dataset / "run")
    assert result.exit_code == 2 and "inside the dataset" in result.output, result.output
    assert not (tiny_dataset / "run").exists()


def test_the_cli_refuses_a_nan_curriculum(tiny_dataset, tmp_path):
    result = _train_cli("--data", tiny_dataset, "--out", tmp_path / "run", "--curriculum-start", "nan")
    assert result.exit_code == 2 and "--curriculum-start" in result.output, result.output


def test_the_cli_says_what_a_folder_without_a_train_split_is(tiny_dataset, tmp_path):
    split = _train_cli("--data", tiny_dataset / "train", "--out", tmp_path / "run")
    assert split.exit_code == 2 and f"give --data {tiny_dataset}" in split.output, split.output
    scans = tmp_path / "scans"
    scans.mkdir()
    (scans / "view_000.json").write_text("{}")
    other = _train_cli("--data", scans, "--out", tmp_path / "run")
    assert other.exit_code == 2 and "not a pair dataset" in other.output, other.output
    missing = _train_cli("--data", tmp_path / "new", "--out", tmp_path / "run")
    assert missing.exit_code == 2 and "drop --no-render to render the default dataset" in missing.output
    assert not (tmp_path / "run").exists()


def test_the_cli_refuses_a_dataset_rendered_in_part(tiny_dataset, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    manifest = json.loads((data / "dataset.json").read_text())
    manifest["splits"]["train"]["count"] = 12  # as an interrupted synth of 12 leaves it
    (data / "dataset.json").write_text(json.dumps(manifest))
    result = _train_cli("--data", data, "--out", tmp_path / "run")
    assert result.exit_code == 2, result.output
    assert "4 of the 12 scenes its dataset.json records are rendered" in result.output
    assert not (tmp_path / "run").exists()
