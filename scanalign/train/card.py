"""The weights card: what a shipped weights file is and how it was made, from the run's
own files (config.json, metrics.jsonl, the dataset's dataset.json), never typed by hand.

    python -m scanalign.train.card RUN OUT --command "scanalign train ..." [--command ...]
        [--benchmark results.md]

copies RUN/best.safetensors to OUT/flow2pose.safetensors and writes OUT/card.json and
OUT/README.md (the card for people, with the benchmark's results appended).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

import torch

from scanalign import __version__
from scanalign.io.atomic import atomic_path, write_json
from scanalign.io.dataset import read_manifest
from scanalign.net.weights import read_metadata, weights_sha256
from scanalign.train.loop import log_records

WEIGHTS_NAME = "flow2pose.safetensors"


def wall_time_s(records: list[dict]) -> float:
    """Training seconds over all segments of a resumed run: elapsed_s restarts at each."""
    total, segment = 0.0, 0.0
    for record in records:
        elapsed = record.get("elapsed_s")
        if elapsed is None:
            continue
        if elapsed < segment:
            total += segment
        segment = elapsed
    return round(total + segment, 1)


def build_card(run: Path, commands: list[str], lineage: list[dict] | None = None) -> dict:
    """The card of RUN's best weights; lineage: the runs it was fine-tuned from as an
    earlier card recorded them (None: followed from the run's config)."""
    config = json.loads((run / "config.json").read_text())
    records = _records(run)
    validations = [r for r in records if "validation" in r]
    metadata = read_metadata(run / "best.safetensors")
    best_step = int(metadata["step"])
    return {
        "weights": WEIGHTS_NAME,
        "sha256": weights_sha256(run / "best.safetensors"),
        "scanalign_version": __version__,
        "commands": commands,
        "dataset": read_manifest(Path(config["data"])),
        "train_config": config,
        "steps_trained": max(r["step"] for r in records),
        "best_step": best_step,
        "network_size": metadata.get("size"),
        "wall_time_s": wall_time_s(records),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                    "torch": torch.__version__, "device": "cpu"},
        "validation_at_best_step": next(r["validation"] for r in validations if r["step"] == best_step),
        "validation_curve": [{"step": r["step"], **r["validation"]} for r in validations],
        "initialised_from": _lineage(config) if lineage is None else lineage,
    }


RUN_CONFIGS = ("config.json", "train_config.json")
"""Where a run's config lies beside its weights: a run folder, or a shipped card's folder."""


def _records(folder: Path) -> list[dict]:
    """The records of folder/metrics.jsonl, none when it is not there."""
    log = folder / "metrics.jsonl"
    return log_records(log) if log.is_file() else []


def _run_config(folder: Path) -> Path | None:
    """The config file of the run whose weights lie in `folder`, None if there is none."""
    return next((folder / name for name in RUN_CONFIGS if (folder / name).is_file()), None)


def _prefix(generation: int) -> str:
    """Name prefix of an ancestor's files beside the card: parent_, parent_parent_, ..."""
    return "parent_" * generation


def _lineage(config: dict) -> list[dict]:
    """What a fine-tuning run (its config) started from, nearest first, followed through
    each parent's own config for as long as its files are at hand: the weights file, its
    sha256 and step, the wall time of the run that made it (None without its
    metrics.jsonl) and that run's folder. A parent file that was replaced since (its sha
    differs from the one the child recorded) ends the lineage with what is known of it:
    the path and the recorded sha."""
    ancestors, seen = [], set()
    init, expected = config.get("init"), config.get("init_sha256")
    while init is not None:
        path = Path(init)
        sha = weights_sha256(path) if path.is_file() else None
        if sha is None or (expected is not None and sha != expected) or sha in seen:
            if sha not in seen:
                ancestors.append({"weights": str(path), "sha256": expected, "step": None,
                                  "wall_time_s": None, "folder": None})
            break
        seen.add(sha)
        folder = path.parent
        records = _records(folder)
        ancestors.append({"weights": str(path), "sha256": sha, "step": int(read_metadata(path)["step"]),
                          "wall_time_s": wall_time_s(records) if records else None,
                          "folder": str(folder)})
        card = _card_describing(folder, sha)
        if card is not None:
            # Shipped weights: their card knows the rest, and keeps its logs beside it.
            return ancestors + [_from_card(folder, generation, ancestor) for generation, ancestor
                                in enumerate(card["initialised_from"], start=1)]
        parent_config = _run_config(folder)
        parent = json.loads(parent_config.read_text()) if parent_config is not None else {}
        init, expected = parent.get("init"), parent.get("init_sha256")
    return ancestors


