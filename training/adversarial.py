"""GAIL's torch networks (Ho & Ermon, 2016): the actor/critic features and the discriminator.

```
 raw observation ──► Normalizer (as BC) ──► StagePolicyModel trunk (BEV CNN + vector tokens,
                                            transformer, control query) ──► actor features [hidden]
                                     └────► vector features ──► MLP ──► critic features [value_hidden_dim]
 actor features ──► action head (a copy of BC's control_head) ──► raw controls = mean of PPO's Gaussian
 raw controls ──► squash_controls ──► steer, throttle, brake (what the simulator and the demos hold)

 (normalised vector observation, controls) ──► discriminator MLP ──► logit ℓ(s, a)
 absorbing state of kind k (episode ended: completed / failed) ──► learned logit ℓ_k
```

* The actor is BC's network: the same observation encoders (imported from `modeling.py`) and,
  at export, the same checkpoint layout, so GAIL differs from BC only in how it learns, and a
  BC checkpoint warm-starts it exactly. The critic has its own small MLP (PPO's value loss
  never reaches the actor's trunk, which would otherwise unlearn the warm start).
* D(s, a) = σ(ℓ) is the probability that (s, a) is the expert's. It reads the vector
  observations and the controls, not the BEV, like the style encoder (`ModalityEncoder`): it is
  cheap to run every simulator step and cannot tell expert from generator by raster details.
* **Reward sign convention:** r(s, a) = log D − log(1 − D) = ℓ, clipped to ±`reward_clip`.
  Positive = expert-like. It has no constant sign, so it pays neither for surviving (the
  −log(1 − D) form does: a car that stalls until the time limit collects it every step) nor
  for ending early (the log D form: every step costs, so crashing is cheapest).
* **Episode ends** are absorbing states (Kostrikov et al., 2019, "DAC"): an episode that ends
  (`completed`, or `failed` = collision / off road / off route) enters an absorbing state of
  that kind, with its own learned logit ℓ_k and reward, in which it stays for the rest of a
  fixed horizon (the scenario's step limit). The discriminator learns ℓ_k from how often each
  kind ends expert and generator episodes, so crashing is as bad as the expert never doing it,
  and arriving is as good as the expert always doing it. Time-limit ends are truncations
  (bootstrapped by PPO), not absorbing.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

import torch
from torch import nn
from torch.nn import functional as F

from training.modeling import StagePolicyModel, _mlp, _numel
from training.processing import Normalizer

ABSORBING_KINDS = ("completed", "failed")
"""Absorbing states: an episode that reached the end of its route, or one that ended in a failure."""


class ActorCriticFeatures(nn.Module):
    """Raw observation -> [actor features (hidden_dim) | critic features (value_hidden_dim)]."""

    def __init__(self, model: StagePolicyModel, normalizer: Normalizer, value_hidden_dim: int = 256):
        super().__init__()
        self.model = model
        self.normalizer = normalizer
        self.actor_dim = model.config.hidden_dim
        self.critic_dim = value_hidden_dim
        self.vector_features = tuple(model.vector_shapes)
        in_dim = sum(_numel(shape) for shape in model.vector_shapes.values())
        self.value_encoder = nn.Sequential(_mlp(in_dim, value_hidden_dim, value_hidden_dim), nn.ReLU())

    @property
    def features_dim(self) -> int:
        return self.actor_dim + self.critic_dim

    def forward(self, observation: Mapping[str, torch.Tensor]) -> torch.Tensor:
        normalised = normalize(self.normalizer, observation)
        actor = self.model.control_features(normalised)
        batch = actor.shape[0]
        vectors = torch.cat([normalised[name].reshape(batch, -1) for name in self.vector_features], dim=1)
        return torch.cat([actor, self.value_encoder(vectors)], dim=1)


def normalize(normalizer: Normalizer, observation: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The Normalizer on whatever device the observation is (it moves its statistics once)."""
    device = next(iter(observation.values())).device
    if normalizer.trajectory_mean.device != device:
        normalizer.to(device)
    return normalizer.normalize_observation(observation)


class Discriminator(nn.Module):
    """ℓ(s, a): logit of "this (observation, controls) pair is the expert's"; ℓ_k for absorbing states."""

    def __init__(self, vector_shapes: Mapping[str, tuple[int, ...]], hidden_dim: int = 256, layers: int = 3,
                 num_controls: int = 3):
        super().__init__()
        self.vector_features = tuple(vector_shapes)
        in_dim = sum(_numel(shape) for shape in vector_shapes.values()) + num_controls
        self.body = _mlp(in_dim, hidden_dim, 1, layers)
        self.absorbing_logits = nn.Parameter(torch.zeros(len(ABSORBING_KINDS)))

    def forward(self, normalised_observation: Mapping[str, torch.Tensor], controls: torch.Tensor) -> torch.Tensor:
        """[B] logits; `normalised_observation` holds at least the vector features (the BEV is not read)."""
        batch = controls.shape[0]
        parts = [normalised_observation[name].reshape(batch, -1) for name in self.vector_features]
        return self.body(torch.cat(parts + [controls], dim=1)).squeeze(1)


