"""A warm start onto observations that gained elements (the bundled spec-2 model onto spec 5: the ego vector
[9] -> [17], the BEV's channels 4 -> 5).

The widened network must compute what the checkpoint computed (new inputs through zero weights, old inputs
with their old normalisation), the new elements get this run's statistics, training then uses them, and a
dataset that differs in any other way is refused with the checkpoint named.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from training_fixtures import grown_copy, synthetic_data, tiny_config  # noqa: F401  (pytest fixture)

from training.checkpoint import load_checkpoint
from training.data import load_episode_dataset
from training.errors import DatasetError
from training.inference import load_policy
from training.train import train

EXTRA = 3


def test_a_warm_start_widens_onto_appended_elements_and_keeps_the_function(synthetic_data, tmp_path):
    first = tmp_path / "spec4"
    train(synthetic_data.data_dir, synthetic_data.pairs_path, first, tiny_config(max_steps=10), progress=False)
    grown = grown_copy(synthetic_data.data_dir, tmp_path / "data17", {"ego": EXTRA, "bev": 1})
    still = tmp_path / "still"
    train(grown, synthetic_data.pairs_path, still, tiny_config(max_steps=4, learning_rate=1e-12), progress=False,
          init_from=first / "last.pt")

    old, new = load_policy(first / "last.pt"), load_policy(still / "last.pt")
    assert new.observation_spec["ego"]["shape"] == [9 + EXTRA] and new.observation_spec["bev"]["shape"][0] == 5
    dataset = load_episode_dataset(grown)
    wide = {name: values[:32] for name, values in dataset.observations.items()}
    narrow = dict(wide, ego=wide["ego"][:, :9], bev=wide["bev"][:, :4])
    for style in (-1.0, 0.0, 1.0):
        a, b = old.act_batch(narrow, style), new.act_batch(wide, style)
        for field in ("steer", "throttle", "brake"):
            np.testing.assert_allclose(getattr(a, field), getattr(b, field), atol=1e-5)

    # the old elements keep the checkpoint's statistics, the new ones get this run's training split's
    a_stats, b_stats = load_checkpoint(first / "last.pt")["normalization"], load_checkpoint(still / "last.pt")["normalization"]
    torch.testing.assert_close(b_stats["observation"]["ego"]["mean"][:9], a_stats["observation"]["ego"]["mean"])
    train_ids = set(load_checkpoint(still / "last.pt")["training_state"]["train_episodes"])
    manifest = json.loads((grown / "manifest.json").read_text())
    extra = np.concatenate([np.stack(pq.read_table(grown / e["file"], columns=["obs_ego"]).column(0).to_pylist())
                            for e in manifest["episodes"] if e["episode_id"] in train_ids])[:, 9:]
    np.testing.assert_allclose(b_stats["observation"]["ego"]["mean"][9:].numpy(), extra.mean(0), rtol=1e-4)

    # with a real learning rate the new inputs get weights: training uses them
    learnt = tmp_path / "learnt"
    train(grown, synthetic_data.pairs_path, learnt, tiny_config(max_steps=10), progress=False,
          init_from=first / "last.pt")
    weight = load_checkpoint(learnt / "last.pt")["model_state"]["vector_projections.ego.0.weight"]
    assert weight.shape[1] == 9 + EXTRA and float(weight[:, 9:].abs().max()) > 1e-4
    zero = load_checkpoint(still / "last.pt")["model_state"]["vector_projections.ego.0.weight"]
    assert float(zero[:, 9:].abs().max()) < 1e-6
    conv = load_checkpoint(learnt / "last.pt")["model_state"]["image_encoder.body.0.weight"]
    assert conv.shape[1] == 5 and float(conv[:, 4].abs().max()) > 1e-4  # the new channel is read too


def test_a_dataset_that_differs_otherwise_is_refused_naming_the_checkpoint(synthetic_data, tmp_path):
    first = tmp_path / "spec4"
    train(synthetic_data.data_dir, synthetic_data.pairs_path, first, tiny_config(max_steps=2), progress=False)
    other = grown_copy(synthetic_data.data_dir, tmp_path / "shrunk", {"ego": -2})
    with pytest.raises(DatasetError, match="spec4/last.pt: trained on observations shaped"):
        train(other, synthetic_data.pairs_path, tmp_path / "out", tiny_config(max_steps=2), progress=False,
              init_from=first / "last.pt")
