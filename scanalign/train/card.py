"""The weights card: what a shipped weights file is and how it was made, from the run's
own files (config.json, metrics.jsonl, the dataset's dataset.json), never typed by hand.

    python -m scanalign.train.card RUN OUT --command "scanalign train ..." [--command ...]

copies RUN/best.safetensors to OUT/flow2pose.safetensors and writes OUT/card.json.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
from pathlib import Path

import torch

from scanalign import __version__
from scanalign.io.atomic import atomic_path, write_json
from scanalign.io.dataset import read_manifest
from scanalign.net.weights import read_metadata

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


def build_card(run: Path, commands: list[str]) -> dict:
    config = json.loads((run / "config.json").read_text())
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line]
    validations = [r for r in records if "validation" in r]
    metadata = read_metadata(run / "best.safetensors")
    best_step = int(metadata["step"])
    return {
        "weights": WEIGHTS_NAME,
        "sha256": hashlib.sha256((run / "best.safetensors").read_bytes()).hexdigest(),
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
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--command", action="append", default=[], help="a command that made it")
    args = parser.parse_args()
    card = build_card(args.run, args.command)
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / WEIGHTS_NAME) as tmp:
        shutil.copyfile(args.run / "best.safetensors", tmp)
    write_json(args.out / "card.json", card)
    print(json.dumps({k: card[k] for k in ("best_step", "steps_trained", "wall_time_s")}))


if __name__ == "__main__":
    main()
