"""The training loop: seeded, resumable, distributed, with validation and checkpoints."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import FrameType

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader

from scanalign.errors import InputError
from scanalign.io.atomic import make_folder, remove_torn_writes, write_bytes, write_json
from scanalign.io.dataset import manifest_splits
from scanalign.io.files import read_json, read_text
from scanalign.net.config import InvNetConfig, PoseNetConfig
from scanalign.net.flow2pose import Flow2PoseNet
from scanalign.net.losses import LossWeights, flow2pose_loss
from scanalign.net.weights import load_weights, read_config, save_weights, weights_sha256
from scanalign.train.checkpoint import (
    CHECKPOINT_FILE,
    load_checkpoint,
    require_checkpoint,
    save_checkpoint,
)
from scanalign.train.data import PairDataset, network_inputs
from scanalign.train.distributed import DistContext, all_reduce_mean, setup, teardown
from scanalign.train.sampler import StepBatchSampler
from scanalign.train.validate import loss_target, validate

LOG_FILE = "metrics.jsonl"
CONFIG_FILE = "config.json"
BEST_WEIGHTS = "best.safetensors"
LAST_WEIGHTS = "last.safetensors"


@dataclass(frozen=True)
class TrainConfig:
    data: Path
    out: Path
    size: tuple[int, int] = (160, 128)
    batch_size: int = 8
    steps: int = 6000
    lr: float = 3e-4
    warmup_steps: int = 200
    weight_decay: float = 1e-5
    detach_fraction: float = 0.5
    curriculum_start_deg: float | None = 30.0
    curriculum_fraction: float = 0.5
    seed: int = 0
    val_every: int = 500
    val_pairs: int = 160
    train_pairs: int | None = None
    checkpoint_minutes: float = 5.0
    log_every: int = 10
    workers: int = 1
    threads: int = 0
    resume: bool = False
    init: Path | None = None
    freeze_flow: bool = False
    reprojected_fraction: float = 0.0
    device: str = "auto"
    flow: InvNetConfig = field(default_factory=InvNetConfig)
    pose: PoseNetConfig = field(default_factory=PoseNetConfig)

    def to_json(self) -> dict:
        d = asdict(self)
        d["data"], d["out"] = str(self.data), str(self.out)
        d["init"] = None if self.init is None else str(self.init)
        return d


ProgressFn = Callable[[str, int, int, str], None]


def learning_rate_factor(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up, then cosine decay to 5 % of the peak."""
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    progress = (step - cfg.warmup_steps) / max(cfg.steps - cfg.warmup_steps, 1)
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))


def curriculum(angles: np.ndarray, cfg: TrainConfig) -> tuple[list[int], Callable[[int], int]]:
    """Sample indices sorted by step angle, and per step how many of them may be drawn.

    A step draws from the pairs whose views are at most a limit apart; the limit grows
    linearly from `curriculum_start_deg` to the largest angle over the first
    `curriculum_fraction` of the steps (without a start: every pair from step 0).
    Small steps first let the fine levels learn matching before the coarse levels
    must find large displacements (measured: a from-scratch run on 10-100 degree
    pairs stayed near 23 px EPE for 300 steps, one on 10-30 degree pairs fell to 9).
    """
    order = np.argsort(angles, kind="stable")
    sorted_angles = angles[order]
    n = len(order)
    start = cfg.curriculum_start_deg
    if start is None:
        return order.tolist(), lambda step: n
    top = float(sorted_angles[-1])
    ramp = max(cfg.curriculum_fraction * cfg.steps, 1.0)

    def pool(step: int) -> int:
        limit = start + min(step / ramp, 1.0) * max(top - start, 0.0)
        return max(int(np.searchsorted(sorted_angles, limit, side="right")), min(n, cfg.batch_size))

    return order.tolist(), pool


