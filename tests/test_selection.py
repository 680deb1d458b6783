"""Closed-loop model selection: best.pt is the candidate that drives best, not the one with the lowest loss."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from stage_sumo.checkpoints import BUNDLED_MODEL, FIRST_EVAL_SEED
from stage_sumo.evaluation.selection import (
    EVAL_SEED_RESERVE,
    SelectionConfig,
    VALIDATION_FIRST_SEED,
    pick_best,
    select_best,
    strict_completion,
)
from training.checkpoint import DIGEST_KEY, load_checkpoint, save_checkpoint


def _snapshot(path, step: int, val_loss: float, steer_bias: float | None = None) -> None:
    payload = load_checkpoint(BUNDLED_MODEL)
    payload.pop(DIGEST_KEY)
    payload["training_state"] = {**payload["training_state"], "step": step}
    payload["metrics"] = {**payload.get("metrics", {}), "loss": val_loss}
    if steer_bias is not None:  # a policy that steers hard left: leaves the road within seconds
        state = dict(payload["model_state"])
        bias = state["control_head.bias"].clone()
        bias[0] = steer_bias
        state["control_head.bias"] = bias
        payload["model_state"] = state
    save_checkpoint(path, payload)


def test_best_is_chosen_by_closed_loop_completion_not_by_validation_loss(tmp_path):
    ckpt = tmp_path / "run"
    _snapshot(ckpt / "snapshots" / "step_000100.pt", step=100, val_loss=0.9)
    _snapshot(ckpt / "snapshots" / "step_000200.pt", step=200, val_loss=0.1, steer_bias=20.0)  # lower loss, drives off
    shutil.copyfile(ckpt / "snapshots" / "step_000200.pt", ckpt / "last.pt")
    shutil.copyfile(ckpt / "snapshots" / "step_000200.pt", ckpt / "best.pt")  # what the validation loss picked
    config = SelectionConfig(scenarios=("straight",), styles=(0.0,), seeds_per_scenario=1, max_steps=60)
    report = select_best(ckpt, config, progress=False)

    by_step = {row["step"]: row for row in report["candidates"]}
    assert set(by_step) == {100, 200}
    assert by_step[100]["acr_pct"] > by_step[200]["acr_pct"]
    assert by_step[200]["outcomes"] == {"off_road": 1}
    assert report["best"]["step"] == 100
    assert load_checkpoint(ckpt / "best.pt")["training_state"]["step"] == 100
    assert json.loads((ckpt / "selection.json").read_text())["best"]["step"] == 100
    # rerunning reads the cached episodes and decides the same
    assert select_best(ckpt, config, progress=False)["best"]["step"] == 100


def test_validation_seeds_avoid_training_and_evaluation_seeds():
    config = SelectionConfig(scenarios=("straight",), seeds_per_scenario=3,
                             excluded_seeds=frozenset({VALIDATION_FIRST_SEED, VALIDATION_FIRST_SEED + 2}))
    seeds = config.seed_list()
    assert seeds == [VALIDATION_FIRST_SEED + 1, VALIDATION_FIRST_SEED + 3, VALIDATION_FIRST_SEED + 4]
    assert all(not FIRST_EVAL_SEED <= s < FIRST_EVAL_SEED + EVAL_SEED_RESERVE for s in seeds)


def test_validation_seeds_start_where_asked_and_still_skip_the_evaluation_block():
    fresh = SelectionConfig(scenarios=("straight",), seeds_per_scenario=3, first_seed=130_000)
    assert fresh.seed_list() == [130_000, 130_001, 130_002]
    straddling = SelectionConfig(scenarios=("straight",), seeds_per_scenario=2, first_seed=FIRST_EVAL_SEED - 1,
                                 excluded_seeds=frozenset({FIRST_EVAL_SEED - 1}))
    assert straddling.seed_list() == [FIRST_EVAL_SEED + EVAL_SEED_RESERVE, FIRST_EVAL_SEED + EVAL_SEED_RESERVE + 1]


@pytest.mark.parametrize("value", ["-1", "1000000"])
def test_a_first_seed_out_of_range_is_one_line_naming_the_option(tmp_path, capsys, value):
    from stage_sumo.cli import main

    (tmp_path / "ckpt").mkdir()
    assert main(["select", str(tmp_path / "ckpt"), "--first-seed", value]) == 2
    err = capsys.readouterr().err.strip()
    assert "--first-seed" in err and value in err and len(err.splitlines()) == 1


def test_pick_best_prefers_completion_then_the_worse_scenario_then_the_later_step():
    rows = [{"step": 1, "acr_pct": 90.0, "by_scenario_pct": {"a": 95.0, "b": 85.0}},
            {"step": 2, "acr_pct": 90.0, "by_scenario_pct": {"a": 90.0, "b": 90.0}},
            {"step": 3, "acr_pct": 80.0, "by_scenario_pct": {"a": 80.0, "b": 80.0}},
            {"step": 4, "acr_pct": 90.0, "by_scenario_pct": {"a": 90.0, "b": 90.0}}]
    assert pick_best(rows)["step"] == 4
    assert strict_completion({"outcome": "collision", "route_completion": 0.4}) == pytest.approx(0.4)
    assert strict_completion({"outcome": "completed", "route_completion": 1.0}) == 1.0


def test_generated_map_scenarios_are_scored_per_family(tmp_path):
    """`--scenario straight:random` episodes name their own map; the per-scenario ACR must still count them
    (it was NaN, and selection.json could not be written)."""
    ckpt = tmp_path / "run"
    _snapshot(ckpt / "snapshots" / "step_000100.pt", step=100, val_loss=0.5)
    _snapshot(ckpt / "snapshots" / "step_000200.pt", step=200, val_loss=0.1, steer_bias=20.0)
    config = SelectionConfig(scenarios=("straight", "straight:random"), styles=(0.0,), seeds_per_scenario=1,
                             max_steps=60)
    report = select_best(ckpt, config, progress=False)

    by_step = {row["step"]: row for row in report["candidates"]}
    assert by_step[200]["outcomes"] == {"off_road": 2}
    for row in by_step.values():
        assert set(row["by_scenario_pct"]) == {"straight", "straight_random"}
        assert all(0.0 <= value <= 100.0 for value in row["by_scenario_pct"].values())
    assert by_step[100]["by_scenario_pct"]["straight_random"] > by_step[200]["by_scenario_pct"]["straight_random"]
    assert report["best"]["step"] == 100