def gail_reward(logits: torch.Tensor, reward_clip: float) -> torch.Tensor:
    """r = log D − log(1 − D) = ℓ, clipped to ±reward_clip: positive = expert-like (see the module docstring)."""
    return logits.clamp(-reward_clip, reward_clip)


def absorbing_return(absorbing_reward: float, steps_left: int, gamma: float) -> float:
    """Discounted reward of staying in an absorbing state for the rest of the horizon: Σ_{k=1..n} γ^k r."""
    n = max(int(steps_left), 0)
    if gamma >= 1.0:
        return absorbing_reward * n
    return absorbing_reward * gamma * (1.0 - gamma ** n) / (1.0 - gamma)


def discriminator_loss(discriminator: Discriminator, expert_logits: torch.Tensor, generator_logits: torch.Tensor,
                       expert_absorbing: torch.Tensor, generator_absorbing: torch.Tensor) -> dict[str, torch.Tensor]:
    """Binary cross-entropy, expert = 1, generator = 0, over transitions and absorbing states.

    `expert_absorbing` / `generator_absorbing` [len(ABSORBING_KINDS)]: the share of each side's
    samples that are absorbing states of each kind (one per ended episode). The absorbing terms
    are their exact expectation (a learned scalar each), so rare episode ends get no sampling noise.
    Returns the loss and the accuracies (logit > 0 counts as "expert") of this batch.
    """
    ones, zeros = torch.ones_like(expert_logits), torch.zeros_like(generator_logits)
    expert_share = 1.0 - expert_absorbing.sum()
    generator_share = 1.0 - generator_absorbing.sum()
    transition = (expert_share * F.binary_cross_entropy_with_logits(expert_logits, ones)
                  + generator_share * F.binary_cross_entropy_with_logits(generator_logits, zeros))
    ell = discriminator.absorbing_logits
    absorbing = (expert_absorbing * F.softplus(-ell) + generator_absorbing * F.softplus(ell)).sum()
    loss = 0.5 * (transition + absorbing)
    expert_accuracy = (expert_logits > 0).float().mean()
    generator_accuracy = (generator_logits < 0).float().mean()
    return {"loss": loss, "expert_accuracy": expert_accuracy, "generator_accuracy": generator_accuracy,
            "accuracy": 0.5 * (expert_accuracy + generator_accuracy)}



def train_discriminator(discriminator: Discriminator, optimizer: torch.optim.Optimizer,
                        expert: tuple[Mapping[str, torch.Tensor], torch.Tensor],
                        generator: tuple[Mapping[str, torch.Tensor], torch.Tensor], expert_absorbing: torch.Tensor,
                        generator_absorbing: torch.Tensor, updates: int, batch_size: int,
                        rng: np.random.Generator) -> dict:
    """Measure D on a fresh generator rollout (against as many expert samples), then train it on it.

    `expert` / `generator`: (normalised vector observations [N, ...], controls [N, 3]). Returns
    the fresh (pre-update) accuracies, the mean training loss and the fresh generator logits.
    """
    (expert_observation, expert_controls), (generator_observation, generator_controls) = expert, generator
    expert_count, generator_count = expert_controls.shape[0], generator_controls.shape[0]

    def logits(observation, controls, rows):
        return discriminator({k: v[rows] for k, v in observation.items()}, controls[rows])

    with torch.no_grad():
        held_out = torch.from_numpy(rng.integers(0, expert_count, generator_count))
        every = torch.arange(generator_count)
        generator_logits = logits(generator_observation, generator_controls, every)
        fresh = discriminator_loss(discriminator, logits(expert_observation, expert_controls, held_out),
                                   generator_logits, expert_absorbing, generator_absorbing)
    losses = []
    for _ in range(updates):
        e = torch.from_numpy(rng.integers(0, expert_count, batch_size))
        g = torch.from_numpy(rng.integers(0, generator_count, batch_size))
        terms = discriminator_loss(discriminator, logits(expert_observation, expert_controls, e),
                                   logits(generator_observation, generator_controls, g),
                                   expert_absorbing, generator_absorbing)
        optimizer.zero_grad(set_to_none=True)
        terms["loss"].backward()
        optimizer.step()
        losses.append(float(terms["loss"].detach()))
    return {"loss": float(np.mean(losses)) if losses else None, "fresh_accuracy": float(fresh["accuracy"]),
            "fresh_expert_accuracy": float(fresh["expert_accuracy"]),
            "fresh_generator_accuracy": float(fresh["generator_accuracy"]), "generator_logits": generator_logits}
