"""`stage-sumo eval`'s numbers on hand-made inputs: Spearman, completion rate, histograms, the ✓/✗ rules."""

from __future__ import annotations

import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from stage_sumo.errors import UserError
from stage_sumo.evaluation import capability
from stage_sumo.evaluation.cli import _floats
from stage_sumo.evaluation.config import CapabilityCriteria, EvalConfig
from stage_sumo.evaluation.jobs import Encoder, EpisodeJob
from stage_sumo.evaluation.metrics import (completion_rate, is_monotone, normalised, spearman, spearman_test,
                                           style_levels, throttle_brake_counts, throttle_brake_histogram,
                                           throttle_brake_signal)
from stage_sumo.evaluation.recording import control_windows, future_trajectories


# --- Spearman ------------------------------------------------------------------------------------
def test_spearman_monotone_reversed_and_ties():
    assert spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert spearman([1, 2, 3, 4], [1, 4, 9, 16]) == pytest.approx(1.0)  # ranks, not values
    # Ties get average ranks: y ranks 1.5, 1.5, 3.5, 3.5 -> Pearson of ranks = 2 / sqrt(5).
    assert spearman([1, 2, 3, 4], [1, 1, 2, 2]) == pytest.approx(2 / math.sqrt(5))


def test_spearman_constant_short_and_nan_inputs():
    assert math.isnan(spearman([1, 2, 3, 4], [5, 5, 5, 5]))
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3]))
    assert math.isnan(spearman([1, 2], [1, 2]))
    # NaNs are dropped pairwise, not propagated.
    assert spearman([1, 2, np.nan, 3, 4], [1, 2, 7, 3, 4]) == pytest.approx(1.0)
    test = spearman_test([1, 2, 3], [2, 2, 2])
    assert math.isnan(test.rho) and math.isnan(test.p_value) and test.n == 3


def test_spearman_p_value_is_exact_for_few_points():
    # n = 3, perfect order: 2 of the 3! pairings are as extreme -> p = 1/3, not the t approximation's 0.
    assert spearman_test([1, 2, 3], [1, 2, 3]).p_value == pytest.approx(1 / 3)
    assert spearman_test([1, 2, 3, 4, 5], [2, 4, 6, 8, 10]).p_value == pytest.approx(2 / 120)
    big = spearman_test(np.arange(30), np.arange(30) ** 2)
    assert big.rho == pytest.approx(1.0) and big.p_value < 1e-10 and big.n == 30


# --- completion rate, histograms -------------------------------------------------------------------
def test_completion_rate_mean_std_percent():
    stats = completion_rate([1.0, 0.5, 0.0])
    assert stats.mean_pct == pytest.approx(50.0)
    assert stats.std_pct == pytest.approx(100 * np.std([1.0, 0.5, 0.0]))
    assert stats.episodes == 3 and str(stats) == "50.0 (±40.8)"
    empty = completion_rate([])
    assert math.isnan(empty.mean_pct) and empty.episodes == 0
    with pytest.raises(ValueError):
        completion_rate([0.5, 1.2])
    with pytest.raises(ValueError):
        completion_rate([np.nan])