class Trainer:
    """Owns model, optimizer, data and logs of one run; `run()` trains to cfg.steps."""

    def __init__(self, cfg: TrainConfig, progress: ProgressFn | None = None):
        self.cfg, self.progress = cfg, progress or (lambda *a: None)
        self.ctx: DistContext = setup(cfg.device)
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.train_set = PairDataset(cfg.data, "train", cfg.size, limit=cfg.train_pairs,
                                     swap_views=True, reprojected_fraction=cfg.reprojected_fraction,
                                     seed=cfg.seed)
        self.val_set = _optional_val_set(cfg)
        # Without a curriculum the angles do not matter: skip reading every data JSON.
        angles = (self.train_set.step_angles_deg() if cfg.curriculum_start_deg is not None
                  else np.zeros(len(self.train_set)))
        self.order, self.pool = curriculum(angles, cfg)
        self.model = Flow2PoseNet(cfg.flow, cfg.pose).to(self.ctx.device)
        self.init_sha256 = None
        if cfg.init is not None and not cfg.resume:
            # Fine-tuning: the weights of an earlier run, a fresh optimizer and schedule.
            _check_init_config(cfg)
            load_weights(cfg.init, self.model, self.ctx.device)
            self.init_sha256 = weights_sha256(cfg.init)
        if cfg.freeze_flow:
            if cfg.init is None and not cfg.resume:  # a resumed run's weights are its checkpoint's
                raise InputError("freezing the flow network needs weights to start from (--init)")
            # Only the pose heads learn; INV-Net then needs no backward pass either.
            self.model.flow_net.requires_grad_(False)
        self.optimizer = torch.optim.AdamW([p for p in self.model.parameters() if p.requires_grad],
                                           lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: learning_rate_factor(s, cfg))
        self.step = 0
        self.best_score = math.inf
        self.started: dict = {}
        # What fixes the training set's scenes: checked on resume, recorded in config.json.
        self.train_split_sha256 = _train_split_sha256(cfg.data)
        _check_out_folder(cfg)
        make_folder(cfg.out)
        if self.ctx.is_main:  # a killed run's half-written files (a checkpoint's: tens of MB)
            for name in (CHECKPOINT_FILE, BEST_WEIGHTS, LAST_WEIGHTS, LOG_FILE, CONFIG_FILE):
                remove_torn_writes(cfg.out / name)
        if cfg.resume:
            self._resume()
        self.net = self.model
        if self.ctx.world_size > 1:
            self.net = DistributedDataParallel(self.model)

    def _resume(self) -> None:
        config = self.cfg.out / CONFIG_FILE
        started = read_json(config) if config.is_file() else {}
        started = started if isinstance(started, dict) else {}
        _check_same_run(self.cfg, started, config)
        _check_same_start(self.cfg, started, config, self.train_split_sha256)
        self.started = started
        state = load_checkpoint(self.cfg.out)
        try:
            self.model.load_state_dict(state["model"])
            self.optimizer.load_state_dict(state["optimizer"])
        except (RuntimeError, ValueError) as err:
            # torch's message lists every mismatched tensor, a line each: keep the first.
            first = next((line.strip() for line in str(err).splitlines()[1:] if line.strip()), str(err))
            raise InputError(f"{self.cfg.out / CHECKPOINT_FILE}: does not match the model "
                             f"({first})") from None
        self.scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"])
        self.step = int(state["step"])
        self.best_score = float(state.get("best_score", math.inf))
        # The init file may have been replaced since: keep the sha the run started from.
        self.init_sha256 = started.get("init_sha256")
        self._truncate_log()

    def _truncate_log(self) -> None:
        """Drop log records of steps after the checkpoint: they are trained again."""
        log = self.cfg.out / LOG_FILE
        if not log.is_file() or not self.ctx.is_main:
            return
        kept = [line for line, record in _log_lines(log) if record["step"] <= self.step]
        write_bytes(log, "".join(line + "\n" for line in kept).encode())

    def _loader(self) -> DataLoader:
        sampler = StepBatchSampler(self.order, self.pool, self.cfg.batch_size * self.ctx.world_size,
                                   self.cfg.seed, self.step, self.cfg.steps, self.ctx.rank,
                                   self.ctx.world_size)
        return DataLoader(self.train_set, batch_sampler=sampler, num_workers=self.cfg.workers,
                          persistent_workers=False)

    def run(self) -> None:
        if self.ctx.is_main:
            # init_sha256 names the weights a fine-tuning run started from, should the
            # file at `init` be replaced later (the card follows it); a resumed run keeps
            # the `init` it started from (a resume may leave --init out).
            record = {**self.cfg.to_json(), "init_sha256": self.init_sha256,
                      "train_split_sha256": self.train_split_sha256}
            if "init" in self.started:
                record["init"] = self.started["init"]
            write_json(self.cfg.out / CONFIG_FILE, record)
        with _whole_steps(self.ctx.world_size == 1) as guard:
            try:
                self._train(guard)
            except KeyboardInterrupt:
                if guard.torn:
                    raise  # the last checkpoint stands
                self._save()  # the model, optimizer and step of the last whole step
                raise TrainingInterrupted(f"interrupted at step {self.step}; the checkpoint in "
                                          f"{self.cfg.out} holds it: continue with --resume") from None
        teardown()

    def _train(self, guard: _StepGuard) -> None:
        last_save = time.monotonic()
        started, first_step = time.monotonic(), self.step
        if self._validation_missed():
            self._validate()
        self.model.train()
        for batch in _one_line_errors(self._loader()):
            lr = self.optimizer.param_groups[0]["lr"]  # what this step uses
            with guard.step():  # the step's log record belongs to the whole step
                terms = self._train_step(batch)
                self.step += 1
                if self.ctx.is_main and (self.step % self.cfg.log_every == 0 or self.step == 1):
                    self._log({"step": self.step, "lr": lr,
                               "elapsed_s": round(time.monotonic() - started, 1), **terms})
            self.progress("train", self.step, self.cfg.steps, f"loss {terms['total']:.3f}")
            if self.val_set is not None and self.step % self.cfg.val_every == 0:
                self._validate()
            if time.monotonic() - last_save > 60 * self.cfg.checkpoint_minutes:
                self._save()
                last_save = time.monotonic()
        # A finished run resumed trains nothing: its last validation is in the log already.
        if self.val_set is not None and self.step % self.cfg.val_every and self.step > first_step:
            self._validate()
        self._save()

    def _validation_missed(self) -> bool:
        """Whether the run was interrupted after a step that validates (every val_every
        steps, and the last) but before its validation was logged: that step's weights
        might be the best."""
        log = self.cfg.out / LOG_FILE
        due = self.step % self.cfg.val_every == 0 or self.step == self.cfg.steps  # the last step
        if self.val_set is None or self.step == 0 or not due:
            return False
        return not (log.is_file() and any(r["step"] == self.step and "validation" in r
                                          for r in log_records(log)))

    def _train_step(self, batch: dict) -> dict[str, float]:
        device = self.ctx.device
        detach = self.cfg.freeze_flow or self.step < self.cfg.detach_fraction * self.cfg.steps
        output = self.net(**network_inputs(batch, device), detach_flow=detach)
        batch = {key: value.to(device) for key, value in batch.items()}
        loss = flow2pose_loss(output, loss_target(batch), LossWeights())
        self.optimizer.zero_grad(set_to_none=True)
        loss.total.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), 10.0)
        self.optimizer.step()
        self.scheduler.step()
        return {f.name: round(float(all_reduce_mean(getattr(loss, f.name).detach(), self.ctx)), 5)
                for f in dataclasses.fields(loss)}

    def _validate(self) -> None:
        if not self.ctx.is_main:
            return
        metrics = validate(self.model, self.val_set, self.cfg.batch_size, self.ctx.device,
                           lambda done, total: self.progress("validate", done, total,
                                                             f"step {self.step}"))
        self.model.train()
        score = metrics["ae_3step"]
        if score < self.best_score:
            save_weights(self.model, self.cfg.out / BEST_WEIGHTS,
                         {**self._weights_info(), "validation": json.dumps(metrics)})
            self.best_score = score  # after the file: an interrupt between keeps them agreed
        # Logged last: the record says this validation is complete, best weights included.
        self._log({"step": self.step, "validation": metrics})

    def _save(self) -> None:
        if not self.ctx.is_main:
            return
        save_checkpoint(self.cfg.out, self.model, self.optimizer, self.scheduler, self.step,
                        {"best_score": self.best_score})
        save_weights(self.model, self.cfg.out / LAST_WEIGHTS, self._weights_info())

    def _weights_info(self) -> dict[str, str]:
        """Metadata every exported weights file carries: step and network resolution."""
        width, height = self.cfg.size
        return {"step": str(self.step), "size": f"{width}x{height}"}

    def _log(self, record: dict) -> None:
        with open(self.cfg.out / LOG_FILE, "a") as log:
            log.write(json.dumps(record) + "\n")


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training, after the checkpoint of the last whole step was saved."""


class _StepGuard:
    """Holds Ctrl-C (SIGINT) back while a training step runs, so that an interrupt never
    leaves an optimizer step half done (parameters of no step) to be checkpointed: the
    interrupt is raised when the step ends. A second Ctrl-C within the step interrupts
    at once, as usual. Outside a step, Ctrl-C interrupts at once."""

    def __init__(self, previous: Callable | int | None):
        self.previous, self.in_step, self.pending = previous, False, False
        self.torn = False  # a second Ctrl-C cut a step short: nothing to checkpoint

    def handler(self, signum: int, frame: FrameType | None) -> None:
        if not self.in_step:
            raise KeyboardInterrupt
        self.pending = True
        signal.signal(signal.SIGINT, self.previous)

    @contextlib.contextmanager
    def step(self) -> Iterator[None]:
        self.in_step = True
        try:
            yield
        except KeyboardInterrupt:
            self.torn = True
            raise
        finally:
            self.in_step = False
        if self.pending:
            raise KeyboardInterrupt


@contextlib.contextmanager
def _whole_steps(single_process: bool) -> Iterator[_StepGuard]:
    """A _StepGuard installed as the SIGINT handler for the block, where it can be (else
    the guard holds nothing back and Ctrl-C works as usual)."""
    previous = signal.getsignal(signal.SIGINT)
    # Signal handlers live in the main thread only; an ignored SIGINT (or one not set
    # from Python) stays as it is; with several processes one rank could stop between
    # steps while another waits in the step's all-reduce, so they keep Ctrl-C as usual.
    guard = _StepGuard(previous)
    if (threading.current_thread() is not threading.main_thread() or not callable(previous)
            or not single_process):
        yield guard
        return
    signal.signal(signal.SIGINT, guard.handler)
    try:
        yield guard
    finally:
        signal.signal(signal.SIGINT, previous)


RUN_DEFINING = ("size", "batch_size", "lr", "warmup_steps", "weight_decay", "detach_fraction",
                "curriculum_start_deg", "curriculum_fraction", "seed", "val_pairs", "train_pairs",
                "freeze_flow", "reprojected_fraction", "flow", "pose")
"""Options a resumed run must share with its start: the checkpoint's optimizer, schedule
and sample order were made with them (a new --lr, say, would be recorded but not used:
the restored schedule keeps the old one). --steps may change (a run extended or cut
short), and so may what only says how to run it (threads, workers, logging, device)."""


def _check_same_run(cfg: TrainConfig, started: dict, config: Path) -> None:
    """InputError naming the first run-defining option that differs from the config the
    run at cfg.out started with (options missing there, from older versions, pass)."""
    now = cfg.to_json()
    for key in RUN_DEFINING:
        if key in started and _jsonable(started[key]) != _jsonable(now[key]):
            raise InputError(f"{config}: the run was started with {key} {started[key]!r}; --resume "
                             f"with {now[key]!r} cannot continue it (give its options, or another --out)")


def _check_same_start(cfg: TrainConfig, started: dict, config: Path,
                      train_split_sha256: str | None) -> None:
    """InputError when --resume names another training set (its dataset.json's train
    split, whose sha256 is `train_split_sha256`) or other --init weights than the run
    at cfg.out started with: the checkpoint would go on with other data, or the record
    would name weights it never started from. --init may be left out on resume (the
    checkpoint holds the weights)."""
    theirs, ours = started.get("train_split_sha256"), train_split_sha256
    if theirs is not None and ours != theirs:
        what = ("has no dataset.json train split" if ours is None
                else "its dataset.json records another train split")
        raise InputError(f"{cfg.data}: not the dataset the run in {cfg.out} started on ({what}); "
                         "give that --data, or another --out")
    if cfg.init is None or "init" not in started:
        return
    if started["init"] is None:
        raise InputError(f"{config}: the run started from a random initialisation; --resume "
                         f"with --init {cfg.init} cannot continue it (drop --init)")
    if not _same_init(Path(started["init"]), started.get("init_sha256"), Path(cfg.init)):
        raise InputError(f"{config}: the run started from --init {started['init']}; --resume "
                         f"with --init {cfg.init} cannot continue it (drop --init)")


def _same_init(theirs: Path, theirs_sha256: str | None, ours: Path) -> bool:
    """Whether --init names the weights a run started from: the same path as given, the
    same file by another path, or the same bytes (the file at the path may have been
    replaced since, as a later release of the weights)."""
    if theirs == ours or _same_file(theirs, ours):
        return True
    return ours.is_file() and theirs_sha256 is not None and weights_sha256(ours) == theirs_sha256


def _check_out_folder(cfg: TrainConfig) -> None:
    """InputError for a run folder this run cannot use: it holds a run and --resume was
    not given, it holds weights or a log without a checkpoint, or the --init weights lie
    where this run writes its own."""
    out = cfg.out
    if cfg.resume:
        require_checkpoint(out)  # before anything is created: no empty folder left behind
        return
    if (out / CHECKPOINT_FILE).exists():
        raise InputError(f"{out}: holds a previous run; pass --resume or another --out")
    if cfg.init is not None and any(_same_file(cfg.init, out / name)
                                    for name in (BEST_WEIGHTS, LAST_WEIGHTS)):
        raise InputError(f"{cfg.init}: the --init weights are in --out, where this run writes "
                         "its own; copy them elsewhere or use another --out")
    # Without a checkpoint, weights or a log are an earlier run's (one killed before its
    # first checkpoint, or a run folder kept without it): this run would mix its log
    # with theirs or overwrite their weights, so they are the user's to remove.
    found = [name for name in (BEST_WEIGHTS, LAST_WEIGHTS, LOG_FILE) if (out / name).exists()]
    if found:
        raise InputError(f"{out / found[0]}: an earlier run's, without its checkpoint to resume "
                         "from; delete it or use another --out")


def _same_file(a: Path, b: Path) -> bool:
    """Whether both paths exist and are one file (a link, or relative and absolute)."""
    return Path(a).exists() and Path(b).exists() and os.path.samefile(a, b)


def _train_split_sha256(data: Path) -> str | None:
    """sha256 of the train split's entry in the dataset's dataset.json, which fixes its
    scenes (None: no manifest or no such entry). Rendering the test split later leaves it."""
    entry = manifest_splits(data).get("train")
    if entry is None:
        return None
    return hashlib.sha256(json.dumps(entry, sort_keys=True).encode()).hexdigest()


def _check_init_config(cfg: TrainConfig) -> None:
    """InputError when the --init weights were made with another network configuration
    than this run's: keys and shapes can match while a scale or a threshold differs, and
    the fine-tuned file would carry this run's config for weights trained under the other."""
    for name, theirs, ours in zip(("flow", "pose"), read_config(cfg.init), (cfg.flow, cfg.pose),
                                  strict=True):
        differ = [f.name for f in dataclasses.fields(ours)
                  if getattr(theirs, f.name) != getattr(ours, f.name)]
        if differ:
            raise InputError(f"{cfg.init}: made with another {name} network configuration "
                             f"({differ[0]} {getattr(theirs, differ[0])!r}, this run's "
                             f"{getattr(ours, differ[0])!r})")


