"""training: the STAGE trainer (style value + VAE action-modality module on a DETR-style policy).

Reads the episode dataset and the scorer's pairs (files only: never SUMO), writes
self-contained checkpoints, and serves them through the inference API:

    from training import load_policy
    policy = load_policy("ckpt/best.pt")
    out = policy.act(observation, style=0.5)

Training: `training.train.train(...)` or `stage-sumo train` (training.cli).

Importing this package is cheap; torch is imported when an API is first used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__all__ = ["load_policy", "Policy", "PolicyOutput", "PolicyBatchOutput", "set_inference_threads", "StageConfig", "load_config",
           "TrainingError", "control_window"]

_LAZY = {
    "load_policy": "training.inference",
    "Policy": "training.inference",
    "PolicyOutput": "training.inference",
    "PolicyBatchOutput": "training.inference",
    "set_inference_threads": "training.inference",
    "StageConfig": "training.configuration",
    "load_config": "training.configuration",
    "TrainingError": "training.errors",
    "control_window": "training.data",
}

if TYPE_CHECKING:  # pragma: no cover
    from training.configuration import StageConfig, load_config
    from training.data import control_window
    from training.errors import TrainingError
    from training.inference import Policy, PolicyBatchOutput, PolicyOutput, load_policy


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'training' has no attribute {name!r}")
