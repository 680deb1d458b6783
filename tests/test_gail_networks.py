"""GAIL's torch side (training/adversarial.py): discriminator, reward convention, absorbing states, actor trunk."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from training_fixtures import synthetic_data, tiny_config  # noqa: F401  (a fixture)
from training.adversarial import (
    ABSORBING_KINDS,
    ActorCriticFeatures,
    Discriminator,
    absorbing_return,
    discriminator_loss,
    gail_reward,
    train_discriminator,
)
from training.data import load_episode_dataset
from training.modeling import StagePolicyModel, squash_controls
from training.processing import Normalizer

NO_ABSORBING = torch.zeros(len(ABSORBING_KINDS))


def _vectors(dataset, normalizer, indices):
    names = [n for n in dataset.observation_spec if n != "bev"]
    return normalizer.normalize_observation({n: torch.from_numpy(dataset.observations[n][indices]) for n in names})


@pytest.fixture(scope="module")
def demo(synthetic_data):
    dataset = load_episode_dataset(synthetic_data.data_dir)
    arrays = dataset.gather(np.arange(dataset.num_samples))
    normalizer = Normalizer.fit(arrays["observation"], dataset.observation_spec, arrays["trajectory"],
                                arrays["trajectory_valid"], 1e-2)
    return dataset, normalizer


def _random_controls(rng, count):
    return torch.from_numpy(np.stack([rng.uniform(-1, 1, count), rng.uniform(0, 1, count), rng.uniform(0, 1, count)],
                                     axis=1).astype(np.float32))


def test_discriminator_separates_expert_from_random_actions(demo):
    """Same observations, expert controls vs uniformly random ones: held-out accuracy well above chance."""
    torch.manual_seed(0)
    dataset, normalizer = demo
    rng = np.random.default_rng(0)
    order = rng.permutation(dataset.num_samples)
    train, test = order[: len(order) * 3 // 4], order[len(order) * 3 // 4:]
    shapes = {n: tuple(e["shape"]) for n, e in dataset.observation_spec.items() if n != "bev"}
    discriminator = Discriminator(shapes, hidden_dim=32, layers=3)
    optimizer = torch.optim.Adam(discriminator.parameters(), lr=3e-3)
    controls = torch.from_numpy(dataset.controls)

    def sides(rows):
        observation = _vectors(dataset, normalizer, rows)
        return (observation, controls[rows]), (observation, _random_controls(rng, len(rows)))

    expert, random = sides(train)
    train_discriminator(discriminator, optimizer, expert, random, NO_ABSORBING, NO_ABSORBING, updates=150,
                        batch_size=64, rng=rng)
    expert, random = sides(test)
    held_out = train_discriminator(discriminator, optimizer, expert, random, NO_ABSORBING, NO_ABSORBING, updates=0,
                                   batch_size=64, rng=rng)
    assert held_out["fresh_accuracy"] > 0.9 and held_out["loss"] is None
    with torch.no_grad():
        expert_logits = discriminator(expert[0], expert[1])
    random_logits = held_out["generator_logits"]
    # The reward is larger on the expert's actions: the convention "positive = expert-like".
    assert float(gail_reward(expert_logits, 5.0).mean()) > 1.0 > -1.0 > float(gail_reward(random_logits, 5.0).mean())


def test_gail_reward_is_the_clipped_logit_and_always_finite():
    logits = torch.tensor([-1e30, -3.0, 0.0, 2.0, 1e30, float("inf"), float("-inf")])
    reward = gail_reward(logits, reward_clip=5.0)
    assert torch.isfinite(reward).all()
    assert reward.tolist() == [-5.0, -3.0, 0.0, 2.0, 5.0, 5.0, -5.0]
    # log D - log(1 - D) for D = sigmoid(logit): the documented definition, on unclipped values.
    d = torch.sigmoid(torch.tensor([-3.0, 0.5, 2.0]))
    assert torch.allclose(gail_reward(torch.tensor([-3.0, 0.5, 2.0]), 5.0), torch.log(d) - torch.log1p(-d), atol=1e-5)


def test_absorbing_return_is_the_discounted_rest_of_the_horizon():
    assert absorbing_return(2.0, 3, 0.9) == pytest.approx(2.0 * (0.9 + 0.81 + 0.729))
    assert absorbing_return(-1.0, 0, 0.99) == 0.0 and absorbing_return(-1.0, -5, 0.99) == 0.0
    assert absorbing_return(1.5, 4, 1.0) == pytest.approx(6.0)


def test_absorbing_logits_learn_which_episode_ends_the_expert_has():
    """Expert episodes all end `completed`, the generator's all `failed`: ℓ_completed > 0 > ℓ_failed."""
    discriminator = Discriminator({"ego": (3,)}, hidden_dim=8, layers=2)
    optimizer = torch.optim.Adam([discriminator.absorbing_logits], lr=0.1)
    expert_share = torch.tensor([0.01, 0.0])
    generator_share = torch.tensor([0.0, 0.02])
    logits = torch.zeros(4)
    for _ in range(60):
        terms = discriminator_loss(discriminator, logits, logits, expert_share, generator_share)
        optimizer.zero_grad()
        terms["loss"].backward()
        optimizer.step()
    completed, failed = discriminator.absorbing_logits.tolist()
    assert completed > 1.0 and failed < -1.0
    assert ABSORBING_KINDS == ("completed", "failed")


def test_actor_features_are_the_bc_trunk_and_its_control_head_gives_the_bc_controls(synthetic_data, demo):
    """PPO's actor = BC's network: squash(control_head(control_features)) is exactly the model's controls."""
    dataset, normalizer = demo
    model = StagePolicyModel(tiny_config(variant="gail"), dataset.observation_spec).eval()
    features = ActorCriticFeatures(model, normalizer, value_hidden_dim=16)
    raw = {n: torch.from_numpy(v[:5]) for n, v in dataset.observations.items()}
    with torch.no_grad():
        out = features(raw)
        assert out.shape == (5, features.features_dim) and features.features_dim == model.config.hidden_dim + 16
        controls = squash_controls(model.control_head(out[:, : features.actor_dim]))
        expected = model(normalizer.normalize_observation(raw)).controls
    assert torch.allclose(controls, expected, atol=1e-6)
    assert math.isclose(float(controls[:, 0].abs().max()), float(expected[:, 0].abs().max()), rel_tol=1e-6)
