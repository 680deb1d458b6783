"""Episode metrics: one lane-change count, one set of key names, and eval results cached under the old names."""

from __future__ import annotations

import json

from stage_sumo.closed_loop import EpisodeTrace
from stage_sumo.episode_metrics import RENAMED_SUMMARY_KEYS, aggregate, lane_changes, summarize, upgrade_summary
from stage_sumo.evaluation.runner import ResultCache


def test_lane_changes_count_index_changes_within_an_edge_only():
    # a_0 -> a_1 (1), through a junction onto b, b_0 -> b_1 (2); off every lane ('') and junction lanes skip.
    assert lane_changes(["a_0", "a_0", "a_1", ":j_0_0", "b_0", "", "b_0", "b_1", "b_1"]) == 2
    # Entering another edge on another index is not a lane change; each index change on one edge is.
    assert lane_changes(["a_0", ":j_1_0", "b_1"]) == 0
    assert lane_changes(["ab_cd_0", "ab_cd_1", "ab_cd_0"]) == 2  # edge ids with underscores
    assert lane_changes([]) == 0


def test_closed_loop_summary_uses_the_unit_names():
    trace = EpisodeTrace(scenario="straight", seed=7, speed=[2.0, 4.0], throttle=[0.5, 0.0], brake=[0.0, 0.4],
                         gap=[float("inf"), 12.5], lane_id=["A2B_0", "A2B_1"], style=[0.2, 0.2],
                         steer=[0.0, 0.0], x=[0.0, 1.0], y=[0.0, 0.0], lane_offset=[0.0, 0.1])
    trace.outcome, trace.route_completion = "timeout", 0.4
    row = summarize(trace, style=0.2)
    assert row["mean_speed_mps"] == 3.0 and row["min_gap_m"] == 12.5 and row["lane_changes"] == 1
    assert row["brake_fraction"] == 0.5 and row["steps"] == 2
    assert not set(RENAMED_SUMMARY_KEYS) & set(row)
    assert aggregate([row])["mean_speed_mps"] == 3.0


def test_eval_results_cached_under_the_old_key_names_still_load(tmp_path):
    old = {"key": "k1", "summary": {"mean_speed": 5.5, "min_gap": None, "lane_changes": 2, "outcome": "completed"}}
    (tmp_path / "k1.json").write_text(json.dumps(old))
    summary = ResultCache(tmp_path).get("k1")["summary"]
    assert summary == {"mean_speed_mps": 5.5, "min_gap_m": None, "lane_changes": 2, "outcome": "completed"}
    current = {"mean_speed_mps": 1.0, "min_gap_m": 3.0}
    assert upgrade_summary(current) is current