def test_throttle_brake_signal_counts_and_histogram():
    throttle = [0.0, 0.55, 0.95, 0.05, 1.0]
    brake = [0.35, 0.0, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(throttle_brake_signal(throttle, brake), [-0.35, 0.55, 0.95, 0.05, 1.0])
    counts = throttle_brake_counts(throttle, brake)
    assert counts.sum() == 5 and counts.dtype.kind == "i"
    assert counts[6] == 1 and counts[15] == 1 and counts[10] == 1 and counts[19] == 2  # 1.0 is in the last bin
    hist = throttle_brake_histogram(throttle, brake)
    np.testing.assert_allclose(hist, counts / 5)
    np.testing.assert_allclose(normalised(counts + counts), hist)
    assert normalised(np.zeros(3)).sum() == 0


# --- levels and the ✓/✗ decisions -----------------------------------------------------------------
def test_style_levels_counts_distinct_increasing_steps():
    styles = [-1, -0.5, 0, 0.5, 1]
    rising = np.array([[1.0, 1.1, 0.9], [1.2, 1.3, 1.1], [1.4, 1.5, 1.3], [1.6, 1.7, 1.5], [1.8, 1.9, 1.7]])
    levels = style_levels(styles, rising)
    assert levels.levels == 5 and levels.monotone and levels.steps == ("up",) * 4
    # A 3-class style: -1 == -0.5 and 0.5 == 1 exactly (same seeds, same episodes).
    discrete = rising[[0, 0, 2, 4, 4]]
    levels = style_levels(styles, discrete)
    assert levels.levels == 3 and levels.steps == ("flat", "up", "up", "flat")
    # Unsorted input is sorted by style first.
    assert style_levels(styles[::-1], rising[::-1]).levels == 5


def test_style_levels_noise_decrease_floor_and_nan():
    styles = [0, 1]
    noisy = np.array([[1.0, 2.0, 3.0], [1.5, 1.0, 3.9]])  # mean +0.13, standard error ~0.42 -> flat
    assert style_levels(styles, noisy).steps == ("flat",)
    down = np.array([[2.0, 2.1], [1.0, 1.1]])
    levels = style_levels(styles, down)
    assert levels.steps == ("down",) and not levels.monotone and levels.levels == 1
    one_seed = np.array([[1.0], [1.005]])  # below the 0.01 floor
    assert style_levels(styles, one_seed).steps == ("flat",)
    assert style_levels(styles, np.array([[1.0], [1.5]])).steps == ("up",)
    with_nan = np.array([[1.0, np.nan], [1.5, 9.0]])
    levels = style_levels(styles, with_nan)
    assert levels.steps == ("up",) and levels.means == (1.0, 5.25)
    assert style_levels(styles, np.full((2, 2), np.nan)).steps == ("flat",)
    assert is_monotone([1, 2, 3]) and not is_monotone([1, 1, 2]) and is_monotone([1, 1, 2], strict=False)


def _response(rho_p_levels: dict) -> dict:
    return {"style_input": True, "style_kind": "continuous",
            "by_scenario": {s: {"rho": r, "p_value": p, "levels": lv, "monotone": mono}
                            for s, (r, p, lv, mono) in rho_p_levels.items()}}


def test_controllability_and_continuity_decisions():
    config = EvalConfig(seeds=2)
    assert config.criteria.min_levels(5) == 4 and config.criteria.min_levels(3) == 3
    good = _response({"a": (0.95, 1e-9, 5, True), "b": (0.7, 1e-4, 4, True)})
    assert capability.controllability(good, config).ok is True
    assert capability.continuity(good, config).ok is True
    one_weak = _response({"a": (0.95, 1e-9, 5, True), "b": (0.4, 1e-4, 3, True)})
    verdict = capability.controllability(one_weak, config)
    assert verdict.ok is False and "b" in verdict.reason
    assert capability.continuity(one_weak, config).ok is False
    not_significant = _response({"a": (0.9, 0.2, 5, True)})
    assert capability.controllability(not_significant, config).ok is False
    undefined = _response({"a": (float("nan"), float("nan"), 1, True)})
    assert capability.controllability(undefined, config).ok is False
    not_monotone = _response({"a": (0.9, 1e-6, 4, False)})
    assert capability.continuity(not_monotone, config).ok is False
    none = {"style_input": False}
    assert capability.controllability(none, config).ok is False and capability.continuity(none, config).ok is False
    strict = EvalConfig(seeds=2, criteria=CapabilityCriteria(min_rho=0.96))
    assert capability.controllability(good, strict).ok is False


def test_headline_rows_mark_methods_not_evaluated_and_gail_measured_without_style():
    config = EvalConfig(seeds=1)
    block = {"mean_pct": 90.0, "std_pct": 5.0, "episodes": 3}
    safety = {"methods": {"stage": {"overall": block}}, "expert": {"overall": {**block, "mean_pct": 100.0}}}
    alignment = {"style_response": {"stage": _response({"a": (0.9, 1e-6, 5, True)})}}
    rows = {r["method"]: r for r in capability.headline_rows(alignment, safety, config)}
    assert [r for r in rows] == ["bc", "gail", "cvae", "cvae-discrete", "bc-pref", "stage", "expert"]
    assert rows["gail"]["status"] == "not evaluated" and "stage-sumo gail" in rows["gail"]["note"]
    assert rows["bc"]["status"] == "not evaluated"
    assert rows["stage"]["controllability"] is True and rows["stage"]["completion_mean_pct"] == 90.0
    assert rows["expert"]["controllability"] is None and rows["expert"]["completion_mean_pct"] == 100.0
    safety["methods"]["gail"] = {"overall": {**block, "mean_pct": 40.0}}
    alignment["style_response"]["gail"] = {"style_input": False}
    gail = {r["method"]: r for r in capability.headline_rows(alignment, safety, config)}["gail"]
    assert gail["status"] == "measured" and gail["completion_mean_pct"] == 40.0
    assert gail["controllability"] is False and gail["continuity"] is False


# --- recording: encoder inputs match the dataset's definition ---------------------------------------
def test_future_trajectories_and_control_windows_match_the_dataset(tmp_path):
    from training.data import read_episode_samples
    from training.synthetic import observation_spec, write_synthetic_data

    data = write_synthetic_data(tmp_path, episodes=2, steps=25)
    path = next((data.data_dir / "episodes").glob("*.parquet"))
    table = pq.read_table(path).to_pandas()
    stored = np.stack(table["target_traj"].to_numpy()).reshape(len(table), 10, 2)
    mine = future_trajectories(table["x"], table["y"], table["heading"], 10)
    np.testing.assert_allclose(mine, stored, atol=1e-5)
    _, action = read_episode_samples(path, observation_spec())
    windows = control_windows(table["steer"], table["throttle"], table["brake"], 10)
    np.testing.assert_array_equal(windows, action["controls"])


# --- job keys, config, argument parsing -------------------------------------------------------------
def test_job_key_depends_on_content_not_paths():
    a = EpisodeJob("sweep", "stage", "left_turn", 100000, "/x/best.pt", "abc", style=0.5)
    assert a.key == EpisodeJob("sweep", "stage", "left_turn", 100000, "/elsewhere/best.pt", "abc", style=0.5).key
    assert a.key != EpisodeJob("sweep", "stage", "left_turn", 100000, "/x/best.pt", "abd", style=0.5).key
    assert a.key != EpisodeJob("sweep", "stage", "left_turn", 100000, "/x/best.pt", "abc", style=1.0).key
    assert a.key != EpisodeJob("sweep", "stage", "left_turn", 100000, "/x/best.pt", "abc", style=0.5, shield=True).key
    e1 = EpisodeJob("scripted", "scripted", "straight", 1, aggressiveness=0.5, encoders=(Encoder("stage", "/p", "s1"),))
    e2 = EpisodeJob("scripted", "scripted", "straight", 1, aggressiveness=0.5, encoders=(Encoder("stage", "/q", "s1"),))
    assert e1.key == e2.key


def test_eval_config_validation():
    config = EvalConfig(styles=(1.0, -1.0, 0.0), aggressiveness=(0.3,))
    assert config.styles == (-1.0, 0.0, 1.0)
    assert config.aggressiveness == (0.15, 0.3, 0.5, 0.85)  # the presets are always there
    assert config.seed_list[:2] == [100000, 100001]
    assert EvalConfig(first_seed=5).seed_list[0] == 5  # no seed range is "training" by itself: check_unseen decides
    for bad in ({"first_seed": -1}, {"styles": (0.0,)}, {"styles": (0.0, 2.0)}, {"styles": (0.5, 0.5)},
                {"seeds": 0}, {"workers": 0}, {"aggressiveness": (1.5,)}, {"max_steps": 0}):
        with pytest.raises(ValueError):
            EvalConfig(**bad)


def test_style_lists_parse_with_spaces_commas_and_negatives():
    assert _floats(["-1", "-0.5", "0"], "--styles") == (-1.0, -0.5, 0.0)
    assert _floats(["-1,-0.5,0,0.5,1"], "--styles") == (-1.0, -0.5, 0.0, 0.5, 1.0)
    assert _floats(None, "--styles") is None
    with pytest.raises(UserError):
        _floats(["fast"], "--styles")


def test_panel_letters_go_on_past_z():
    from stage_sumo.evaluation.plots import panel_label

    assert [panel_label(i) for i in (0, 1, 25, 26, 27, 51, 52, 59)] == ["a", "b", "z", "aa", "ab", "az", "ba", "bh"]
