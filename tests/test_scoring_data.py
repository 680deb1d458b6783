"""Reading datasets and pairs files (bad input named precisely), and drawing pairs."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scoring_fixtures import episode_table, random_dataset, write_dataset

from scoring import (
    PAIR_COLUMNS,
    ScoringError,
    drop_ties,
    merge_pairs,
    read_pairs,
    sample_pairs,
    score_dataset,
    write_pairs,
)
from scoring.dataset import read_episode_signals, read_manifest

# -- datasets ---------------------------------------------------------------------------


def test_score_dataset_scores_every_episode(tmp_path):
    data = random_dataset(tmp_path / "data", n_per_scenario=(2, 1, 1), steps=30)
    short = episode_table("straight__mixed__s000099", speed=np.ones(5))
    manifest = json.loads((data / "manifest.json").read_text())
    pq.write_table(short, data / "episodes/short.parquet")
    manifest["episodes"].append({"episode_id": "straight__mixed__s000099", "file": "episodes/short.parquet"})
    (data / "manifest.json").write_text(json.dumps(manifest))

    scores, counts = score_dataset(data)
    assert counts == {"episodes": 5, "episodes_too_short": 1, "samples": 4 * 21}
    assert list(scores.columns[:7]) == ["episode_id", "step", "score", "speed_term", "throttle_term",
                                        "gap_term", "lane_term"]
    assert scores.groupby("episode_id")["step"].max().eq(20).all()
    assert set(scores["scenario"]) == {"left_turn", "right_turn", "straight"}
    assert np.isfinite(scores["score"]).all()


def test_only_the_rules_columns_are_read(tmp_path, monkeypatch):
    data = random_dataset(tmp_path / "data", n_per_scenario=(1, 0, 0), steps=20)
    seen = []
    original = pq.ParquetFile.read

    def spy(self, columns=None, **kw):
        seen.append(columns)
        return original(self, columns=columns, **kw)

    monkeypatch.setattr(pq.ParquetFile, "read", spy)
    score_dataset(data)
    assert seen and all(c is not None and "obs_bev" not in c for c in seen)


def test_scenario_and_driver_fall_back_to_the_columns(tmp_path):
    data = write_dataset(tmp_path / "d", [episode_table("e1", np.ones(12), scenario="left_turn", driver="normal")])
    manifest = json.loads((data / "manifest.json").read_text())
    manifest["episodes"][0] = {"episode_id": "e1", "file": "episodes/e1.parquet"}
    (data / "manifest.json").write_text(json.dumps(manifest))
    _, scenario, driver = read_episode_signals(read_manifest(data)[0])
    assert (scenario, driver) == ("left_turn", "normal")


def _single(tmp_path, table):
    return write_dataset(tmp_path / "d", [table], ids=["e1"])


def _replace(table: pa.Table, name: str, array) -> pa.Table:
    return table.set_column(table.schema.get_field_index(name), name, array)


BASE = dict(episode_id="e1", speed=np.full(15, 5.0))


@pytest.mark.parametrize(
    "mutate, column, words",
    [
        (lambda t: t.drop_columns(["throttle"]), "throttle", "missing column"),
        (lambda t: t.drop_columns(["gap"]), "gap", "missing column"),
        (lambda t: _replace(t, "speed", pa.array(["fast"] * 15)), "speed", "expected float"),
        (lambda t: _replace(t, "lane_offset", pa.array([True] * 15)), "lane_offset", "expected float"),
        (lambda t: _replace(t, "step", pa.array(np.arange(15.0))), "step", "expected integer"),
        (lambda t: _replace(t, "episode_id", pa.array(np.arange(15))), "episode_id", "expected string"),
        (lambda t: _replace(t, "speed", pa.array([5.0] * 7 + [np.nan] + [5.0] * 7)), "speed", "step 7"),
        (lambda t: _replace(t, "speed", pa.array([5.0] * 14 + [None], pa.float64())), "speed", "NaN"),
        (lambda t: _replace(t, "throttle", pa.array([0.2] * 3 + [np.nan] + [0.2] * 11, pa.float32())),
         "throttle", "NaN"),
        (lambda t: _replace(t, "speed", pa.array([5.0] * 3 + [-0.1] + [5.0] * 11)), "speed", "negative"),
        (lambda t: _replace(t, "throttle", pa.array([0.2] * 3 + [1.2] + [0.2] * 11, pa.float32())),
         "throttle", "outside [0, 1]"),
        (lambda t: _replace(t, "throttle", pa.array([-0.01] + [0.2] * 14, pa.float32())),
         "throttle", "outside [0, 1]"),
        (lambda t: _replace(t, "gap", pa.array([-1.0] + [5.0] * 14)), "gap", "negative"),
        (lambda t: _replace(t, "lane_offset", pa.array([np.inf] + [0.0] * 14)), "lane_offset", "NaN/inf"),
        (lambda t: _replace(t, "step", pa.array(np.r_[0:5, 6:16].astype(np.int32))), "step", "not consecutive"),
        (lambda t: _replace(t, "episode_id", pa.array(["other"] * 15)), "episode_id", "manifest"),
    ],
)
def test_bad_episode_columns_name_file_and_column(tmp_path, mutate, column, words):
    data = _single(tmp_path, mutate(episode_table(**BASE)))
    with pytest.raises(ScoringError) as err:
        score_dataset(data)
    message = str(err.value)
    assert "e1.parquet" in message and f"'{column}'" in message and words in message, message
    assert "\n" not in message


def test_nan_and_inf_gaps_are_accepted(tmp_path):
    gap = np.array([np.inf, np.nan, 5.0] * 5)
    data = _single(tmp_path, episode_table("e1", np.full(15, 5.0), gap=gap))
    scores, _ = score_dataset(data)
    assert np.isfinite(scores["score"]).all()


def test_empty_and_corrupted_parquet_files(tmp_path):
    data = _single(tmp_path, episode_table(**BASE))
    path = data / "episodes/e1.parquet"
    pq.write_table(episode_table(**BASE).slice(0, 0), path)
    with pytest.raises(ScoringError, match=r"e1\.parquet: episode file has no rows"):
        score_dataset(data)
    path.write_bytes(b"")
    with pytest.raises(ScoringError, match=r"e1\.parquet: not a readable Parquet file"):
        score_dataset(data)
    good = (tmp_path / "good.parquet")
    pq.write_table(episode_table(**BASE), good)
    path.write_bytes(good.read_bytes()[: good.stat().st_size // 2])  # truncated
    with pytest.raises(ScoringError, match=r"e1\.parquet: not a readable Parquet file"):
        score_dataset(data)


@pytest.mark.parametrize(
    "change, words",
    [
        ({"format": "other"}, "'format'"),
        ({"format_version": 99}, "'format_version'"),
        ({"episodes": []}, "no episodes"),
        ({"episodes": {}}, "'episodes'"),
        ({"episodes": [{"episode_id": "e1"}]}, "'file'"),
        ({"episodes": [{"episode_id": "e1", "file": "episodes/missing.parquet"}]}, "missing"),
        ({"episodes": [{"episode_id": "e1", "file": "episodes/e1.parquet"}] * 2}, "duplicate"),
    ],
)
def test_bad_manifests(tmp_path, change, words):
    data = write_dataset(tmp_path / "d", [episode_table(**BASE)], manifest_overrides=change)
    with pytest.raises(ScoringError, match=words):
        score_dataset(data)


def test_missing_or_unreadable_manifest(tmp_path):
    with pytest.raises(ScoringError, match="dataset directory not found"):
        score_dataset(tmp_path / "nowhere")
    (tmp_path / "d").mkdir()
    with pytest.raises(ScoringError, match="manifest not found"):
        score_dataset(tmp_path / "d")
    (tmp_path / "d/manifest.json").write_text("{not json")
    with pytest.raises(ScoringError, match="manifest.json: not valid JSON"):
        score_dataset(tmp_path / "d")


# -- sampling ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scores(tmp_path_factory):
    data = random_dataset(tmp_path_factory.mktemp("data"), n_per_scenario=(3, 2, 1), steps=40)
    return score_dataset(data)[0]


def test_pairs_are_reproducible_and_seed_dependent(scores):
    a = sample_pairs(scores, 500, seed=11)
    pd.testing.assert_frame_equal(a, sample_pairs(scores, 500, seed=11))
    assert not a.equals(sample_pairs(scores, 500, seed=12))
    assert list(a.columns) == list(PAIR_COLUMNS)


def test_pairs_never_compare_a_sample_with_itself_and_labels_follow_scores(scores):
    for options in ({}, {"within_scenario": True}, {"balance_scenarios": True},
                    {"within_scenario": True, "balance_scenarios": True}):
        pairs = sample_pairs(scores, 3000, seed=1, **options)
        same = (pairs["a_episode_id"] == pairs["b_episode_id"]) & (pairs["a_step"] == pairs["b_step"])
        assert not same.any(), options
        diff = pairs["score_a"] - pairs["score_b"]
        assert (pairs.loc[diff > 0.05, "label"] == 1).all() and (pairs.loc[diff < -0.05, "label"] == 0).all()
        assert (pairs.loc[diff.abs() <= 0.05, "label"] == 0.5).all()
        lookup = scores.set_index(["episode_id", "step"])["score"]
        assert np.allclose(lookup.loc[list(zip(pairs["a_episode_id"], pairs["a_step"]))].to_numpy(),
                           pairs["score_a"])


def test_default_pairs_cross_episodes_and_scenarios(scores):
    pairs = sample_pairs(scores, 2000, seed=0)
    scen = lambda ids: ids.str.split("__").str[0]  # noqa: E731
    assert (scen(pairs["a_episode_id"]) != scen(pairs["b_episode_id"])).mean() > 0.4
    # uniform over samples: the 3-episode scenario is about half of all a's
    assert 0.4 < (scen(pairs["a_episode_id"]) == "left_turn").mean() < 0.6


def test_within_scenario_and_balance(scores):
    scen = lambda ids: ids.str.split("__").str[0]  # noqa: E731
    within = sample_pairs(scores, 2000, seed=0, within_scenario=True)
    assert (scen(within["a_episode_id"]) == scen(within["b_episode_id"])).all()
    balanced = sample_pairs(scores, 3001, seed=0, within_scenario=True, balance_scenarios=True)
    counts = scen(balanced["a_episode_id"]).value_counts()
    assert sorted(counts.tolist()) == [1000, 1000, 1001]
    across = sample_pairs(scores, 3000, seed=0, balance_scenarios=True)
    assert scen(across["b_episode_id"]).value_counts().tolist() == [1000, 1000, 1000]


def test_sampling_needs_two_samples_and_scenarios(scores):
    with pytest.raises(ScoringError, match="at least 2"):
        sample_pairs(scores.iloc[:1], 10)
    with pytest.raises(ScoringError, match="scenario"):
        sample_pairs(scores.drop(columns=["scenario"]), 10, within_scenario=True)
    with pytest.raises(ScoringError, match="--pairs"):
        sample_pairs(scores, 0)


# -- pairs files ----------------------------------------------------------------------------


def test_rule_pairs_round_trip_and_human_csv_reads_the_same(scores, tmp_path):
    pairs = sample_pairs(scores, 50, seed=2)
    write_pairs(pairs, tmp_path / "pairs.parquet")
    back = read_pairs(tmp_path / "pairs.parquet")
    pd.testing.assert_frame_equal(back, pairs, check_dtype=False)
    human = tmp_path / "human.csv"
    human.write_text("a_episode_id,a_step,b_episode_id,b_step,label,annotator\n"
                     "e1,0,e2,5,1,alice\ne2,3,e1,4,0.5,bob\n")
    h = read_pairs(human)
    assert list(h.columns) == [*PAIR_COLUMNS, "annotator"]
    assert h["label"].tolist() == [1.0, 0.5] and h["score_a"].isna().all()
    assert h["a_step"].dtype == np.int64


@pytest.mark.parametrize(
    "csv, words",
    [
        ("a_episode_id,a_step,b_episode_id,label\ne1,0,e2,1\n", "missing column 'b_step'"),
        ("a_episode_id,a_step,b_episode_id,b_step,label\ne1,0,e2,1,2\n", "column 'label' has 2.0 at row 0; use 1"),
        ("a_episode_id,a_step,b_episode_id,b_step,label\ne1,0,e2,1,yes\n", "column 'label'"),
        ("a_episode_id,a_step,b_episode_id,b_step,label\ne1,0,e2,1,\n", "column 'label'"),
        ("a_episode_id,a_step,b_episode_id,b_step,label\ne1,-1,e2,1,1\n", "column 'a_step' has -1.0 at row 0; steps are"),
        ("a_episode_id,a_step,b_episode_id,b_step,label\ne1,0.5,e2,1,1\n", "column 'a_step'"),
        ("a_episode_id,a_step,b_episode_id,b_step,label\n,0,e2,1,1\n", "column 'a_episode_id'"),
        ("a_episode_id,a_step,b_episode_id,b_step,label\ne1,3,e1,3,1\n", "itself"),
        ("a_episode_id,a_step,b_episode_id,b_step,score_a,label\ne1,3,e1,4,high,1\n", "column 'score_a'"),
    ],
)
def test_bad_pairs_files_name_the_column(tmp_path, csv, words):
    path = tmp_path / "h.csv"
    path.write_text(csv)
    with pytest.raises(ScoringError) as err:
        read_pairs(path)
    assert words in str(err.value) and "h.csv" in str(err.value)


def test_pairs_file_format_is_checked(tmp_path):
    table = pa.table({"a_episode_id": ["e1"], "a_step": [0], "b_episode_id": ["e2"], "b_step": [1], "label": [1.0]})
    pq.write_table(table.replace_schema_metadata({b"stage-sumo": b'{"format": "stage-sumo-scores"}'}),
                   tmp_path / "x.parquet")
    with pytest.raises(ScoringError, match="expected 'stage-sumo-pairs'"):
        read_pairs(tmp_path / "x.parquet")
    (tmp_path / "bad.parquet").write_bytes(b"PAR1 nonsense")
    with pytest.raises(ScoringError, match="not a readable Parquet"):
        read_pairs(tmp_path / "bad.parquet")
    with pytest.raises(ScoringError, match="not found"):
        read_pairs(tmp_path / "none.parquet")


def test_merge_human_labels_win_in_either_order():
    rule = pd.DataFrame({"a_episode_id": ["e1", "e1", "e3"], "a_step": [0, 1, 2], "b_episode_id": ["e2", "e2", "e4"],
                         "b_step": [5, 6, 7], "score_a": [2.0, 1.0, 1.0], "score_b": [1.0, 1.0, 2.0],
                         "label": [1.0, 0.5, 0.0]})
    human = pd.DataFrame({"a_episode_id": ["e2", "e9"], "a_step": [5, 0], "b_episode_id": ["e1", "e8"],
                          "b_step": [0, 0], "score_a": [np.nan, np.nan], "score_b": [np.nan, np.nan],
                          "label": [1.0, 0.0]})
    merged, counts = merge_pairs(rule, [human])
    assert counts == {"rule_kept": 2, "rule_replaced": 1, "human": 2}
    assert merged["source"].tolist() == ["rule", "rule", "human", "human"]
    assert merged.iloc[2][["a_episode_id", "a_step", "label"]].tolist() == ["e2", 5, 1.0]
    assert drop_ties(merged)["label"].tolist() == [0.0, 1.0, 0.0]


@pytest.mark.parametrize("version", [1, 2])
def test_both_dataset_versions_are_read(tmp_path, version):
    """Version 2 only added per-step safety columns; a version-1 dataset scores exactly the same."""
    data = write_dataset(tmp_path / f"v{version}", [episode_table(**BASE)], manifest_overrides={"format_version": version})
    scored, counts = score_dataset(data)
    reference, _ = score_dataset(write_dataset(tmp_path / "ref", [episode_table(**BASE)]))
    assert counts["samples"] > 0
    pd.testing.assert_frame_equal(scored.reset_index(drop=True), reference.reset_index(drop=True))
