"""Weights files: safetensors (no pickle) with the architecture's config in the metadata."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save

from scanalign.errors import InputError
from scanalign.io.atomic import write_bytes
from scanalign.net.config import InvNetConfig, PoseNetConfig, config_from_dict, config_to_dict
from scanalign.net.flow2pose import Flow2PoseNet

FORMAT = "scanalign.flow2pose/1"


def weights_sha256(path: Path) -> str:
    """The sha256 (hex) of a weights file: what a card or a fine-tuning run names it by."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def save_weights(model: Flow2PoseNet, path: Path, info: dict[str, str] | None = None) -> None:
    """Write the model's state dict and config to `path` atomically.

    info: extra string metadata (e.g. the training step), read back by `read_metadata`.
    """
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    metadata = {**(info or {}), "format": FORMAT,
                "config": json.dumps(config_to_dict(model.flow_config, model.pose_config))}
    write_bytes(Path(path), _sorted_header(save(tensors, metadata=metadata)))


def _sorted_header(data: bytes) -> bytes:
    """The safetensors file with its JSON header's keys sorted: safetensors writes the
    metadata in a hash map's order, which varies from run to run, so the same weights
    would not give the same bytes. The header stays space-padded to 8 bytes, as the
    format asks."""
    length = int.from_bytes(data[:8], "little")
    header = json.loads(data[8:8 + length])
    text = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + data[8 + length:]


def read_metadata(path: Path) -> dict[str, str]:
    """The file's string metadata; InputError if it is not a scanalign weights file."""
    path = Path(path)
    metadata, _ = _read(path, tensors=False)
    return metadata


def load_weights(path: Path, model: Flow2PoseNet | None = None,
                 device: torch.device | str = "cpu") -> Flow2PoseNet:
    """Load a weights file into `model`, or into a new model built from its config.

    Raises InputError naming the file when it is missing, truncated, not safetensors,
    has no scanalign config, does not match the model's keys and shapes, or holds
    non-finite values.
    """
    path = Path(path)
    metadata, state = _read(path, tensors=True, device=device)
    if model is None:
        model = Flow2PoseNet(*_config(path, metadata))
    _check_matches(path, state, model.state_dict())
    broken = sorted(k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all())
    if broken:
        raise InputError(f"{path}: non-finite values (NaN or inf) in {len(broken)} tensor(s), "
                         f"e.g. {broken[0]}: a diverged or damaged training")
    model.load_state_dict(state)
    return model.to(device)


def read_config(path: Path) -> tuple[InvNetConfig, PoseNetConfig]:
    """The network configuration a weights file was made with; InputError if it has none
    that parses."""
    path = Path(path)
    return _config(path, read_metadata(path))


def _config(path: Path, metadata: dict[str, str]) -> tuple[InvNetConfig, PoseNetConfig]:
    try:
        return config_from_dict(json.loads(metadata["config"]))
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        raise InputError(f"{path}: invalid config in its metadata ({exc})") from exc


def _read(path: Path, tensors: bool, device: torch.device | str = "cpu"):
    """(metadata, state dict or None) of a safetensors file, with InputError on any fault."""
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a weights file")
    if not path.is_file():
        raise InputError(f"{path}: no such weights file")
    try:
        with safe_open(str(path), framework="pt", device=str(device)) as f:
            metadata = f.metadata() or {}
            state = {k: f.get_tensor(k) for k in f.keys()} if tensors else None
    except (SafetensorError, OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable safetensors weights file ({exc})") from exc
    if metadata.get("format") != FORMAT or "config" not in metadata:
        raise InputError(f"{path}: not a scanalign Flow2PoseNet weights file "
                         f"(metadata format {metadata.get('format')!r}, expected {FORMAT!r})")
    return metadata, state


def _check_matches(path: Path, state: dict, expected: dict) -> None:
    """InputError listing missing/unexpected keys and shape mismatches, if any."""
    missing = sorted(expected.keys() - state.keys())
    unexpected = sorted(state.keys() - expected.keys())
    shapes = [f"{k} {tuple(state[k].shape)} vs {tuple(v.shape)}"
              for k, v in expected.items() if k in state and state[k].shape != v.shape]
    # Loading would cast a float64 or integer tensor silently: not weights this model made.
    dtypes = [f"{k} {state[k].dtype} vs {v.dtype}"
              for k, v in expected.items() if k in state and state[k].dtype != v.dtype]
    if missing or unexpected or shapes or dtypes:
        faults = [f"{label}: {', '.join(items[:3])}{' ...' if len(items) > 3 else ''}"
                  for label, items in (("missing", missing), ("unexpected", unexpected),
                                       ("shape file vs model", shapes),
                                       ("type file vs model", dtypes)) if items]
        raise InputError(f"{path}: weights of another architecture ({'; '.join(faults)})")
