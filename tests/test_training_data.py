"""Training data: preference pairs keep their labels, and DDP ranks each get their share of the batch."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from training_fixtures import dataset, synthetic_data  # noqa: F401  (pytest fixtures)

from training.data import BatchSampler, load_episode_dataset, load_pairs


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


# -- a hand-made dataset whose every value is known -----------------------------------------------------
# Sample i of an episode holds ego = [base + i, -(base + i)], bev = [[i, i+1], [i+2, i+3]] (uint8),
# target = 10 * (base + i) + [0 .. 5], steer/throttle/brake = (base + i) / 100 + [0, 1, 2]; the
# expected arrays below are built from those rules, never by the reader under test.
import json  # noqa: E402

import pyarrow as pa  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from training.data import (  # noqa: E402
    PreferencePairs, control_window, correction_sample_weights, label_onsets, load_sample_scores, read_episode_samples,
    sample_weights, split_dataset, style_class_thresholds, style_classes,
)
from training.configuration import StageConfig  # noqa: E402
from training.errors import ConfigError, DatasetError  # noqa: E402

SPEC = {"ego": {"column": "obs_ego", "shape": [2], "dtype": "float32", "description": "ego"},
        "bev": {"column": "obs_bev", "shape": [1, 2, 2], "dtype": "uint8"}}
TARGET = {"column": "target_traj", "shape": [3, 2], "dtype": "float32"}


def _columns(rows: int, base: int = 0, valid=None) -> dict:
    i = np.arange(rows)
    value = base + i
    control = value[:, None] / 100.0 + np.arange(3)[None, :]
    return {
        "step": pa.array(i.astype(np.int32)),
        "steer": pa.array(control[:, 0].astype(np.float32)),
        "throttle": pa.array(control[:, 1].astype(np.float32)),
        "brake": pa.array(control[:, 2].astype(np.float32)),
        "target_traj": pa.FixedSizeListArray.from_arrays(
            pa.array((10.0 * value[:, None] + np.arange(6)).reshape(-1), pa.float32()), 6),
        "target_valid": pa.array(np.asarray(valid if valid is not None else np.minimum(rows - 1 - i, 3), np.int8)),
        "obs_ego": pa.FixedSizeListArray.from_arrays(
            pa.array(np.stack([value, -value], 1).reshape(-1).astype(np.float32)), 2),
        "obs_bev": pa.FixedSizeListArray.from_arrays(
            pa.array((i[:, None] + np.arange(4)).reshape(-1).astype(np.uint8)), 4),
    }


def _write_data(root, episodes, spec=SPEC, target=TARGET, **manifest_extra):
    """episodes: (episode_id, columns dict) in manifest order."""
    (root / "episodes").mkdir(parents=True, exist_ok=True)
    entries = []
    for episode_id, columns in episodes:
        file = f"episodes/{episode_id}.parquet"
        pq.write_table(pa.table(columns), root / file)
        entries.append({"episode_id": episode_id, "file": file, "scenario": "straight", "driver": "mixed"})
    manifest = {"format": "stage-sumo-episodes", "format_version": 2, "observation_spec": spec,
                "target_spec": target, "episodes": entries, **manifest_extra}
    for key in [k for k, v in manifest.items() if v is None]:
        del manifest[key]
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


@pytest.fixture
def small(tmp_path):
    root = _write_data(tmp_path / "data", [("straight__mixed__s000002", _columns(4, base=0, valid=[3, 9, -1, 0])),
                                           ("straight__mixed__s000001", _columns(0)),
                                           ("straight__mixed__s000000", _columns(3, base=100))])
    return load_episode_dataset(root)


def _error(excinfo) -> str:
    text = str(excinfo.value)
    assert text and "\n" not in text, text
    return text


def test_control_window_repeats_the_last_row_past_the_end():
    controls = np.array([[0.0, 10.0, 20.0], [1.0, 11.0, 21.0], [2.0, 12.0, 22.0], [3.0, 13.0, 23.0]])
    window = control_window(controls, 3)
    assert window.shape == (4, 3, 3)
    assert window[:, :, 0].tolist() == [[0, 1, 2], [1, 2, 3], [2, 3, 3], [3, 3, 3]]
    assert window[:, :, 2].tolist() == [[20, 21, 22], [21, 22, 23], [22, 23, 23], [23, 23, 23]]
    assert control_window([[5.0, 6.0, 7.0]], 2).tolist() == [[[5, 6, 7], [5, 6, 7]]]


def test_the_dataset_holds_every_sample_of_every_non_empty_episode_in_manifest_order(small):
    assert small.episode_ids == ["straight__mixed__s000002", "straight__mixed__s000000"]  # the empty one skipped
    assert small.episode_offsets.tolist() == [0, 4, 7] and small.episode_offsets.dtype == np.int64
    assert small.num_samples == 7 and small.chunk_size == 3
    assert small.sample_episode().tolist() == [0, 0, 0, 0, 1, 1, 1]
    value = np.array([0, 1, 2, 3, 100, 101, 102], dtype=np.float32)
    ego = small.observations["ego"]
    assert ego.dtype == np.float32 and ego.shape == (7, 2)
    assert ego[:, 0].tolist() == value.tolist() and ego[:, 1].tolist() == (-value).tolist()
    bev = small.observations["bev"]
    assert bev.dtype == np.uint8 and bev.shape == (7, 1, 2, 2)
    assert bev[5].tolist() == [[[1, 2], [3, 4]]] and bev[3].tolist() == [[[3, 4], [5, 6]]]
    assert small.trajectory.dtype == np.float32 and small.trajectory.shape == (7, 3, 2)
    assert small.trajectory[4].tolist() == [[1000, 1001], [1002, 1003], [1004, 1005]]
    assert small.trajectory_valid.dtype == np.int64
    assert small.trajectory_valid.tolist() == [3, 3, 0, 0, 2, 1, 0]  # clipped to 0 .. T
    assert small.controls.dtype == np.float32 and small.controls.shape == (7, 3)
    np.testing.assert_allclose(small.controls[:, 0], value / 100, rtol=1e-6)
    np.testing.assert_allclose(small.controls[:, 2], value / 100 + 2, rtol=1e-6)
    assert small.control_window.dtype == np.float32 and small.control_window.shape == (7, 3, 3)
    # per episode: the window never reaches into the next episode
    np.testing.assert_allclose(small.control_window[2:5, :, 0],
                               [[0.02, 0.03, 0.03], [0.03, 0.03, 0.03], [1.0, 1.01, 1.02]], rtol=1e-6)
    assert small.observation_spec == SPEC and small.manifest["observation_spec"] == SPEC
    assert small.data_dir.name == "data"


def test_a_dagger_rows_trajectory_target_ends_where_the_policys_own_action_moved_the_car(tmp_path):
    # executed: label label policy policy label label label perturbed; target_valid 3 everywhere but the end
    executed = ["label", "label", "policy", "policy", "label", "label", "label", "perturbed"]
    columns = _columns(8, valid=[3, 3, 3, 3, 3, 3, 1, 0])
    columns["executed_action"] = pa.array(executed, pa.string())
    # what moved the car: the label itself except on the policy's two rows (and DART's noise on the last)
    labels = np.stack([columns[c].to_numpy() for c in ("steer", "throttle", "brake")], axis=1)
    moved = labels.copy()
    moved[2] += [0.0, 0.5, -0.25]
    moved[3] += [0.1, 0.0, 0.0]
    moved[7] += [0.0, 0.0, 0.9]
    for k, name in enumerate(("executed_steer", "executed_throttle", "executed_brake")):
        columns[name] = pa.array(moved[:, k].astype(np.float32))
    root = _write_data(tmp_path / "data", [("straight__policy__s000000", columns),
                                           ("straight__mixed__s000001", _columns(4, valid=[3, 2, 1, 0]))])
    data = load_episode_dataset(root)
    # point k of row t needs the actions t .. t+k-1 to be the label's (or DART's perturbed label)
    assert data.trajectory_valid[:8].tolist() == [2, 1, 0, 0, 3, 3, 1, 0]
    assert data.trajectory_valid.dtype == np.int64  # counts, used as indices and in sums of real points
    # a file from before recovery data (no executed_action column) keeps its target_valid
    assert data.trajectory_valid[8:].tolist() == [3, 2, 1, 0]
    # the control labels (the shadow expert's) stay targets on every row
    assert data.controls.shape == (12, 3) and np.isfinite(data.controls).all()
    # how wrong the policy was by its expert, on the policy's rows only (not DART's perturbed one)
    np.testing.assert_allclose(data.label_disagreement, [0, 0, 0.5, 0.1, 0, 0, 0, 0, 0, 0, 0, 0], atol=1e-6)
    assert data.label_disagreement.dtype == np.float32


def test_dagger_corrections_are_drawn_as_often_as_their_weight_says(tmp_path):
    rows = 40
    columns = _columns(rows, valid=np.zeros(rows))
    executed = ["policy"] * rows
    moved = np.stack([columns[c].to_numpy() for c in ("steer", "throttle", "brake")], axis=1).copy()
    moved[:4, 2] += 0.5  # rows 0-3: the expert braked 0.5 harder than the policy did (corrections)
    moved[4:8, 2] += 0.2  # rows 4-7: a smaller disagreement, under the 0.3 threshold
    columns["executed_action"] = pa.array(executed, pa.string())
    for k, name in enumerate(("executed_steer", "executed_throttle", "executed_brake")):
        columns[name] = pa.array(moved[:, k].astype(np.float32))
    data = load_episode_dataset(_write_data(tmp_path / "data", [("straight__policy__s000000", columns)]))
    samples = np.arange(rows)
    weights = correction_sample_weights(data, samples, weight=9.0, threshold=0.3)
    assert weights.tolist() == [9.0] * 4 + [1.0] * 36
    assert correction_sample_weights(data, samples, weight=1.0, threshold=0.3) is None  # uniform: as before
    assert correction_sample_weights(data, samples[4:], weight=9.0, threshold=0.3) is None  # no correction there
    draws = lambda w: np.concatenate([BatchSampler(data, samples, None, 64, 0, 2, seed=3, sample_weights=w).plan(step)
                                      .samples for step in range(200)])
    weighted, uniform = draws(weights), draws(None)
    # 4 corrections of weight 9 among 36 rows of weight 1: half the draws (36 / 72), against 4 / 40 uniformly
    assert 0.45 < np.isin(weighted, samples[:4]).mean() < 0.55 and 0.07 < np.isin(uniform, samples[:4]).mean() < 0.13
    assert set(np.unique(weighted)) == set(samples)  # every row is still drawn
    np.testing.assert_array_equal(draws(weights), weighted)  # a pure function of (seed, step)
    with pytest.raises(DatasetError):
        BatchSampler(data, samples, None, 64, 0, 2, seed=3, sample_weights=np.zeros(rows))


def test_onsets_are_the_rows_where_the_expert_changes_what_it_does_and_weigh_with_corrections(tmp_path):
    first = _columns(20)
    brake = np.zeros(20, np.float32)
    brake[10:] = 0.5  # the expert starts braking at row 10 and keeps braking
    first["brake"] = pa.array(brake)
    first["throttle"] = pa.array(np.full(20, 0.3, np.float32))
    first["steer"] = pa.array(np.zeros(20, np.float32))
    second = _columns(8)
    second["brake"] = pa.array(np.full(8, 0.9, np.float32))  # brakes hard from its first row: no earlier label
    second["throttle"] = pa.array(np.zeros(8, np.float32))
    second["steer"] = pa.array(np.zeros(8, np.float32))
    executed = ["policy"] * 20  # the first episode is a DAgger one: rows 0-1 are corrections too
    first["executed_action"] = pa.array(executed, pa.string())
    moved = np.stack([np.zeros(20), np.full(20, 0.3), brake], axis=1).astype(np.float32)
    moved[:2, 1] = 0.9
    for k, name in enumerate(("executed_steer", "executed_throttle", "executed_brake")):
        first[name] = pa.array(moved[:, k])
    second["executed_action"] = pa.array(["expert"] * 8, pa.string())
    for k, name in enumerate(("executed_steer", "executed_throttle", "executed_brake")):
        second[name] = pa.array(np.stack([np.zeros(8), np.zeros(8), np.full(8, 0.9)], 1)[:, k].astype(np.float32))
    data = load_episode_dataset(_write_data(tmp_path / "data", [("straight__policy__s000000", first),
                                                                 ("straight__mixed__s000001", second)]))
    onsets = label_onsets(data, window_steps=5, threshold=0.2)
    # rows 10-14 of the first episode differ from five rows earlier; from row 15 on it brakes as it did; the
    # second episode's first rows are not compared with the first episode's last ones
    assert np.flatnonzero(onsets).tolist() == [10, 11, 12, 13, 14]
    assert np.flatnonzero(label_onsets(data, window_steps=2, threshold=0.2)).tolist() == [10, 11]
    assert not label_onsets(data, window_steps=5, threshold=0.5).any()  # a change of exactly 0.5 is not above it
    samples = np.arange(data.num_samples)
    weights = sample_weights(data, samples, 3.0, 0.3, onset_weight=4.0, onset_threshold=0.2, onset_window_steps=5)
    expected = np.ones(28)
    expected[:2] = 3.0  # corrections
    expected[10:15] = 4.0  # onsets
    np.testing.assert_array_equal(weights, expected)
    both = sample_weights(data, samples, 3.0, 0.3, onset_weight=4.0, onset_window_steps=12)  # rows 12-19 vs 0-7
    assert both[12:14].tolist() == [4.0, 4.0] and both[:2].tolist() == [3.0, 3.0]
    assert sample_weights(data, samples, 1.0, 0.3) is None  # neither: uniform draws, as before
    np.testing.assert_array_equal(sample_weights(data, samples, 1.0, 0.3, onset_weight=4.0), np.where(onsets, 4.0, 1.0))


def test_brake_corrections_are_where_the_expert_braked_harder_than_the_policy_and_weigh_on_their_own(tmp_path):
    """`brake_shortfall`: label brake - executed brake on the policy's rows (never negative, 0 on the expert's
    rows); `brake_correction_weight` multiplies the rows above the threshold, not the other corrections."""
    rows = 12
    columns = _columns(rows, valid=np.zeros(rows))
    labels = np.stack([np.zeros(rows), np.full(rows, 0.3), np.zeros(rows)], axis=1).astype(np.float32)
    labels[:3, 1], labels[:3, 2] = 0.0, 0.6  # rows 0-2: the expert brakes 0.6 ...
    executed = labels.copy()
    executed[:3, 1], executed[:3, 2] = 0.3, 0.0  # ... where the policy kept its throttle
    executed[3:5, 0] = 0.5  # rows 3-4: a steering correction, no braking difference
    executed[5, 2] = 0.8  # row 5: the policy braked harder than the expert (a shortfall of 0, not negative)
    labels[11, 2] = 0.6  # row 11: a takeover row (executed by the expert): not the policy's shortfall
    for k, name in enumerate(("steer", "throttle", "brake")):
        columns[name] = pa.array(labels[:, k])
        columns[f"executed_{name}"] = pa.array(executed[:, k])
    columns["executed_action"] = pa.array(["policy"] * 11 + ["expert"], pa.string())
    data = load_episode_dataset(_write_data(tmp_path / "data", [("left_turn__policy__s000000", columns)]))
    np.testing.assert_allclose(data.brake_shortfall, [0.6, 0.6, 0.6] + [0.0] * 9, atol=1e-6)
    assert data.brake_shortfall.dtype == np.float32
    samples = np.arange(rows)
    weights = sample_weights(data, samples, 3.0, 0.3, brake_correction_weight=5.0)
    # rows 0-2: a correction (x3) and a brake correction (x5); rows 3-5: corrections only
    np.testing.assert_array_equal(weights, [15.0] * 3 + [3.0] * 3 + [1.0] * 6)
    np.testing.assert_array_equal(sample_weights(data, samples, 1.0, 0.3, brake_correction_weight=5.0),
                                  [5.0] * 3 + [1.0] * 9)
    assert sample_weights(data, samples[3:], 1.0, 0.3, brake_correction_weight=5.0) is None  # none there
    assert sample_weights(data, samples, 1.0, 0.3) is None  # off by default: uniform draws, as before
    with pytest.raises(ConfigError, match="brake_correction_weight"):
        StageConfig(brake_correction_weight=0.5)


def test_a_spec_entry_without_dtype_reads_float32(tmp_path):
    spec = {"ego": {"column": "obs_ego", "shape": [2]}}
    dataset = load_episode_dataset(_write_data(tmp_path, [("a__m__s000001", _columns(2)), ("a__m__s000002", _columns(2))],
                                               spec=spec))
    assert dataset.observations["ego"].dtype == np.float32 and list(dataset.observations) == ["ego"]


def test_variable_length_list_columns_are_read_too(tmp_path):
    columns = _columns(2)
    columns["obs_ego"] = pa.array([[0.0, 0.0], [1.0, -1.0]], pa.list_(pa.float32()))
    columns["obs_bev"] = pa.array([[0, 1, 2, 3], [1, 2, 3, 4]], pa.large_list(pa.uint8()))
    dataset = load_episode_dataset(_write_data(tmp_path, [("a__m__s000001", columns)]))
    assert dataset.observations["ego"].tolist() == [[0, 0], [1, -1]]
    assert dataset.observations["bev"][1].tolist() == [[[1, 2], [3, 4]]]


def test_gather_takes_the_same_rows_of_every_array(small):
    got = small.gather(np.array([5, 0]))
    assert got["observation"]["ego"].tolist() == [[101, -101], [0, 0]]
    assert got["observation"]["bev"][0].tolist() == [[[1, 2], [3, 4]]]
    assert got["trajectory"][:, 0, 0].tolist() == [1010, 0]
    assert got["trajectory_valid"].tolist() == [1, 3]
    np.testing.assert_allclose(got["controls"][:, 1], [2.01, 1.0], rtol=1e-6)
    np.testing.assert_allclose(got["control_window"][:, :, 0], [[1.01, 1.02, 1.02], [0.0, 0.01, 0.02]], rtol=1e-6)


def test_sample_index_finds_existing_samples_only(small):
    ids = pd.Series(["straight__mixed__s000000", "straight__mixed__s000002", "straight__mixed__s000002",
                     "nope", "straight__mixed__s000000", "straight__mixed__s000002", "straight__mixed__s000002",
                     "straight__mixed__s000002", "straight__mixed__s000001"])
    steps = pd.Series([2, 3, 0, 0, 3, -1, 1.5, "x", 0], dtype=object)
    assert small.sample_index(ids, steps).tolist() == [6, 3, 0, -1, -1, -1, -1, -1, -1]
    assert small.sample_index(pd.Series(["straight__mixed__s000002"]), pd.Series([np.nan])).tolist() == [-1]


@pytest.mark.parametrize("change, message", [
    (lambda m: m.pop("observation_spec"), "{m}: field 'observation_spec' is missing"),
    (lambda m: m.pop("target_spec"), "{m}: field 'target_spec' is missing"),
    (lambda m: m.update(observation_spec={}), "{m}: field 'observation_spec' must be a non-empty mapping"),
    (lambda m: m.update(observation_spec=[1]), "{m}: field 'observation_spec' must be a non-empty mapping"),
    (lambda m: m["observation_spec"].update(ego={"shape": [2]}), "{m}: observation 'ego' needs 'column' and 'shape'"),
    (lambda m: m["observation_spec"].update(ego="obs_ego"), "{m}: observation 'ego' needs 'column' and 'shape'"),
    (lambda m: m["target_spec"].pop("shape"), "{m}: observation 'target_spec' needs 'column' and 'shape'"),
    (lambda m: m["observation_spec"]["ego"].update(shape=[0]), "{m}: observation 'ego' has an invalid shape [0]"),
    (lambda m: m["observation_spec"]["ego"].update(shape=["2"]), "{m}: observation 'ego' has an invalid shape ['2']"),
    (lambda m: m["target_spec"].update(shape=[3, -2]), "{m}: observation 'target_spec' has an invalid shape [3, -2]"),
    (lambda m: m["target_spec"].update(shape=[3, 3]), "{m}: field 'target_spec.shape' must be [T, 2], got [3, 3]"),
    (lambda m: m["target_spec"].update(shape=[6]), "{m}: field 'target_spec.shape' must be [T, 2], got [6]"),
    (lambda m: m["target_spec"].update(shape=[1, 3, 2]), "{m}: field 'target_spec.shape' must be [T, 2], got [1, 3, 2]"),
    (lambda m: m.update(format_version=99), "{m}: key 'format_version' must be one of [1, 2], got 99"),
])
def test_a_manifest_the_trainer_cannot_use_is_a_one_line_error(tmp_path, change, message):
    import copy

    root = _write_data(tmp_path, [("a__m__s000001", _columns(2)), ("a__m__s000002", _columns(2))],
                       spec=copy.deepcopy(SPEC), target=dict(TARGET))
    manifest = json.loads((root / "manifest.json").read_text())
    change(manifest)
    (root / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError) as err:
        load_episode_dataset(root)
    assert _error(err) == message.format(m=root / "manifest.json")


def _bad_file(tmp_path, columns, name="a__m__s000001"):
    root = _write_data(tmp_path, [(name, columns)])
    return root, root / "episodes" / f"{name}.parquet"


@pytest.mark.parametrize("break_it, message", [
    (lambda c: c.pop("obs_bev"), "{f}: column 'obs_bev' is missing (dataset format stage-sumo-episodes)"),
    (lambda c: c.pop("target_valid"), "{f}: column 'target_valid' is missing (dataset format stage-sumo-episodes)"),
    (lambda c: c.pop("brake"), "{f}: column 'brake' is missing (dataset format stage-sumo-episodes)"),
    (lambda c: c.update(step=pa.array([0, 2, 1], pa.int32())), "{f}: column 'step' must be 0, 1, 2, ... in order"),
    (lambda c: c.update(obs_ego=pa.array([1.0, 2.0, 3.0])), "{f}: column 'obs_ego' must be a list column, got double"),
    (lambda c: c.update(obs_ego=pa.array([[1.0, 2.0], None, [3.0, 4.0]], pa.list_(pa.float32()))),
     "{f}: column 'obs_ego' has 1 null rows"),
    (lambda c: c.update(obs_ego=pa.array([[1.0, 2.0, 0.0]] * 3, pa.list_(pa.float32(), 3))),
     "{f}: column 'obs_ego' holds 3 values per row, the manifest's shape [2] needs 2"),
    (lambda c: c.update(target_traj=pa.array([[1.0] * 4] * 3, pa.list_(pa.float32(), 4))),
     "{f}: column 'target_traj' holds 4 values per row, the manifest's shape [3, 2] needs 6"),
    (lambda c: c.update(obs_ego=pa.array([[1.0, 2.0], [np.nan, 0.0], [3.0, 4.0]], pa.list_(pa.float32(), 2))),
     "{f}: column 'obs_ego' has NaN or infinite values"),
    (lambda c: c.update(target_traj=pa.array([[np.inf] + [0.0] * 5] * 3, pa.list_(pa.float32(), 6))),
     "{f}: column 'target_traj' has NaN or infinite values"),
    (lambda c: c.update(brake=pa.array([0.0, np.nan, 0.0], pa.float32())),
     "{f}: columns steer/throttle/brake have NaN or infinite values"),
])
def test_an_episode_file_the_trainer_cannot_use_is_a_one_line_error(tmp_path, break_it, message):
    columns = _columns(3)
    break_it(columns)
    root, file = _bad_file(tmp_path, columns)
    with pytest.raises(DatasetError) as err:
        load_episode_dataset(root)
    assert _error(err) == message.format(f=file)


def test_unreadable_and_damaged_episode_files_are_one_line_errors(tmp_path):
    from training_fixtures import damage_column_body

    root, file = _bad_file(tmp_path / "garbage", _columns(3))
    file.write_bytes(b"not parquet at all")
    with pytest.raises(DatasetError) as err:
        load_episode_dataset(root)
    assert _error(err).startswith(f"{file}: not a readable Parquet file (")

    columns = _columns(3)
    columns["obs_ego"] = pa.FixedSizeListArray.from_arrays(pa.array(np.random.default_rng(0).random(3000 * 2, np.float32)), 2)
    for name in ("step", "steer", "throttle", "brake", "target_valid"):
        columns[name] = pa.array(np.resize(columns[name].to_numpy(), 3000))
    columns["step"] = pa.array(np.arange(3000, dtype=np.int32))
    columns["target_traj"] = pa.FixedSizeListArray.from_arrays(pa.array(np.zeros(3000 * 6, np.float32)), 6)
    columns["obs_bev"] = pa.FixedSizeListArray.from_arrays(pa.array(np.zeros(3000 * 4, np.uint8)), 4)
    root, file = _bad_file(tmp_path / "damaged", columns)
    damage_column_body(file, "obs_ego")
    with pytest.raises(DatasetError) as err:
        load_episode_dataset(root)
    text = _error(err)
    assert text.startswith(f"{file}: the file's data cannot be read, it is damaged (")
    assert text.endswith("); run the same `stage-sumo collect` again: it re-records episode files that fail their checksum")
    with pytest.raises(DatasetError) as err:
        read_episode_samples(file, SPEC, chunk_size=3)
    assert _error(err).startswith(f"{file}: the file's data cannot be read, it is damaged (")


def test_a_dataset_of_empty_episodes_is_refused(tmp_path):
    root = _write_data(tmp_path, [("a__m__s000001", _columns(0)), ("a__m__s000002", _columns(0))])
    with pytest.raises(DatasetError) as err:
        load_episode_dataset(root)
    assert _error(err) == f"{root}: every episode file is empty; nothing to train on"


def test_a_manifest_scoring_refuses_is_refused_with_scorings_first_line(tmp_path):
    with pytest.raises(DatasetError) as err:
        load_episode_dataset(tmp_path / "nowhere")
    assert _error(err).startswith(f"{tmp_path / 'nowhere'}: dataset directory not found")


def test_read_episode_samples_gives_the_encoder_its_observations_and_action_windows(tmp_path):
    root = _write_data(tmp_path, [("a__m__s000001", _columns(4, base=7))])
    observation, actions = read_episode_samples(root / "episodes" / "a__m__s000001.parquet", SPEC, chunk_size=3)
    assert list(observation) == ["ego", "bev"]
    assert observation["ego"].dtype == np.float32 and observation["ego"][:, 0].tolist() == [7, 8, 9, 10]
    assert observation["bev"].dtype == np.uint8 and observation["bev"].shape == (4, 1, 2, 2)
    assert actions["trajectory"].shape == (4, 3, 2) and actions["trajectory"][1, 2].tolist() == [84, 85]
    assert actions["controls"].shape == (4, 3, 3) and actions["controls"].dtype == np.float32
    np.testing.assert_allclose(actions["controls"][2, :, 1], [1.09, 1.10, 1.10], rtol=1e-6)


# -- pairs and scores -----------------------------------------------------------------------------------

def test_pairs_that_cannot_be_used_are_one_line_errors(small, tmp_path):
    e2, e0 = "straight__mixed__s000002", "straight__mixed__s000000"
    with pytest.raises(DatasetError) as err:
        load_pairs(tmp_path / "none.parquet", small)
    assert _error(err) == f"{tmp_path / 'none.parquet'}: pairs file not found (make one with `stage-sumo score`)"
    empty = tmp_path / "empty.parquet"
    pd.DataFrame({"a_episode_id": pd.Series([], dtype=object), "a_step": pd.Series([], dtype="int64"),
                  "b_episode_id": pd.Series([], dtype=object), "b_step": pd.Series([], dtype="int64"),
                  "label": pd.Series([], dtype="float64")}).to_parquet(empty)
    with pytest.raises(DatasetError) as err:
        load_pairs(empty, small)
    assert _error(err) == f"{empty}: the pairs file has no pairs"
    absent = _write_pairs(tmp_path / "absent.parquet", [(e2, 0, e0, 1, 1.0), (e2, 1, e0, 3, 0.0), (e2, 9, e0, 0, 1.0)])
    with pytest.raises(DatasetError) as err:
        load_pairs(absent, small)
    assert _error(err) == (f"{absent}: 2 pairs refer to samples not in {small.data_dir} (first: row 1, "
                           f"b_episode_id='{e0}' b_step=3); score the same data directory you train on")
    a_side = _write_pairs(tmp_path / "a_side.parquet", [(e2, 4, e0, 0, 1.0)])
    with pytest.raises(DatasetError, match="first: row 0, a_episode_id='straight__mixed__s000002' a_step=4"):
        load_pairs(a_side, small)
    ties = _write_pairs(tmp_path / "ties.parquet", [(e2, 0, e0, 1, 0.5), (e2, 1, e0, 2, 0.5)])
    with pytest.raises(DatasetError) as err:
        load_pairs(ties, small, include_ties=True)
    assert _error(err) == (f"{ties}: every pair is a tie (label 0.5); the style value needs pairs with a preference")
    bad_label = _write_pairs(tmp_path / "bad.parquet", [(e2, 0, e0, 1, 2.0)])
    with pytest.raises(DatasetError) as err:
        load_pairs(bad_label, small)
    assert _error(err).startswith(f"{bad_label}: column 'label' has 2.0 at row 0; use 1")  # scoring's first line


def test_loaded_pairs_have_the_documented_dtypes(small, tmp_path):
    e2, e0 = "straight__mixed__s000002", "straight__mixed__s000000"
    pairs = load_pairs(_write_pairs(tmp_path / "p.parquet", [(e2, 1, e0, 2, 0.0), (e0, 0, e2, 3, 1.0)]), small)
    assert pairs.a.dtype == np.int64 and pairs.b.dtype == np.int64 and pairs.label.dtype == np.float32
    assert (pairs.a.tolist(), pairs.b.tolist(), pairs.label.tolist()) == ([1, 4], [6, 3], [0.0, 1.0])
    assert len(pairs) == 2 and len(pairs.subset(np.array([False, True]))) == 1
    assert pairs.subset(np.array([False, True])).a.tolist() == [4]


def _write_scores(path, rows):
    from scoring.io import SCORE_COLUMNS

    frame = pd.DataFrame(rows, columns=["episode_id", "step", "score"])
    for name in SCORE_COLUMNS[3:]:
        frame[name] = 0.0
    frame.to_parquet(path)
    return path


def test_sample_scores_fill_unscored_steps_from_their_own_episode(small, tmp_path):
    e2, e0 = "straight__mixed__s000002", "straight__mixed__s000000"
    path = _write_scores(tmp_path / "scores.parquet", [(e2, 1, 0.25), (e2, 2, np.nan), (e0, 1, 0.75), (e0, 0, 0.5),
                                                       ("other", 0, 9.0), (e2, 7, 9.0)])
    assert load_sample_scores(path, small).tolist() == [0.25, 0.25, 0.25, 0.25, 0.5, 0.75, 0.75]
    missing = _write_scores(tmp_path / "missing.parquet", [(e2, 1, 0.25), (e0, 9, 0.5)])
    # e0 is shorter than the default 10-step rule window, which would make it a scoreless episode (median
    # stands in); with a 1-step window beside the scores every episode has one, so no scores is an error.
    from scoring.rules import default_rules_path

    (tmp_path / "rules.yaml").write_text(default_rules_path().read_text().replace("window_steps: 10", "window_steps: 1"))
    with pytest.raises(DatasetError) as err:
        load_sample_scores(missing, small)
    assert _error(err) == f"{missing}: episode '{e0}' has no scores; score the same data directory you train on"
    with pytest.raises(DatasetError) as err:
        load_sample_scores(tmp_path / "none.parquet", small)
    assert _error(err) == (f"{tmp_path / 'none.parquet'}: scores file not found; cvae-discrete needs the scores.parquet "
                           "that `stage-sumo score` writes (pass it with --scores)")
    pd.DataFrame({"episode_id": [e2], "step": [0]}).to_parquet(tmp_path / "short.parquet")
    with pytest.raises(DatasetError) as err:
        load_sample_scores(tmp_path / "short.parquet", small)
    assert _error(err) == f"{tmp_path / 'short.parquet'}: missing column 'score'"


def test_style_classes_split_at_the_score_terciles():
    low, high = style_class_thresholds(np.arange(10.0))  # terciles of 0 .. 9: 3 and 6
    assert (low, high) == pytest.approx((3.0, 6.0)) and isinstance(low, float) and isinstance(high, float)
    classes = style_classes(np.array([-1.0, 2.99, 3.0, 5.99, 6.0, 100.0]), (3.0, 6.0))
    assert classes.tolist() == [0, 0, 1, 1, 2, 2] and classes.dtype == np.int64


# -- the split and the batches --------------------------------------------------------------------------

@pytest.fixture
def five(tmp_path):
    episodes = [(f"straight__mixed__s00000{k}", _columns(2 + k, base=10 * k)) for k in range(5)]
    return load_episode_dataset(_write_data(tmp_path / "five", episodes))


def test_the_split_holds_out_whole_seeded_episodes(five):
    split = split_dataset(five, 0.4, seed=3)
    assert len(split.val_episodes) == 2 and len(split.train_episodes) == 3
    assert sorted(split.train_episodes + split.val_episodes) == five.episode_ids
    assert split.train_episodes == [e for e in five.episode_ids if e not in split.val_episodes]  # manifest order
    episode_of = five.sample_episode()
    val = {five.episode_ids.index(e) for e in split.val_episodes}
    assert split.val_samples.tolist() == [i for i in range(five.num_samples) if episode_of[i] in val]
    assert split.train_samples.tolist() == [i for i in range(five.num_samples) if episode_of[i] not in val]
    assert split.train_pairs is None and split.val_pairs is None
    assert split_dataset(five, 0.4, seed=3).val_episodes == split.val_episodes
    assert len({tuple(split_dataset(five, 0.4, seed=s).val_episodes) for s in range(8)}) > 1
    assert len(split_dataset(five, 0.0, seed=1).val_episodes) == 1  # at least one held out
    assert len(split_dataset(five, 1.0, seed=1).train_episodes) == 1  # at least one kept
    assert len(split_dataset(five, 0.5, seed=1).val_episodes) == 2  # round(2.5) = 2
    assert len(split_dataset(five, 0.7, seed=1).val_episodes) == 4  # round(3.5) = 4


def test_pairs_touching_a_held_out_sample_are_validation_pairs(five):
    split = split_dataset(five, 0.4, seed=3)
    t0, v0 = int(split.train_samples[0]), int(split.val_samples[0])
    t1, v1 = int(split.train_samples[1]), int(split.val_samples[1])
    pairs = PreferencePairs(np.array([t0, t0, v0, v0]), np.array([t1, v0, t0, v1]), np.array([1.0, 0.0, 1.0, 0.0], np.float32))
    with_pairs = split_dataset(five, 0.4, seed=3, pairs=pairs)
    assert with_pairs.train_pairs.a.tolist() == [t0] and with_pairs.train_pairs.b.tolist() == [t1]
    assert with_pairs.val_pairs.a.tolist() == [t0, v0, v0] and with_pairs.val_pairs.label.tolist() == [0.0, 1.0, 0.0]
    for labels in ([0.5, 0.0, 1.0, 0.0], None):
        only_val = (PreferencePairs(pairs.a, pairs.b, np.array(labels, np.float32)) if labels else pairs.subset(np.array([False, True, True, True])))
        with pytest.raises(DatasetError) as err:
            split_dataset(five, 0.4, seed=3, pairs=only_val)
        assert _error(err) == (f"{five.data_dir}: no preference pair has both samples in the training split "
                               "(score more pairs, or lower val_fraction)")


def test_a_single_episode_cannot_be_split(tmp_path):
    one = load_episode_dataset(_write_data(tmp_path, [("a__m__s000001", _columns(3))]))
    with pytest.raises(DatasetError) as err:
        split_dataset(one, 0.2, seed=0)
    assert _error(err) == (f"{tmp_path}: 1 non-empty episode; need at least 2 for a train / validation split "
                           "(collect more episodes)")


def test_a_batch_holds_pairs_first_then_random_training_samples(five):
    pairs = PreferencePairs(np.array([0, 2, 4]), np.array([1, 3, 5]), np.array([1.0, 0.0, 1.0], np.float32))
    train = np.array([6, 7, 8, 9])
    sampler = BatchSampler(five, train, pairs, batch_size=10, pairs_per_batch=2, latent_dim=3, seed=5)
    plan = sampler.plan(0)
    assert plan.num_pairs == 2 and plan.global_pairs == 2 and plan.global_samples == 10 and len(plan.samples) == 10
    by_a = {0: (1, 1.0), 2: (3, 0.0), 4: (5, 1.0)}
    for k in range(2):
        b, label = by_a[int(plan.samples[k])]
        assert int(plan.samples[2 + k]) == b and float(plan.pair_label[k]) == label
    assert set(plan.samples[4:].tolist()) <= set(train.tolist())
    assert plan.global_trajectory_points == int(five.trajectory_valid[plan.samples].sum())
    assert plan.latent_noise.shape == (10, 3) and plan.latent_noise.dtype == np.float32
    assert len(np.unique(plan.latent_noise)) == 30  # drawn, not zeros or copies
    assert sampler.plan(0).latent_noise.tolist() == plan.latent_noise.tolist()
    assert sampler.plan(1).latent_noise.tolist() != plan.latent_noise.tolist()
    other_seed = BatchSampler(five, train, pairs, batch_size=10, pairs_per_batch=2, latent_dim=3, seed=6).plan(0)
    assert other_seed.latent_noise.tolist() != plan.latent_noise.tolist()
    # over many steps every training sample and every pair is drawn
    drawn = np.concatenate([sampler.plan(s).samples for s in range(30)])
    assert set(drawn.tolist()) == {0, 1, 2, 3, 4, 5, 6, 7, 8, 9}


def test_a_batch_without_pairs_is_all_random_samples(five):
    train = np.array([0, 1, 2])
    for pairs, per_batch in ((None, 3), (PreferencePairs(np.array([0]), np.array([1]), np.array([1.0], np.float32)), 0)):
        plan = BatchSampler(five, train, pairs, batch_size=6, pairs_per_batch=per_batch, latent_dim=2, seed=1).plan(4)
        assert plan.num_pairs == 0 and plan.global_pairs == 0 and len(plan.pair_label) == 0
        assert plan.pair_label.dtype == np.float32
        assert len(plan.samples) == 6 and set(plan.samples.tolist()) <= {0, 1, 2} and plan.latent_noise.shape == (6, 2)
        assert plan.global_trajectory_points == int(five.trajectory_valid[plan.samples].sum())


def test_the_ranks_shards_are_the_global_batch(five):
    pairs = PreferencePairs(np.array([0, 2, 4]), np.array([1, 3, 5]), np.array([1.0, 0.0, 1.0], np.float32))
    train = np.arange(6, five.num_samples)
    single = BatchSampler(five, train, pairs, batch_size=12, pairs_per_batch=3, latent_dim=2, seed=9).plan(2)
    shards = [BatchSampler(five, train, pairs, batch_size=12, pairs_per_batch=3, latent_dim=2, seed=9, rank=r,
                           world_size=2).plan(2) for r in range(2)]
    assert sorted(np.concatenate([s.samples for s in shards]).tolist()) == sorted(single.samples.tolist())
    assert sorted(np.concatenate([s.latent_noise for s in shards]).ravel().tolist()) == sorted(single.latent_noise.ravel().tolist())
    assert all(s.global_trajectory_points == single.global_trajectory_points for s in shards)
    assert sorted(np.concatenate([s.pair_label for s in shards]).tolist()) == sorted(single.pair_label.tolist())


def test_a_sampler_refuses_an_empty_split_or_too_small_a_batch(five):
    with pytest.raises(DatasetError) as err:
        BatchSampler(five, np.array([], np.int64), None, 4, 0, 2, seed=0)
    assert _error(err) == f"{five.data_dir}: the training split is empty"
    with pytest.raises(DatasetError) as err:
        BatchSampler(five, np.arange(3), None, 2, 0, 2, seed=0, world_size=3)
    assert _error(err) == "batch_size 2 is smaller than the number of processes 3"
    BatchSampler(five, np.arange(3), None, 3, 0, 2, seed=0, world_size=3)  # one sample each is enough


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


def test_gathering_for_the_statistics_leaves_the_images_out_and_fits_the_same_normaliser(dataset):
    from training.processing import Normalizer

    rows = np.arange(0, dataset.num_samples, 3)
    full, light = dataset.gather(rows), dataset.gather(rows, images=False)
    assert "bev" in full["observation"] and "bev" not in light["observation"]
    assert set(light["observation"]) == set(full["observation"]) - {"bev"}
    fits = [Normalizer.fit(a["observation"], dataset.observation_spec, a["trajectory"], a["trajectory_valid"], 1e-2,
                           controls=a["controls"]).state_dict() for a in (full, light)]
    for name, stats in fits[0]["observation"].items():
        assert np.array_equal(stats["mean"].numpy(), fits[1]["observation"][name]["mean"].numpy())
        assert np.array_equal(stats["std"].numpy(), fits[1]["observation"][name]["std"].numpy())
    assert fits[0]["image_features"] == fits[1]["image_features"] == ["bev"]


def _binary_bev_columns(rows: int, shape, seed: int, base: int = 0) -> dict:
    columns = _columns(rows, base=base)
    images = np.random.default_rng(seed).choice(np.array([0, 255], np.uint8), size=(rows, *shape), p=[0.8, 0.2])
    columns["obs_bev"] = pa.FixedSizeListArray.from_arrays(pa.array(images.reshape(-1)), int(np.prod(shape)))
    return columns, images


@pytest.mark.parametrize("shape", [(5, 8, 8), (3, 5, 7)])  # 7 x 5 x 3 = 105 pixels: not a whole number of bytes
def test_a_binary_bev_is_held_packed_and_reads_back_exactly_as_recorded(tmp_path, shape):
    from training.packed_images import PackedBinaryImages

    spec = {**SPEC, "bev": {"column": "obs_bev", "shape": list(shape), "dtype": "uint8"}}
    (first, a), (second, b) = _binary_bev_columns(4, shape, 1), _binary_bev_columns(5, shape, 2, base=100)
    data = load_episode_dataset(_write_data(tmp_path, [("a__m__s000001", first), ("a__m__s000002", second)],
                                            spec=spec))
    recorded = np.concatenate([a, b])
    bev = data.observations["bev"]
    assert isinstance(bev, PackedBinaryImages)
    assert bev.shape == recorded.shape and bev.dtype == np.uint8 and len(bev) == 9
    assert bev.nbytes == 9 * ((np.prod(shape) + 7) // 8)  # an eighth of the dense array, rounded up per row
    for index in (3, slice(2, 7), np.array([8, 0, 0, 5]), np.arange(9) % 2 == 0):
        np.testing.assert_array_equal(bev[index], recorded[index])
        assert bev[index].dtype == np.uint8
    np.testing.assert_array_equal(data.gather(np.array([6, 1]))["observation"]["bev"], recorded[[6, 1]])
    np.testing.assert_array_equal(bev.dense(), recorded)


def test_an_image_that_is_not_0_or_255_turns_the_feature_dense_without_losing_the_rows_before(tmp_path):
    spec = {**SPEC, "bev": {"column": "obs_bev", "shape": [1, 2, 2], "dtype": "uint8"}}
    binary, images = _binary_bev_columns(3, (1, 2, 2), 3)
    data = load_episode_dataset(_write_data(tmp_path, [("a__m__s000001", binary), ("a__m__s000002", _columns(2))],
                                            spec=spec))
    bev = data.observations["bev"]
    assert isinstance(bev, np.ndarray)
    np.testing.assert_array_equal(bev[:3], images)
    assert bev[4].tolist() == [[[1, 2], [3, 4]]]


def _give_way_data(tmp_path, rows):
    """rows: (junction_m, priority_arrival_s, junction_give_way, label brake) per sample of one episode."""
    values = np.asarray(rows, dtype=np.float32)
    columns = _columns(len(rows))
    ego = np.stack([np.full(len(rows), 5.0, np.float32), values[:, 0], values[:, 1], values[:, 2]], axis=1)
    columns["obs_ego"] = pa.FixedSizeListArray.from_arrays(pa.array(ego.reshape(-1)), 4)
    columns["brake"] = pa.array(values[:, 3])
    spec = {**SPEC, "ego": {"column": "obs_ego", "shape": [4], "dtype": "float32",
                            "description": "ego state: speed_mps, junction_m, priority_arrival_s, junction_give_way "
                                           "(next conflict area within 100 m; junction_m capped there)"}}
    return load_episode_dataset(_write_data(tmp_path, [("left_turn__mixed__s000001", columns)], spec=spec))


def test_give_way_weight_draws_the_give_way_stops_more_often_and_needs_the_junction_features(tmp_path):
    from training.data import give_way_stops

    rows = [(4.0, 1.5, 1.0, 0.8),    # a give-way stop
            (4.0, 1.5, 1.0, 0.2),    # the expert does not brake (enough)
            (4.0, 1.5, 0.0, 0.8),    # the ego has the right of way
            (9.0, 1.5, 1.0, 0.8),    # the area is farther than 8 m
            (0.0, 1.5, 1.0, 0.8),    # inside the area already
            (4.0, 3.5, 1.0, 0.8),    # the priority car is 3.5 s away
            (7.9, 2.9, 1.0, 0.31)]   # just inside every bound
    data = _give_way_data(tmp_path / "a", rows)
    assert give_way_stops(data, 8.0, 3.0, 0.3).tolist() == [True, False, False, False, False, False, True]
    samples = np.arange(len(rows))
    np.testing.assert_array_equal(sample_weights(data, samples, 1.0, 0.3, give_way_weight=5.0),
                                  [5.0, 1, 1, 1, 1, 1, 5.0])
    np.testing.assert_array_equal(sample_weights(data, samples, 1.0, 0.3, give_way_weight=5.0, give_way_distance_m=10.0,
                                                 give_way_arrival_s=4.0), [5.0, 1, 1, 5.0, 1, 5.0, 5.0])
    assert sample_weights(data, samples, 1.0, 0.3) is None  # off by default
    with pytest.raises(ConfigError, match="give_way_weight"):
        StageConfig(give_way_weight=0.5)
    # a dataset without the junction features: one line naming them, not a silent no-op
    plain = load_episode_dataset(_write_data(tmp_path / "b", [("a__m__s000001", _columns(3))]))
    with pytest.raises(DatasetError, match="junction_m, priority_arrival_s, junction_give_way") as excinfo:
        sample_weights(plain, np.arange(3), 1.0, 0.3, give_way_weight=5.0)
    _error(excinfo)
