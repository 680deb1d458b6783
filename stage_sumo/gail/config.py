"""GAIL's run configuration: one documented, validated dataclass (saved in the checkpoint)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from stage_sumo.errors import UserError

#: Fields a resumed run may change; any other difference from the checkpoint is an error.
RESUMABLE_FIELDS = ("total_env_steps", "checkpoint_interval_rollouts", "num_envs")


@dataclass
class GailConfig:
    """Everything that shapes a GAIL run besides the network (that is the BC network's StageConfig).

    Budget
    ------
    total_env_steps: simulator steps of the generator, over all env processes (rounded up to
        whole rollouts of num_envs * rollout_steps).
    num_envs: simulator processes (libsumo runs one simulation per process): SubprocVecEnv.
    scenarios: the scenarios rollouts cycle through (empty: those of the demonstrations).

    PPO (stable-baselines3), on the raw (pre-tanh/sigmoid) controls
    ---
    rollout_steps: steps per env per rollout (PPO's n_steps).
    ppo_epochs, ppo_batch_size: PPO's n_epochs, batch_size.
    learning_rate: PPO's Adam step (small: Adam moves every weight of the transformer by about
        this per step, and a warm-started actor must not be thrown away).
    target_kl: PPO stops a rollout's epochs once the approximate KL to the rollout's policy
        exceeds 1.5x this (SB3's target_kl): the trust region that keeps one update from
        undoing the warm start.
    value_warmup_rollouts: the first rollouts train the critic only (actor frozen): GAE with an
        untrained critic is noise, and noise is what the first updates would otherwise follow.
    gamma, gae_lambda, clip_range, entropy_coef, value_coef, max_grad_norm: as PPO.
    initial_action_std: std of the Gaussian over the raw controls at the start (raw 0 = steer 0,
        throttle/brake 0.5; tanh/sigmoid slope there is 1 / 0.25).
    raw_action_limit: raw controls are clipped to ±this before squashing (tanh(6) = 0.99999).
    value_hidden_dim: width of the critic's MLP over the vector observations.

    Discriminator
    -------------
    disc_hidden_dim, disc_layers: its MLP.
    disc_learning_rate, disc_batch_size: Adam, samples per side per step.
    disc_updates_per_rollout: discriminator steps after each rollout.
    reward_clip: |GAIL reward| <= this per step (the logit, see training/adversarial.py).

    Warm start
    ----------
    bc_warm_start: start the actor from a BC checkpoint (trained on the same demonstrations).
    bc_steps: optimiser steps of that BC run when `stage-sumo gail` trains it itself.

    seed: seeds PPO, the discriminator batches and the rollout episodes.
    checkpoint_interval_rollouts: write last.pt every this many rollouts (and at the end).
    """

    total_env_steps: int = 40_000
    num_envs: int = 2
    scenarios: tuple[str, ...] = ()

    rollout_steps: int = 512
    ppo_epochs: int = 4
    ppo_batch_size: int = 64
    learning_rate: float = 3e-5
    target_kl: float = 0.02
    value_warmup_rollouts: int = 2
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    entropy_coef: float = 0.0
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    initial_action_std: float = 0.25
    raw_action_limit: float = 6.0
    value_hidden_dim: int = 256

    disc_hidden_dim: int = 256
    disc_layers: int = 3
    disc_learning_rate: float = 3e-4
    disc_batch_size: int = 256
    disc_updates_per_rollout: int = 8
    reward_clip: float = 5.0

    bc_warm_start: bool = True
    bc_steps: int = 1500

    seed: int = 0
    checkpoint_interval_rollouts: int = 2

    def __post_init__(self) -> None:
        self.scenarios = tuple(self.scenarios)
        for name in ("total_env_steps", "num_envs", "rollout_steps", "ppo_epochs", "ppo_batch_size",
                     "value_hidden_dim", "disc_hidden_dim", "disc_layers", "disc_batch_size",
                     "disc_updates_per_rollout", "bc_steps", "checkpoint_interval_rollouts"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise UserError(f"GAIL config field '{name}' must be a positive integer, got {value!r}")
        if not isinstance(self.value_warmup_rollouts, int) or self.value_warmup_rollouts < 0:
            raise UserError(f"GAIL config field 'value_warmup_rollouts' must be an integer >= 0, "
                            f"got {self.value_warmup_rollouts!r}")
        for name in ("learning_rate", "target_kl", "disc_learning_rate", "initial_action_std", "raw_action_limit",
                     "reward_clip", "clip_range"):
            if not getattr(self, name) > 0:
                raise UserError(f"GAIL config field '{name}' must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.gamma <= 1 or not 0 < self.gae_lambda <= 1:
            raise UserError("GAIL config fields 'gamma' and 'gae_lambda' must be in (0, 1]")
        if self.ppo_batch_size > self.rollout_steps * self.num_envs:
            raise UserError(f"ppo_batch_size {self.ppo_batch_size} exceeds a rollout "
                            f"({self.rollout_steps} x {self.num_envs} envs)")

    @property
    def rollout_size(self) -> int:
        return self.rollout_steps * self.num_envs

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["scenarios"] = list(self.scenarios)
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "GailConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = [k for k in values if k not in known]
        if unknown:
            raise UserError(f"unknown GAIL config field '{unknown[0]}'")
        return cls(**values)
