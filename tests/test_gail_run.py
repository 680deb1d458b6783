"""`stage-sumo gail` end to end on real SUMO: a tiny run, the checkpoint drive loads, resume, bad input, check_env."""

from __future__ import annotations

import json
import shutil

import pyarrow.parquet as pq
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from drive_fixtures import tiny_checkpoint
from gail_fixtures import TINY_ENV_STEPS, tiny_gail_config
from stage_sumo.cli import main
from stage_sumo.env import StageSumoEnv
from stage_sumo.gail.envs import ROLLOUT_SEED_LOW, ScenarioCycleEnv
from stage_sumo.gail.train import train_gail
from training import load_policy
from training.checkpoint import load_checkpoint


def _metrics(out_dir) -> list[dict]:
    return [json.loads(line) for line in (out_dir / "metrics.jsonl").read_text().splitlines()]


def test_tiny_run_writes_a_checkpoint_that_drive_loads(gail_run, tmp_path):
    summary = gail_run.summary
    assert summary["env_steps"] == TINY_ENV_STEPS and summary["rollouts"] == 8 and summary["wall_time_s"] > 0
    assert 0.0 <= summary["disc_accuracy"] <= 1.0
    assert json.loads((gail_run.out_dir / "summary.json").read_text())["env_steps"] == TINY_ENV_STEPS

    lines = _metrics(gail_run.out_dir)
    assert [r["step"] for r in lines] == list(range(1, 9))
    assert [r["env_steps"] for r in lines] == [256 * k for k in range(1, 9)]
    for record in lines:
        for key in ("disc_loss", "disc_accuracy", "gail_reward_mean", "env_steps_per_s", "wall_time_s"):
            assert isinstance(record[key], float) and record[key] == record[key], key
        assert abs(record["gail_reward_mean"]) <= 5.0  # the clipped logit
    assert sum(r["episodes"] for r in lines) > 0  # the untrained car ends episodes: rollouts saw them end
    ended = [r for r in lines if r["episodes"]]
    assert all(0.0 <= r["completion_rate"] <= 1.0 and r["episode_return_mean"] is not None for r in ended)

    payload = load_checkpoint(gail_run.checkpoint)
    state = payload["training_state"]
    assert payload["variant"] == "gail" and payload["style_calibration"] == {"kind": "none"}
    assert payload["metrics"]["env_steps"] == TINY_ENV_STEPS and "disc_accuracy" in payload["metrics"]
    # The exported network is PPO's actor: its trunk and its action head as the control head.
    ppo = state["ppo_policy"]
    assert torch.equal(payload["model_state"]["control_head.weight"], ppo["action_net.weight"])
    trunk = {k: v for k, v in payload["model_state"].items() if not k.startswith("control_head.")}
    assert all(torch.equal(v, ppo[f"features_extractor.features.model.{k}"]) for k, v in trunk.items())
    assert state["rollout_seed_range"][0] == ROLLOUT_SEED_LOW and all(n > 0 for n in state["episodes_started"])

    policy = load_policy(gail_run.checkpoint)
    assert policy.variant == "gail"
    report = tmp_path / "drive.json"
    code = main(["drive", "--checkpoint", str(gail_run.checkpoint), "--scenario", "straight", "--headless",
                 "--episodes", "1", "--report", str(report)])
    assert code == 0
    episodes = json.loads(report.read_text())["episodes"]
    assert len(episodes) == 1 and episodes[0]["outcome"] and episodes[0]["steps"] >= 1


def test_resume_continues_the_same_run(gail_run, tmp_path):
    out = tmp_path / "gail"
    shutil.copytree(gail_run.out_dir, out)
    before = load_checkpoint(out / "last.pt")["training_state"]
    first_lines = _metrics(out)

    summary = train_gail(gail_run.data_dir, out, tiny_gail_config(total_env_steps=TINY_ENV_STEPS + 256),
                         network_spec="tiny", resume=True, progress=False)
    after = load_checkpoint(out / "last.pt")["training_state"]
    assert summary["env_steps"] == after["env_steps"] == TINY_ENV_STEPS + 256 and after["rollouts"] == 9
    assert after["wall_time_s"] > before["wall_time_s"]
    # Every network came back: one more rollout moves the weights by a few optimiser steps, not
    # by the distance to a fresh initialisation (Adam moves a weight by about lr per step).
    for name, steps, lr in (("ppo_policy", 8, 3e-5), ("discriminator", 2, 3e-4)):
        moved = max(float((after[name][k] - v).abs().max()) for k, v in before[name].items())
        assert moved < 20 * steps * lr, name
    # The episode schedule goes on (new seeds), it does not restart at episode 0.
    assert all(a >= b for a, b in zip(after["episodes_started"], before["episodes_started"]))
    assert sum(after["episodes_started"]) > sum(before["episodes_started"])
    lines = _metrics(out)
    assert lines[:8] == first_lines and [r["step"] for r in lines] == list(range(1, 10))
    assert lines[-1]["env_steps"] == TINY_ENV_STEPS + 256


