"""A small real checkpoint for closed-loop tests: the trainer's tiny preset on its synthetic dataset."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from training.cli import main as train_main
from training.synthetic import write_synthetic_data


def tiny_checkpoint(root: Path, variant: str = "stage") -> Path:
    data = write_synthetic_data(root / "synthetic", episodes=6, steps=40)
    out = root / f"ckpt_{variant}"
    code = train_main([str(data.data_dir), "--pairs", str(data.pairs_path), "--out", str(out),
                       "--config", "tiny", "--variant", variant, "--max-steps", "2"])
    assert code == 0
    return out / "last.pt"


class RecordingPolicy:
    """The real policy, recording the style of every call (what the driver actually asked for)."""

    def __init__(self, policy):
        self.policy = policy
        self.styles: list[float] = []

    def __getattr__(self, name):
        return getattr(self.policy, name)

    def act(self, observation, style=0.0):
        self.styles.append(float(style))
        return self.policy.act(observation, style)

    def act_batch(self, observation, style):
        self.styles.append(float(np.atleast_1d(style)[0]))
        return self.policy.act_batch(observation, style)