def _jsonable(value):
    """A value as JSON gives it back (tuples become lists)."""
    return json.loads(json.dumps(value))


def log_records(log: Path) -> list[dict]:
    """The whole records of a metrics log, in order (see `_log_lines`)."""
    return [record for _, record in _log_lines(log)]


def _log_lines(log: Path) -> list[tuple[str, dict]]:
    """(line, record) of each whole record of a metrics log; a line torn by a crash in
    the middle of a write (the last one) is dropped."""
    records = []
    for line in read_text(log).splitlines():
        try:
            records.append((line, json.loads(line)))
        except json.JSONDecodeError:
            continue
    return [(line, record) for line, record in records if isinstance(record, dict) and "step" in record]


def _one_line_errors(batches):
    """The loader's batches; a worker's InputError (a damaged scene) re-raised with its
    own message alone, not the worker's traceback that PyTorch wraps it in."""
    try:
        yield from batches
    except InputError as err:
        last = str(err).strip().splitlines()[-1]
        raise InputError(last.removeprefix(f"{InputError.__module__}.{InputError.__name__}: ")) from None


def _optional_val_set(cfg: TrainConfig) -> PairDataset | None:
    if not (Path(cfg.data) / "test").is_dir():
        return None
    return PairDataset(cfg.data, "test", cfg.size, limit=cfg.val_pairs)


def train(cfg: TrainConfig, progress: ProgressFn | None = None) -> Path:
    """Train and return the run folder (last.pt, best/last.safetensors, metrics.jsonl)."""
    Trainer(cfg, progress).run()
    return cfg.out
