"""Per-channel control normalisation: statistics of the training split, floored std, through the checkpoint."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from training_fixtures import synthetic_data, tiny_config  # noqa: F401  (pytest fixture)

from training.checkpoint import DIGEST_KEY, load_checkpoint, save_checkpoint
from training.data import load_episode_dataset
from training.inference import load_policy
from training.processing import Normalizer
from training.train import train


def _controls_of(data_dir, episodes) -> np.ndarray:
    manifest = json.loads((data_dir / "manifest.json").read_text())
    files = {e["episode_id"]: e["file"] for e in manifest["episodes"]}
    tables = [pq.read_table(data_dir / files[e], columns=["steer", "throttle", "brake"]).to_pandas() for e in episodes]
    return np.concatenate([t.to_numpy(np.float64) for t in tables])


def test_control_statistics_come_from_the_training_split_and_round_trip(synthetic_data, tmp_path):
    out = tmp_path / "ckpt"
    train(synthetic_data.data_dir, synthetic_data.pairs_path, out, tiny_config(max_steps=10), progress=False)
    payload = load_checkpoint(out / "last.pt")
    stats = payload["normalization"]["controls"]
    assert stats["channels"] == ["steer", "throttle", "brake"]
    train_controls = _controls_of(synthetic_data.data_dir, payload["training_state"]["train_episodes"])
    np.testing.assert_allclose(stats["mean"].numpy(), train_controls.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats["std"].numpy(), np.maximum(train_controls.std(0), 1e-2), rtol=1e-5, atol=1e-6)
    all_controls = _controls_of(synthetic_data.data_dir, payload["training_state"]["train_episodes"]
                                + payload["training_state"]["val_episodes"])
    assert not np.allclose(stats["mean"].numpy(), all_controls.mean(0), rtol=1e-6, atol=1e-7)  # validation left out

    # the policy un-standardises the network's output with exactly these statistics, then clips
    policy = load_policy(out / "last.pt")
    assert policy.config.normalize_controls and policy.normalizer.normalizes_controls
    dataset = load_episode_dataset(synthetic_data.data_dir)
    observation = {name: values[:5] for name, values in dataset.observations.items()}
    out_batch = policy.act_batch(observation, 0.3)
    with torch.inference_mode():
        raw = policy.model(policy.normalizer.normalize_observation({k: torch.from_numpy(v) for k, v in observation.items()}),
                           style_value=torch.from_numpy(policy.raw_style_value(np.full(5, 0.3)).astype(np.float32)))
    expected = raw.controls.numpy() * stats["std"].numpy() + stats["mean"].numpy()
    np.testing.assert_allclose(out_batch.steer, np.clip(expected[:, 0], -1, 1), atol=1e-5)
    np.testing.assert_allclose(out_batch.throttle, np.clip(expected[:, 1], 0, 1), atol=1e-5)
    np.testing.assert_allclose(out_batch.brake, np.clip(expected[:, 2], 0, 1), atol=1e-5)

    # the per-channel error report, in control units and in training-split stds
    val = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()
           if json.loads(line)["split"] == "val"][-1]
    for key in ("control_mae_per_channel", "control_mae_per_channel_std"):
        assert set(val[key]) == {"steer", "throttle", "brake"} and all(np.isfinite(v) for v in val[key].values())
    ratio = np.array([val["control_mae_per_channel_std"][c] / val["control_mae_per_channel"][c]
                      for c in ("steer", "throttle", "brake")])
    np.testing.assert_allclose(ratio, 1.0 / stats["std"].numpy(), rtol=1e-4)


def test_a_constant_channel_gets_the_floored_std_and_normalising_is_invertible():
    rng = np.random.default_rng(0)
    controls = np.stack([rng.normal(0, 0.004, 500), rng.uniform(0, 1, 500), np.zeros(500)], axis=1)
    normalizer = Normalizer.fit({}, {}, np.zeros((500, 10, 2)), np.full(500, 10), 1e-2, controls=controls)
    assert normalizer.control_std[0].item() == pytest.approx(1e-2) and normalizer.control_std[2].item() == pytest.approx(1e-2)
    x = torch.from_numpy(controls[:7]).float()
    again = Normalizer.from_state_dict(normalizer.state_dict())
    torch.testing.assert_close(again.denormalize_controls(normalizer.normalize_controls(x)), x)


def test_a_checkpoint_without_control_statistics_keeps_its_bounded_outputs(synthetic_data, tmp_path):
    """A checkpoint written before normalised controls existed (no `normalize_controls` in its config, no
    control statistics) loads with the bounded tanh/sigmoid heads it was trained with."""
    run = tmp_path / "old"
    train(synthetic_data.data_dir, synthetic_data.pairs_path, run, tiny_config(max_steps=2, normalize_controls=False),
          progress=False)
    payload = load_checkpoint(run / "last.pt")
    payload.pop(DIGEST_KEY)
    del payload["config"]["normalize_controls"]
    payload["normalization"].pop("controls", None)
    save_checkpoint(tmp_path / "old.pt", payload)
    policy = load_policy(tmp_path / "old.pt")
    assert not policy.config.normalize_controls and not policy.normalizer.normalizes_controls
    spec = policy.observation_spec
    observation = {name: np.zeros([3, *entry["shape"]], dtype=entry["dtype"]) for name, entry in spec.items()}
    out = policy.act_batch(observation, 0.0)
    assert np.all(np.abs(out.steer) <= 1) and np.all((out.throttle >= 0) & (out.throttle <= 1))


def test_init_from_starts_from_the_checkpoints_weights_and_normalisation(synthetic_data, tmp_path):
    first = tmp_path / "round0"
    train(synthetic_data.data_dir, synthetic_data.pairs_path, first, tiny_config(max_steps=10), progress=False)
    warm = tmp_path / "round1"
    # a vanishing learning rate: the warm-started run must still hold the weights it started from; what it
    # draws (correction_weight, batch size) and its schedule may differ from the first run, the network may not
    train(synthetic_data.data_dir, synthetic_data.pairs_path, warm,
          tiny_config(max_steps=10, learning_rate=1e-12, correction_weight=2.0, batch_size=8, lr_schedule="cosine"),
          progress=False,
          init_from=first / "last.pt")
    a, b = load_checkpoint(first / "last.pt"), load_checkpoint(warm / "last.pt")
    for name, tensor in a["model_state"].items():
        torch.testing.assert_close(tensor, b["model_state"][name], rtol=0, atol=1e-8)
    torch.testing.assert_close(a["normalization"]["controls"]["std"], b["normalization"]["controls"]["std"])
    assert b["training_state"]["init_from"] == str(first / "last.pt")
    assert sorted(p.name for p in (warm / "snapshots").iterdir()) == ["step_000010.pt"]


def test_a_warm_start_inherits_the_episodes_its_weights_saw(synthetic_data, tmp_path):
    """Warm-started on other data, the checkpoint still names the episodes of the run it started from, so the
    evaluation's seed guard refuses those seeds too (here: one the first run's data never held)."""
    from stage_sumo.evaluation.methods import training_episodes

    first = tmp_path / "round0"
    train(synthetic_data.data_dir, synthetic_data.pairs_path, first, tiny_config(max_steps=4), progress=False)
    earlier = load_checkpoint(first / "last.pt")
    earlier["training_state"]["train_episodes"] = earlier["training_state"]["train_episodes"] + ["straight__mixed__s424242"]
    save_checkpoint(first / "earlier.pt", earlier)
    warm = tmp_path / "round1"
    train(synthetic_data.data_dir, synthetic_data.pairs_path, warm, tiny_config(max_steps=4), progress=False,
          init_from=first / "earlier.pt")
    state = load_checkpoint(warm / "last.pt")["training_state"]
    assert state["inherited_episodes"] == ["straight__mixed__s424242"]
    assert ("straight", 424242) in training_episodes(warm / "last.pt")
    cold = load_checkpoint(first / "last.pt")["training_state"]
    assert cold["inherited_episodes"] == [] and ("straight", 424242) not in training_episodes(first / "last.pt")
