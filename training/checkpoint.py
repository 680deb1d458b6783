"""Checkpoint files: self-contained, versioned, written atomically, validated on read.

A checkpoint (`best.pt`, `last.pt`) is a `torch.save` of a dict of plain types and tensors
only, so it loads with `torch.load(weights_only=True)` (no pickled code runs on load):

  format "stage-sumo-checkpoint", format_version 1
  variant, config (every StageConfig field), observation_spec, chunk_size
  normalization     per-feature mean/std (training split), see processing.Normalizer
  style_calibration {"kind": "continuous", "raw_low", "raw_high", "percentiles"} |
                    {"kind": "discrete", "score_thresholds"} | {"kind": "none"}
  model_state       the network's weights (StagePolicyModel.state_dict())
  training_state    step, optimizer, scheduler, torch RNG, best_val_loss (what `--resume` needs;
                    the inference API ignores them), and `train_episodes` / `val_episodes`: the
                    episode ids the model saw. Every checkpoint keeps the ids, the bundled one
                    included: they are what `stage-sumo eval` checks its seeds against.
  metrics           the validation metrics at the time of writing
  sha256            digest of everything above: a flipped byte is an error, not a wrong weight
"""

from __future__ import annotations

import hashlib
import os
import uuid
import zipfile
from pathlib import Path
from typing import Any

import torch

from training.errors import CheckpointError

CHECKPOINT_FORMAT = "stage-sumo-checkpoint"
CHECKPOINT_FORMAT_VERSION = 1
REQUIRED_KEYS = ("format", "format_version", "variant", "config", "observation_spec", "normalization",
                 "style_calibration", "model_state", "training_state", "sha256")
DIGEST_KEY = "sha256"


def payload_digest(payload: Any) -> str:
    """SHA-256 over the whole content (every tensor's bytes, every value), ignoring the digest itself.

    torch.load does not verify the zip records' checksums, so a flipped byte inside a tensor
    would otherwise load silently as a wrong weight or optimiser moment.
    """
    digest = hashlib.sha256()
    _update_digest(digest, {k: v for k, v in payload.items() if k != DIGEST_KEY})
    return digest.hexdigest()