def _card_describing(folder: Path, sha: str) -> dict | None:
    """folder/card.json when it describes the weights with this sha256, else None."""
    path = folder / "card.json"
    card = json.loads(path.read_text()) if path.is_file() else None
    return card if card is not None and card.get("sha256") == sha else None


def _from_card(folder: Path, generation: int, ancestor: dict) -> dict:
    """An ancestor recorded by the card in `folder`, `generation` steps up from it, with
    the log and config that card keeps of it."""
    if ancestor["folder"] is None:
        return ancestor
    files = {key: folder / (_prefix(generation) + name)
             for key, name in (("log", "metrics.jsonl"), ("config", "train_config.json"))}
    return {**ancestor, **{key: str(path) for key, path in files.items() if path.is_file()}}


def _curriculum(cfg: dict) -> str:
    start = cfg.get("curriculum_start_deg")
    if start is None:
        return "no curriculum (every pair from the first step)"
    return (f"curriculum: pairs at most {start:g} degrees apart at first, widening to all pairs "
            f"over the first {int(cfg['curriculum_fraction'] * 100)} % of the steps")


def run_logs(run: Path, card: dict) -> list[tuple[Path, str]]:
    """(file, name beside the card): the run's metrics log and config, and those of each
    run it was fine-tuned from whose files are at hand (prefixed parent_, parent_parent_,
    ...)."""
    logs = [(run / "metrics.jsonl", "metrics.jsonl"), (run / "config.json", "train_config.json")]
    for generation, ancestor in enumerate(card["initialised_from"], start=1):
        if ancestor["folder"] is None:
            continue
        folder = Path(ancestor["folder"])
        # An ancestor taken from a shipped card names its files; a run folder holds its own.
        log = Path(ancestor.get("log", folder / "metrics.jsonl"))
        config = Path(ancestor["config"]) if "config" in ancestor else _run_config(folder)
        logs += [(source, _prefix(generation) + target) for source, target in
                 ((log, "metrics.jsonl"), (config, "train_config.json"))
                 if source is not None and source.is_file()]
    return logs


def _lineage_lines(card: dict) -> list[str]:
    ancestors = card["initialised_from"]
    lines = []
    for generation, ancestor in enumerate(ancestors, start=1):
        verb = "fine-tuned from" if generation == 1 else "which was fine-tuned from"
        start = f"- {verb} `{ancestor['weights']}`"
        if ancestor["folder"] is None:
            sha = "unknown" if ancestor["sha256"] is None else f"`{ancestor['sha256'][:16]}...`"
            lines.append(f"{start} (no longer at hand or replaced since; recorded sha256 {sha})")
            continue
        hours = ("" if ancestor["wall_time_s"] is None
                 else f", {ancestor['wall_time_s'] / 3600:.2f} h of training")
        prefix = _prefix(generation)
        lines.append(f"{start} (step {ancestor['step']}{hours}; sha256 "
                     f"`{ancestor['sha256'][:16]}...`; log and config `{prefix}metrics.jsonl`, "
                     f"`{prefix}train_config.json`)")
    if ancestors:
        before = sum(a["wall_time_s"] or 0.0 for a in ancestors)
        lines.append(f"- steps, wall time and curve above are the last run's; the runs before "
                     f"it add {before / 3600:.2f} h ({(before + card['wall_time_s']) / 3600:.2f} h "
                     "of training in all)")
    return lines


def _flow_training(cfg: dict) -> str:
    if cfg.get("freeze_flow"):
        return "the flow network frozen (only the pose heads trained)"
    return (f"flow detached from the pose losses for the first "
            f"{int(cfg['detach_fraction'] * 100)} % of the steps")


def _reprojected(cfg: dict) -> str:
    fraction = cfg.get("reprojected_fraction", 0.0)
    if not fraction:
        return ""
    return (f"; {fraction * 100:g} % of the samples reprojected pairs (view 1 rendered into "
            "camera 0 at a small residual pose, the refined pose's input)")


