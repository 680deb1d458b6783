"""The decoder's style input in training: the episode's mean style value (StageConfig.style_condition)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from training_fixtures import dataset, pairs, synthetic_data, tiny_config  # noqa: F401  (pytest fixtures)

from training.checkpoint import checkpoint_config_values, load_checkpoint
from training.data import BatchSampler, split_dataset
from training.modeling import StagePolicyModel
from training.processing import Normalizer
from training.train import batch_tensors, episode_style_values, forward_and_loss, raw_style_values, train

CPU = torch.device("cpu")


def _setup(dataset, pairs, **overrides):
    config = tiny_config(variant="stage", **overrides)
    torch.manual_seed(0)
    model = StagePolicyModel(config, dataset.observation_spec)
    arrays = dataset.gather(np.arange(dataset.num_samples), images=False)
    normalizer = Normalizer.fit(arrays["observation"], dataset.observation_spec, arrays["trajectory"],
                                arrays["trajectory_valid"], config.min_std, controls=arrays["controls"])
    split = split_dataset(dataset, config.val_fraction, config.seed, pairs)
    plan = BatchSampler(dataset, split.train_samples, split.train_pairs, config.batch_size,
                        config.pairs_per_batch(True), config.latent_dim, config.seed).plan(0)
    return config, model, normalizer, plan, batch_tensors(dataset, plan.samples, CPU)


def test_an_episode_condition_reaches_the_token_and_leaves_the_style_head_to_the_preferences(dataset, pairs):
    """The imitation loss must not train V through the decoder: that path let V(x, a) tell the decoder
    whether the row it reproduces brakes, which the knob cannot tell it at inference."""
    config, model, normalizer, plan, batch = _setup(dataset, pairs, pref_weight=0.0, kl_weight=0.0)
    seen = []
    handle = model.modality_projection.register_forward_hook(lambda module, inputs, output: seen.append(inputs[0]))
    condition = torch.full((len(plan.samples),), 0.3)
    forward_and_loss(model, normalizer, batch, plan, config, condition).total.backward()
    handle.remove()
    assert torch.allclose(seen[0][:, 0], condition)
    head = model.modality_encoder.style_head
    assert head.weight.grad is None or not head.weight.grad.any()
    assert model.modality_projection.weight.grad.abs().sum() > 0  # the decoder still learns from the condition

    model.zero_grad(set_to_none=True)
    forward_and_loss(model, normalizer, batch, plan, config).total.backward()  # per-sample V(x, a): it does
    assert head.weight.grad.abs().sum() > 0

    model.zero_grad(set_to_none=True)
    with_pairs = tiny_config(variant="stage", kl_weight=0.0)
    forward_and_loss(model, normalizer, batch, plan, with_pairs, condition).total.backward()
    assert head.weight.grad.abs().sum() > 0  # ... and the preference loss trains V either way


def test_episode_style_values_are_the_mean_over_rows_spread_through_each_episode(dataset, pairs):
    config, model, normalizer, _, _ = _setup(dataset, pairs)
    episode = dataset.sample_episode()
    lengths = np.diff(dataset.episode_offsets)
    all_rows = np.arange(dataset.num_samples)
    values, _ = raw_style_values(model, normalizer, dataset, all_rows, CPU)
    whole = episode_style_values(model, normalizer, dataset, all_rows, int(lengths.max()), CPU)
    np.testing.assert_allclose(whole, np.bincount(episode, weights=values) / lengths, rtol=1e-6)

    first = dataset.episode_offsets[0]
    few = episode_style_values(model, normalizer, dataset, all_rows, 3, CPU)
    spread = first + np.round(np.linspace(0, lengths[0] - 1, 3)).astype(int)  # first, middle, last row
    assert few[0] == pytest.approx(values[spread].mean(), rel=1e-6)

    without_first = all_rows[episode != 0]
    partial = episode_style_values(model, normalizer, dataset, without_first, 1000, CPU)
    assert np.isnan(partial[0]) and np.isfinite(partial[1:]).all()
    assert model.training  # left as found


def test_training_keeps_the_table_it_conditioned_on_and_an_old_checkpoint_says_sample(synthetic_data, dataset,
                                                                                     tmp_path):
    config = tiny_config(max_steps=4, eval_interval=4, style_refresh_interval=2)
    train(synthetic_data.data_dir, synthetic_data.pairs_path, tmp_path / "run", config, progress=False)
    payload = load_checkpoint(tmp_path / "run" / "last.pt")
    table = payload["training_state"]["episode_style"]
    assert table.shape == (len(dataset.episode_ids),)
    train_episodes = set(payload["training_state"]["train_episodes"])
    trained = torch.tensor([e in train_episodes for e in dataset.episode_ids])
    assert table[trained].std() > 0 and (table[~trained] == 0).all()  # validation episodes never condition it
    assert payload["config"]["style_condition"] == "episode"
    old = {**payload, "config": {k: v for k, v in payload["config"].items() if k != "style_condition"}}
    assert checkpoint_config_values(old)["style_condition"] == "sample"