def _update_digest(digest: "hashlib._Hash", value: Any) -> None:
    if isinstance(value, torch.Tensor):
        tensor = value.detach().cpu().contiguous()
        digest.update(f"T{tensor.dtype}{tuple(tensor.shape)}".encode())
        if tensor.numel():
            digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    elif isinstance(value, dict):
        digest.update(f"D{len(value)}".encode())
        for key in sorted(value, key=repr):
            digest.update(repr(key).encode())
            _update_digest(digest, value[key])
    elif isinstance(value, (list, tuple)):
        digest.update(f"L{len(value)}".encode())
        for item in value:
            _update_digest(digest, item)
    else:
        digest.update(repr(value).encode())


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write atomically: a temporary file in the same directory, fsync, then os.replace.

    A reader (or a crash) never sees a half-written best.pt / last.pt.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_FORMAT_VERSION, **payload}
    payload[DIGEST_KEY] = payload_digest(payload)
    temporary = path.parent / f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
    # os.open with 0o666 (not mkstemp's 0o600): the checkpoint gets the user's umask like any other file.
    handle = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(handle, "wb") as stream:
            torch.save(payload, stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise
    return path


ZIP_MAGIC = b"PK\x03\x04"
"""torch.save writes a zip archive; a file that does not start with this was never a checkpoint."""


def _unreadable_reason(path: Path) -> str:
    """Why torch could not read `path`, in words a user can act on (torch's own messages are internal)."""
    with open(path, "rb") as handle:
        head = handle.read(len(ZIP_MAGIC))
    if head != ZIP_MAGIC:
        return "not a checkpoint: it is not a PyTorch file (a checkpoint is the best.pt or last.pt of `stage-sumo train`)"
    if not zipfile.is_zipfile(path):
        return (f"truncated: the archive's end is missing ({path.stat().st_size} bytes); copy it again, "
                "or use the other checkpoint of its run")
    return "corrupted: the archive's content cannot be read; copy it again, or use the other checkpoint of its run"


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read and validate a checkpoint; any problem is a CheckpointError naming the file."""
    path = Path(path)
    if path.is_dir():
        hint = next((f" (did you mean {path / name}?)" for name in ("best.pt", "last.pt") if (path / name).is_file()), "")
        raise CheckpointError(f"{path}: is a directory, not a checkpoint file{hint}")
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # torch raises many types for a damaged zip/pickle  # noqa: BLE001
        raise CheckpointError(f"{path}: {_unreadable_reason(path)}") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a stage-sumo checkpoint (field 'format' should be {CHECKPOINT_FORMAT!r})")
    if payload.get("format_version") != CHECKPOINT_FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format_version {payload.get('format_version')!r}; this version "
                              f"reads {CHECKPOINT_FORMAT_VERSION} (retrain, or use the stage-sumo that wrote it)")
    for key in REQUIRED_KEYS:
        if key not in payload:
            raise CheckpointError(f"{path}: checkpoint field {key!r} is missing")
    if payload_digest(payload) != payload[DIGEST_KEY]:
        raise CheckpointError(f"{path}: the content does not match its SHA-256 digest; the file is corrupted")
    return payload


def checkpoint_config_values(payload: dict[str, Any]) -> dict[str, Any]:
    """The checkpoint's config fields; one written before `normalize_controls` existed emits bounded controls,
    one written before `style_condition` existed was conditioned on each sample's own style value."""
    values = dict(payload["config"])
    values.setdefault("normalize_controls", "controls" in payload.get("normalization", {}))
    values.setdefault("style_condition", "sample")
    return values


SEEN_EPISODE_KEYS = ("train_episodes", "val_episodes", "inherited_episodes")
"""The `training_state` lists whose episode ids the weights saw (the seed guard refuses them all)."""


def seen_episode_ids(training_state: dict) -> set[str]:
    """Every episode id a checkpoint's weights were trained or validated on, this run's or inherited."""
    return {str(e) for key in SEEN_EPISODE_KEYS for e in (training_state.get(key) or [])}


# --- the two halves of a training run's checkpoint: what `train` writes, and how `--resume` restores it
def training_payload(*, config, observation_spec: dict, normalizer, style_calibration: dict, model, optimizer,
                     scheduler, step: int, best_val_loss: float, device: torch.device, provenance: dict[str, Any],
                     metrics: dict[str, Any]) -> dict[str, Any]:
    """The payload `save_checkpoint` writes during training (each key: this module's docstring).

    `provenance`: what the run was trained on and how, kept in `training_state` after the resume state:
    train_episodes, val_episodes and inherited_episodes (the episode ids `check_unseen` reads; inherited: seen
    by a warm start's initial weights, `train.inherited_episodes`), data_dir, pairs_path, scores_path,
    world_size, init_from.
    """
    return {
        "variant": config.variant,
        "config": config.to_dict(),
        "observation_spec": observation_spec,
        "chunk_size": config.chunk_size,
        "normalization": normalizer.state_dict(),
        "style_calibration": style_calibration,
        "model_state": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "training_state": {
            "step": step,
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state(device) if device.type == "cuda" else None,
            "best_val_loss": best_val_loss,
            **provenance,
        },
        "metrics": metrics,
    }


def snapshot_payload(payload: dict[str, Any]) -> dict[str, Any]:
    """A training payload without the optimiser and the schedule: weights to drive, not a run to resume."""
    return {**payload, "training_state": {k: v for k, v in payload["training_state"].items()
                                          if k not in ("optimizer", "scheduler")}}


def restore_training(saved: dict[str, Any], model, optimizer, scheduler, device: torch.device) -> tuple[int, float]:
    """Put a run back exactly where the checkpoint `saved` left it: weights, optimiser, schedule and RNG
    state. Returns (step, best validation loss) to continue from."""
    state = saved["training_state"]
    model.load_state_dict(saved["model_state"])
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    torch.set_rng_state(state["torch_rng"])
    if device.type == "cuda" and state.get("cuda_rng") is not None:
        torch.cuda.set_rng_state(state["cuda_rng"], device)
    return int(state["step"]), float(state["best_val_loss"])