def card_markdown(card: dict, benchmark: str = "") -> str:
    """The card as a README: how the weights were made and what they measured."""
    dataset, cfg, val = card["dataset"], card["train_config"], card["validation_at_best_step"]
    splits = dataset.get("splits", {})
    counts = ", ".join(f"{name}: {split.get('count')} pairs" for name, split in splits.items())
    train_split = {k: v for k, v in splits.get("train", {}).items() if k != "objects"}
    lines = [
        "# Shipped weights: `flow2pose.safetensors`", "",
        f"Trained by scanalign {card['scanalign_version']}'s own `scanalign train` on data rendered "
        "by its own `scanalign synth`. sha256 `" + card["sha256"] + "`.", "",
        "## How they were made", "", "```", *card["commands"], "```", "",
        f"- data: {counts}; train split `{json.dumps(train_split)}`",
        f"- network resolution {card['network_size']}, batch {cfg['batch_size']}, peak lr {cfg['lr']}, "
        f"seed {cfg['seed']}, {_flow_training(cfg)}; {_curriculum(cfg)}{_reprojected(cfg)}",
        f"- steps trained: {card['steps_trained']}; these weights are the best validation at step "
        f"{card['best_step']} (lowest 3 Step AE on {cfg['val_pairs']} test pairs of unseen objects)",
        f"- wall time: {card['wall_time_s'] / 3600:.2f} h on {card['machine']['cpus']} CPU cores "
        f"({card['machine']['platform']}, torch {card['machine']['torch']}), no GPU; "
        "the run's full log and config: `metrics.jsonl`, `train_config.json`",
        *_lineage_lines(card), "",
        "## Validation at the best step (test split, unseen objects, network resolution)", "",
        "| figure | value |", "| --- | --- |",
        *[f"| {k} | {v} |" for k, v in val.items()], "",
        "EPE in pixels at the network resolution; AE and translation in the unit-cube space; "
        "rotation errors in degrees; all for T_1_from_0 before any ICP.", "",
        "## Validation curve", "", "| step | EPE | AE 3step | rot 3step | rot procrustes |",
        "| --- | --- | --- | --- | --- |",
        *[f"| {r['step']} | {r['epe']} | {r['ae_3step']} | {r['rot_3step']} | {r['rot_procrustes']} |"
          for r in card["validation_curve"]],
    ]
    if benchmark:
        lines += ["", "## Benchmark with these weights", "", benchmark.strip()]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--command", action="append", default=[], help="a command that made it")
    parser.add_argument("--benchmark", type=Path, default=None, help="results.md of the benchmark")
    args = parser.parse_args()
    if not (args.run / "best.safetensors").is_file():
        parser.error(f"{args.run / 'best.safetensors'}: missing (a run without a test split "
                     "validates nothing, so no weights were chosen)")
    shipped = _card_describing(args.out, weights_sha256(args.run / "best.safetensors"))
    if shipped is None:
        card = build_card(args.run, args.command)
        logs = run_logs(args.run, card)
        # The files an inherited ancestor's log came from are renamed by this writing.
        card["initialised_from"] = [{k: v for k, v in a.items() if k not in ("log", "config")}
                                    for a in card["initialised_from"]]
    else:
        # The card of weights already shipped in `out` is written again (new commands or
        # benchmark): their parent may have been the file they replaced, so the lineage
        # and the ancestors' logs already beside them are kept.
        card = build_card(args.run, args.command, shipped["initialised_from"])
        logs = run_logs(args.run, {**card, "initialised_from": []})
    # Everything is read before anything is written: a parent may live in `out` itself
    # (fine-tuned from the shipped weights), and its log would be overwritten.
    files = {args.out / WEIGHTS_NAME: (args.run / "best.safetensors").read_bytes(),
             **{args.out / name: source.read_bytes() for source, name in logs}}
    args.out.mkdir(parents=True, exist_ok=True)
    for target, content in files.items():
        with atomic_path(target) as tmp:
            tmp.write_bytes(content)
    write_json(args.out / "card.json", card)
    benchmark = args.benchmark.read_text() if args.benchmark is not None else ""
    with atomic_path(args.out / "README.md") as tmp:
        tmp.write_text(card_markdown(card, benchmark))
    print(json.dumps({k: card[k] for k in ("best_step", "steps_trained", "wall_time_s")}))


if __name__ == "__main__":
    main()
