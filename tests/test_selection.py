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


def test_a_candidate_that_flattens_the_knob_is_passed_over_when_another_keeps_it():
    rows = [{"step": 1, "acr_pct": 95.0, "by_scenario_pct": {"a": 95.0}, "rho_by_scenario": {"a": 0.95, "b": 0.93}},
            {"step": 2, "acr_pct": 97.0, "by_scenario_pct": {"a": 97.0}, "rho_by_scenario": {"a": 0.95, "b": 0.88}},
            {"step": 3, "acr_pct": 99.0, "by_scenario_pct": {"a": 99.0}, "rho_by_scenario": {"a": 0.95, "b": None}}]
    assert pick_best(rows)["step"] == 3  # completion alone
    assert pick_best(rows, min_rho=0.9)["step"] == 1  # 2 drives safer with a flatter knob; 3's rho is undefined
    assert pick_best(rows[1:], min_rho=0.9)["step"] == 3  # none keeps it: completion among all


def test_selection_reports_each_scenarios_rho_from_its_own_episodes(tmp_path):
    """ρ(style, rule aggressiveness) per scenario, from the very episodes the candidate drove (the cache), so
    `--min-rho` judges the knob on validation seeds and not on the evaluation."""
    from stage_sumo.evaluation.metrics import spearman

    ckpt = tmp_path / "run"
    _snapshot(ckpt / "snapshots" / "step_000100.pt", step=100, val_loss=0.5)
    config = SelectionConfig(scenarios=("straight",), styles=(-1.0, 1.0), seeds_per_scenario=2, max_steps=80,
                             min_rho=0.5)
    report = select_best(ckpt, config, progress=False)
    row = report["candidates"][0]
    cached = [json.loads(f.read_text()) for f in (ckpt / "selection_cache").glob("*.json")]
    assert len(cached) == 4
    expected = spearman([c["style"] for c in cached], [c["summary"]["aggressiveness_score"] for c in cached])
    assert row["rho_by_scenario"]["straight"] == pytest.approx(expected)
    assert row["rho_by_scenario"]["straight"] > 0.5  # the bundled model's knob: +1 drives more aggressively than -1
    saved = json.loads((ckpt / "selection.json").read_text())
    assert saved["min_rho"] == 0.5 and "rho(style, rule aggressiveness) >= 0.5" in saved["criterion"]


@pytest.mark.parametrize("extra", [["--min-rho", "0.9", "--styles", "0"], ["--min-rho", "2"]])
def test_min_rho_needs_two_styles_and_a_correlation(tmp_path, capsys, extra):
    from stage_sumo.cli import main

    (tmp_path / "ckpt").mkdir()
    assert main(["select", str(tmp_path / "ckpt"), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert "--min-rho" in err and len(err.splitlines()) == 1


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
