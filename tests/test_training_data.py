"""Training data: preference pairs keep their labels, and DDP ranks each get their share of the batch."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from training_fixtures import synthetic_data  # noqa: F401  (pytest fixture)

from training.data import BatchSampler, load_episode_dataset, load_pairs


@pytest.fixture(scope="module")
def dataset(synthetic_data):
    return load_episode_dataset(synthetic_data.data_dir)


def _write_pairs(path, rows):
    pd.DataFrame(rows, columns=["a_episode_id", "a_step", "b_episode_id", "b_step", "label"]).to_parquet(path)
    return path


def test_each_pair_keeps_its_own_label(dataset, tmp_path):
    e = dataset.episode_ids
    rows = [(e[0], 3, e[1], 5, 1.0),   # a is the more aggressive
            (e[2], 7, e[0], 1, 0.0),   # b is
            (e[1], 2, e[2], 2, 0.5),   # a tie
            (e[3], 0, e[4], 39, 1.0)]
    path = _write_pairs(tmp_path / "pairs.parquet", rows)
    offsets = dataset.episode_offsets

    def index(episode_id, step):  # sample i of episode k sits at offsets[k] + i
        return int(offsets[e.index(episode_id)] + step)

    pairs = load_pairs(path, dataset)  # ties left out by default
    kept = [rows[0], rows[1], rows[3]]
    assert pairs.a.tolist() == [index(r[0], r[1]) for r in kept]
    assert pairs.b.tolist() == [index(r[2], r[3]) for r in kept]
    assert pairs.label.tolist() == [1.0, 0.0, 1.0]
    with_ties = load_pairs(path, dataset, include_ties=True)
    assert with_ties.label.tolist() == [1.0, 0.0, 0.5, 1.0]
    assert with_ties.a.tolist() == [index(r[0], r[1]) for r in rows]


@pytest.mark.parametrize("world_size", [2, 3])
def test_each_rank_trains_on_its_share_of_the_global_batch(dataset, synthetic_data, world_size):
    pairs = load_pairs(synthetic_data.pairs_path, dataset)
    samples = np.arange(dataset.num_samples)
    batch_size, pairs_per_batch = 24, 6
    plans = [BatchSampler(dataset, samples, pairs, batch_size, pairs_per_batch, latent_dim=4, seed=7, rank=rank,
                          world_size=world_size).plan(step=3) for rank in range(world_size)]
    # Every rank sees the global counts, but holds only its share: together exactly one global batch.
    assert all(p.global_samples == batch_size and p.global_pairs == pairs_per_batch for p in plans)
    assert sum(len(p.samples) for p in plans) == batch_size
    assert sum(p.num_pairs for p in plans) == pairs_per_batch
    assert all(len(p.samples) == batch_size // world_size for p in plans)
    assert all(len(p.latent_noise) == len(p.samples) and len(p.pair_label) == p.num_pairs for p in plans)
    # A rank's pair samples are its first 2 * num_pairs samples: labelled pairs of the pairs file.
    known = {(int(a), int(b)): float(lab) for a, b, lab in zip(pairs.a, pairs.b, pairs.label)}
    for p in plans:
        k = p.num_pairs
        for a, b, label in zip(p.samples[:k], p.samples[k:2 * k], p.pair_label):
            assert known[(int(a), int(b))] == float(label)
    # The same (seed, step) gives the same batch; another step another one.
    again = BatchSampler(dataset, samples, pairs, batch_size, pairs_per_batch, latent_dim=4, seed=7, rank=0,
                         world_size=world_size)
    assert again.plan(3).samples.tolist() == plans[0].samples.tolist()
    assert again.plan(4).samples.tolist() != plans[0].samples.tolist()


def test_an_episode_shorter_than_a_rule_window_takes_the_median_score_a_longer_one_is_an_error(
        dataset, synthetic_data, tmp_path):
    """A 1-step episode (a conflict at the first step ends it) has no rule window, so no score: the
    median (the 'normal' class) stands in. An unscored episode that does have a window is still the
    error that the scores belong to another data directory."""
    from scoring.rules import default_rules_path
    from training.data import load_sample_scores
    from training.errors import DatasetError

    full = load_sample_scores(synthetic_data.scores_path, dataset)
    frame = pd.read_parquet(synthetic_data.scores_path)
    dropped = dataset.episode_ids[0]
    scores = tmp_path / "scores.parquet"
    frame[frame["episode_id"] != dropped].to_parquet(scores)
    with pytest.raises(DatasetError, match=f"episode '{dropped}' has no scores"):
        load_sample_scores(scores, dataset)  # default rule window: 10 steps, the episode has 40 or more

    longest = int(np.diff(dataset.episode_offsets).max())
    rules = default_rules_path().read_text().replace("window_steps: 10", f"window_steps: {longest + 1}")
    (tmp_path / "rules.yaml").write_text(rules)  # as `stage-sumo score` writes it beside the scores
    filled = load_sample_scores(scores, dataset)
    mine = slice(int(dataset.episode_offsets[0]), int(dataset.episode_offsets[1]))
    others = np.ones(dataset.num_samples, bool)
    others[mine] = False
    assert np.array_equal(filled[others], full[others])
    assert np.all(filled[mine] == np.median(full[others]))
