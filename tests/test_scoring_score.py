"""The rule's arithmetic on hand-worked windows, and its refusals (one line naming source and column).

Expected values are worked out here from the documented rule and the default rules' numbers:
window 10 steps, speed / 30 km/h, throttle / 0.5, gap term 1 / max(mean finite gap, 1 m) when the gap
at t is under 20 m, lane term mean |offset| / 1.6 m under the same condition; all weights 1.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from scoring.errors import ScoringError
from scoring.rules import Rules, TermWeights
from scoring.score import TERM_NAMES, label_pairs, score_episode, score_windows, validate_signals

W = 10


def windows(speed=5.0, throttle=0.2, gap=np.inf, lane=0.0, n=1, length=W):
    full = lambda v: np.broadcast_to(np.asarray(v, dtype=np.float64), (n, length)).copy()  # noqa: E731
    return full(speed), full(throttle), full(gap), full(lane)


def test_speed_and_throttle_terms_are_scaled_means():
    speed = np.linspace(0.0, 9.0, W)[None]  # mean 4.5 m/s = 16.2 km/h
    _, throttle, gap, lane = windows()
    throttle[:] = 0.4
    scores, terms = score_windows(speed, throttle, gap, lane)
    assert terms["speed_term"].tolist() == pytest.approx([16.2 / 30.0])
    assert terms["throttle_term"].tolist() == pytest.approx([0.4 / 0.5])
    assert terms["gap_term"].tolist() == [0.0] and terms["lane_term"].tolist() == [0.0]  # nobody near
    assert scores.tolist() == pytest.approx([16.2 / 30.0 + 0.8])
    assert list(terms) == list(TERM_NAMES)


def test_proximity_terms_only_when_someone_is_near_at_t():
    speed, throttle, gap, lane = windows(speed=0.0, throttle=0.0, n=4)
    gap[0] = 5.0                       # near: 1 / 5 m
    gap[1] = 25.0                      # not near at t (20 m threshold)
    gap[2] = 0.5                       # near, closer than the 1 m floor: 1 / 1 m
    gap[3, 0], gap[3, 1:] = 10.0, np.inf  # near at t, then nobody: the mean of the finite gaps is 10 m
    lane[:] = 0.8
    lane[0, :5] = -0.8                 # |offset| counts either side
    scores, terms = score_windows(speed, throttle, gap, lane)
    assert terms["gap_term"].tolist() == pytest.approx([0.2, 0.0, 1.0, 0.1])
    assert terms["lane_term"].tolist() == pytest.approx([0.5, 0.0, 0.5, 0.5])
    assert scores.tolist() == pytest.approx([0.7, 0.0, 1.5, 0.6])


def test_unknown_gaps_at_t_mean_nobody_near_and_nan_later_is_skipped():
    speed, throttle, gap, lane = windows(speed=0.0, throttle=0.0, n=2)
    gap[0, 0] = np.nan
    gap[0, 1:] = 2.0
    gap[1, :5], gap[1, 5:] = 4.0, np.nan
    _, terms = score_windows(speed, throttle, gap, lane)
    assert terms["gap_term"].tolist() == pytest.approx([0.0, 0.25])


def test_weights_and_scales_of_other_rules():
    rules = Rules(window_steps=4, speed_scale_kmh=36.0, throttle_scale=1.0, gap_threshold_m=50.0, gap_floor_m=2.0,
                  lane_offset_scale_m=1.0, weights=TermWeights(speed=2.0, throttle=0.5, gap=3.0, lane=0.0))
    speed, throttle, gap, lane = windows(speed=10.0, throttle=0.6, gap=40.0, lane=0.5, length=6)
    gap[0, 4:] = 0.0  # beyond the 4-step window: not read
    scores, terms = score_windows(speed, throttle, gap, lane, rules=rules)
    assert terms["speed_term"].tolist() == pytest.approx([1.0])      # 36 km/h / 36
    assert terms["throttle_term"].tolist() == pytest.approx([0.6])
    assert terms["gap_term"].tolist() == pytest.approx([1 / 40])
    assert terms["lane_term"].tolist() == pytest.approx([0.5])
    assert scores.tolist() == pytest.approx([2.0 + 0.3 + 3.0 / 40])


@pytest.mark.parametrize("shape, needle", [((W,), "must be 2-D"), ((1, W - 1), "needs window_steps=10")])
def test_score_windows_refuses_bad_shapes(shape, needle):
    good = np.zeros((1, W))
    with pytest.raises(ScoringError, match=needle):
        score_windows(np.zeros(shape), good, good, good)


def test_score_windows_refuses_different_window_counts():
    with pytest.raises(ScoringError, match=r"differ in n_windows: \[2, 1, 1, 1\]"):
        score_windows(np.zeros((2, W)), np.zeros((1, W)), np.zeros((1, W)), np.zeros((1, W)))


@pytest.mark.parametrize("column, value, message", [
    ("speed", np.nan, "column 'speed' has NaN/inf (1 value(s), first at index 3); speed must be finite m/s"),
    ("speed", -1.0, "column 'speed' is negative (1 value(s), first at index 3); speed must be >= 0 m/s"),
    ("throttle", np.inf, "column 'throttle' has NaN/inf (1 value(s), first at index 3); throttle must be in [0, 1]"),
    ("throttle", 1.5, "column 'throttle' is outside [0, 1] (1 value(s), first at index 3)"),
    ("throttle", -0.1, "column 'throttle' is outside [0, 1] (1 value(s), first at index 3)"),
    ("gap", -2.0, "column 'gap' is negative (1 value(s), first at index 3); gap is a distance in m, inf when nobody is near"),
    ("lane_offset", np.nan, "column 'lane_offset' has NaN/inf (1 value(s), first at index 3); lane_offset must be finite m"),
])
def test_validate_signals_names_source_column_and_first_bad_value(column, value, message):
    signals = {"speed": np.ones(6), "throttle": np.zeros(6), "gap": np.full(6, np.inf), "lane_offset": np.zeros(6)}
    signals[column][3] = value
    with pytest.raises(ScoringError) as err:
        validate_signals(*signals.values(), source="ep.parquet")
    assert str(err.value) == f"ep.parquet: {message}"


def test_validate_signals_locates_by_step_or_window():
    signals = [np.ones(6), np.zeros(6), np.full(6, np.nan), np.zeros(6)]  # NaN gaps are allowed
    validate_signals(*signals, source="x")
    signals[0][[2, 4]] = -1.0
    with pytest.raises(ScoringError, match=r"2 value\(s\), first at step 12\)"):
        validate_signals(*signals, source="x", steps=np.arange(10, 16))
    grid = [np.ones((3, 4)), np.zeros((3, 4)), np.zeros((3, 4)), np.zeros((3, 4))]
    grid[1][2, 1] = 2.0
    with pytest.raises(ScoringError, match=r"1 value\(s\), first in window 2 at index 1\)"):
        validate_signals(*grid, source="service")


def _episode(steps=15, **columns):
    frame = pd.DataFrame({"step": np.arange(steps), "speed": 5.0, "throttle": 0.25, "gap": np.inf, "lane_offset": 0.0})
    for name, values in columns.items():
        frame[name] = values
    return frame


def test_score_episode_scores_each_step_with_a_full_window():
    frame = _episode(speed=np.arange(15, dtype=float))  # speed = step number
    out = score_episode(frame)
    assert list(out.columns) == ["step", "score", *TERM_NAMES]
    assert out["step"].tolist() == list(range(6))      # 15 steps, 10-step windows: steps 0..5
    # Window of step k: speeds k..k+9, mean k + 4.5 m/s.
    assert out["speed_term"].tolist() == pytest.approx([(k + 4.5) * 3.6 / 30.0 for k in range(6)])
    assert out["score"].tolist() == pytest.approx([(k + 4.5) * 3.6 / 30.0 + 0.5 for k in range(6)])


def test_score_episode_sorts_rows_by_step():
    frame = _episode(speed=np.arange(15, dtype=float)).iloc[::-1].reset_index(drop=True)
    out = score_episode(frame)
    assert out["step"].tolist() == list(range(6))
    assert out["speed_term"].iloc[0] == pytest.approx(4.5 * 3.6 / 30.0)


def test_score_episode_shorter_than_a_window_is_empty_not_an_error():
    out = score_episode(_episode(steps=9))
    assert len(out) == 0 and list(out.columns) == ["step", "score", *TERM_NAMES]
    assert len(score_episode(_episode(steps=10))) == 1


@pytest.mark.parametrize("change, message", [
    (lambda f: f.drop(columns="gap"), "ep: missing column 'gap'"),
    (lambda f: f.assign(step=f["step"].astype(float)), "ep: column 'step' must be integers, got float64"),
    (lambda f: f.assign(throttle="x"), "ep: column 'throttle' must be numeric, got "),  # object or str (pandas 3)
    (lambda f: f.assign(lane_offset=True), "ep: column 'lane_offset' must be numeric, got bool"),
    (lambda f: f.drop(index=4).reset_index(drop=True),
     "ep: column 'step' is not consecutive (step 3 is followed by 5); windows need one row per 0.1 s step"),
    (lambda f: f.assign(speed=np.where(f["step"] == 7, -1.0, 5.0)),
     "ep: column 'speed' is negative (1 value(s), first at step 7); speed must be >= 0 m/s"),
])
def test_score_episode_refusals_are_one_line(change, message):
    with pytest.raises(ScoringError) as err:
        score_episode(change(_episode()), source="ep")
    assert str(err.value) == message or (message.endswith("got ") and str(err.value).startswith(message))
    assert "\n" not in str(err.value)


def test_label_pairs_by_margin_with_ties_at_exactly_the_margin():
    labels = label_pairs([1.0, 0.0, 0.5, 0.75, 0.0], [0.0, 1.0, 0.5, 0.5, 0.25], tie_margin=0.25)
    assert labels.tolist() == [1.0, 0.0, 0.5, 0.5, 0.5]  # differences 1, -1, 0, +0.25, -0.25
    assert label_pairs([0.06], [0.0]).tolist() == [1.0]  # default margin 0.05
    assert label_pairs([0.0], [0.04]).tolist() == [0.5]
    assert label_pairs([0.1], [0.1], tie_margin=0.0).tolist() == [0.5]


@pytest.mark.parametrize("a, b, margin, needle", [
    ([1.0, 2.0], [1.0], 0.05, "score_a has shape (2,), score_b (1,)"),
    ([1.0], [1.0], -0.1, "tie_margin must be a finite number >= 0, got -0.1"),
    ([1.0], [1.0], math.inf, "tie_margin must be a finite number >= 0, got inf"),
    ([math.nan], [1.0], 0.05, "scores must not be NaN"),
])
def test_label_pairs_refusals(a, b, margin, needle):
    with pytest.raises(ScoringError) as err:
        label_pairs(a, b, tie_margin=margin)
    assert needle in str(err.value)


def test_boundary_values_are_valid_and_outputs_keep_integer_steps():
    validate_signals(np.zeros(3), np.ones(3), np.zeros(3), np.zeros(3), source="x")  # throttle 1, gap 0: allowed
    out = score_episode(_episode())
    assert out["step"].dtype == np.int64
    assert score_episode(_episode(steps=3))["step"].dtype == np.int64
    two = pd.DataFrame({"step": [0, 2], "speed": 1.0, "throttle": 0.0, "gap": np.inf, "lane_offset": 0.0})
    with pytest.raises(ScoringError, match=r"step 0 is followed by 2"):
        score_episode(two, source="ep")
    with pytest.raises(ScoringError) as err:
        label_pairs([math.nan], [0.0])
    assert str(err.value) == "label_pairs: scores must not be NaN"