def _gail(*args: str) -> int:
    return main(["gail", "--no-progress", *args])


def _one_line_error(capsys, *needles: str) -> None:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err


def test_bad_input_is_one_line_and_exit_2(gail_run, tmp_path, capsys):
    assert _gail(str(gail_run.data_dir), "--out", str(tmp_path / "a"), "--env-steps", "0") == 2
    _one_line_error(capsys, "--env-steps")

    no_actions = tmp_path / "no_actions"
    shutil.copytree(gail_run.data_dir, no_actions)
    episode = sorted((no_actions / "episodes").glob("*.parquet"))[0]
    table = pq.read_table(episode)
    pq.write_table(table.drop(["steer"]), episode)
    assert _gail(str(no_actions), "--out", str(tmp_path / "b"), "--no-warm-start") == 2
    _one_line_error(capsys, "steer")
    assert not (tmp_path / "b" / "last.pt").exists()

    bc = tiny_checkpoint(tmp_path / "bc", "bc")
    capsys.readouterr()  # the trainer's progress bar
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(bc, other / "last.pt")
    assert _gail(str(gail_run.data_dir), "--out", str(other), "--resume") == 2
    _one_line_error(capsys, "'bc' checkpoint", "not a GAIL run")

    assert _gail(str(gail_run.data_dir), "--out", str(tmp_path / "c"), "--warm-start", str(gail_run.checkpoint)) == 2
    _one_line_error(capsys, "'gail' checkpoint", "'bc'")

    assert _gail(str(gail_run.data_dir), "--out", str(gail_run.out_dir)) == 2  # a finished run is not overwritten
    _one_line_error(capsys, "--resume", "--overwrite")

    assert main(["train", str(gail_run.data_dir), "--out", str(tmp_path / "d"), "--variant", "gail"]) == 2
    _one_line_error(capsys, "stage-sumo gail")


def test_train_baselines_trains_gail_only_when_named_and_skips_a_finished_run(gail_run, tmp_path, capsys):
    out = tmp_path / "baselines"
    shutil.copytree(gail_run.out_dir, out / "gail")
    args = ["eval", "--train-baselines", "--no-progress", "--data", str(gail_run.data_dir), "--pairs", "unused",
            "--out", str(out), "--variants", "gail"]
    assert main([*args, "--gail-env-steps", str(TINY_ENV_STEPS)]) == 0
    assert f"gail: already trained to {TINY_ENV_STEPS} env steps, skipped" in capsys.readouterr().out
    assert json.loads((out / "baselines.json").read_text())["variants"]["gail"]["dir"] == "gail"
    assert main([*args, "--gail-env-steps", "0"]) == 2
    _one_line_error(capsys, "--gail-env-steps")


def test_envs_pass_gymnasium_check_env():
    env = StageSumoEnv("straight")
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()
    cycle = ScenarioCycleEnv(["straight", "right_turn"], seed=3)
    try:
        check_env(cycle, skip_render_check=True)
        cycle.reset(seed=3)
        _, info = cycle.reset()
        assert info["scenario"] == "right_turn" and info["seed"] >= ROLLOUT_SEED_LOW
    finally:
        cycle.close()


@pytest.mark.parametrize("outcome, kind", [("completed", "completed"), ("collision", "failed"), ("off_road", "failed"),
                                           ("off_route", "failed"), ("wrong_way", "failed"), ("conflict", "failed"),
                                           ("timeout", None), ("sumo_error", None)])
def test_episode_ends_map_to_absorbing_states(outcome, kind):
    from stage_sumo.gail.envs import absorbing_kind

    assert absorbing_kind(outcome) == kind
