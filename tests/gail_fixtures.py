"""A tiny real GAIL run for tests: synthetic demonstrations, two SUMO processes, the tiny network."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from stage_sumo.gail.config import GailConfig
from stage_sumo.gail.train import train_gail
from training.synthetic import write_synthetic_data

TINY_ENV_STEPS = 2048


def tiny_gail_config(**overrides) -> GailConfig:
    values = dict(total_env_steps=TINY_ENV_STEPS, num_envs=2, rollout_steps=128, ppo_epochs=2, ppo_batch_size=64,
                  value_hidden_dim=32, disc_hidden_dim=32, disc_batch_size=64, disc_updates_per_rollout=2,
                  bc_warm_start=False, value_warmup_rollouts=1, checkpoint_interval_rollouts=4)
    return GailConfig(**{**values, **overrides})


@dataclass
class GailRun:
    data_dir: Path
    out_dir: Path
    summary: dict

    @property
    def checkpoint(self) -> Path:
        return self.out_dir / "last.pt"


def tiny_gail_run(root: Path) -> GailRun:
    torch.set_num_threads(1)
    data = write_synthetic_data(root / "demo", episodes=6, steps=40)
    out = root / "gail"
    summary = train_gail(data.data_dir, out, tiny_gail_config(), network_spec="tiny", progress=False)
    return GailRun(data.data_dir, out, summary)
