"""Generated maps through every command: a `generate` folder in collect, drive, eval, bench and demo, and
`<family>:random` drawing (and recording) a map per episode."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest

from drive_fixtures import tiny_checkpoint
from stage_sumo.cli import main
from stage_sumo.collect.format import EPISODE_METADATA_KEY
from stage_sumo.errors import UserError
from stage_sumo.scenarios import resolve_scenarios
from stage_sumo.scenarios.generate import generate_map


@pytest.fixture(scope="module")
def maps(tmp_path_factory):
    out = tmp_path_factory.mktemp("generated") / "right_turn_maps"
    assert main(["scenarios", "generate", "--family", "right_turn", "--count", "2", "--seed", "500",
                 "--out", str(out)]) == 0
    return out


def test_a_generated_folder_works_with_every_command(maps, tmp_path, capsys):
    folder = maps / "right_turn_s000500"
    capsys.readouterr()
    assert main(["demo", "--scenario", str(folder), "--driver", "normal"]) == 0
    assert "right_turn_s000500" in capsys.readouterr().out
    assert main(["bench", "--scenario", str(folder), "--steps", "30"]) == 0
    assert "right_turn_s000500" in capsys.readouterr().out
    data = tmp_path / "data"
    assert main(["collect", "--driver", "normal", "--scenario", str(folder), "--episodes", "1", "--out", str(data),
                 "--no-progress"]) == 0
    manifest = json.loads((data / "manifest.json").read_text())
    (entry,) = manifest["episodes"]
    assert entry["scenario"] == "right_turn_s000500" and entry["map"]["seed"] == 500
    ckpt = tiny_checkpoint(tmp_path / "ckpt")
    report = tmp_path / "drive.json"
    assert main(["drive", "--scenario", str(folder), "--checkpoint", str(ckpt), "--headless", "--episodes", "1",
                 "--report", str(report)]) == 0
    assert json.loads(report.read_text())["episodes"][0]["scenario"] == "right_turn_s000500"
    out = tmp_path / "report"
    # The directory of maps (both of them), the fixed map and unseen generated maps, in one evaluation.
    assert main(["eval", "--no-progress", "--checkpoint", str(ckpt), "--scenario", f"{maps},right_turn,right_turn:random",
                 "--seeds", "2", "--styles", "-1", "1", "--aggressiveness", "0.5", "--imitation-episodes", "0",
                 "--max-steps", "15", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["scenarios"] == ["right_turn_s000500", "right_turn_s000501", "right_turn", "right_turn_random"]
    episodes = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    unseen = [e for e in episodes if e["scenario"] == "right_turn_random"]
    assert {e["map"]["seed"] for e in unseen} == {100000, 100001}  # a map per evaluation seed
    side_by_side = results["maps"]["right_turn"]
    assert side_by_side["fixed"] == "right_turn" and side_by_side["unseen"] == "right_turn_random"
    for method in ("stage", "expert"):
        for side in ("fixed", "unseen"):
            assert side_by_side["methods"][method][side]["episodes"] > 0
    # (D) reads the very ACR of (C): the same strict and lenient numbers, not another measure under its name.
    for side, scenario in (("fixed", "right_turn"), ("unseen", "right_turn_random")):
        cell = side_by_side["methods"]["stage"][side]
        block = results["safety"]["methods"]["stage"]["by_scenario"][scenario]
        assert (cell["strict_acr_pct"], cell["lenient_acr_pct"], cell["completed_pct"]) == \
            (block["mean_pct"], block["lenient_mean_pct"], block["completed_pct"])
    assert side_by_side["methods"]["stage"]["unseen"]["rho"] is not None or \
        side_by_side["methods"]["stage"]["unseen"]["levels"] is not None
    assert "## (D) Unseen maps" in (out / "report.md").read_text()


def test_family_random_draws_and_records_a_map_per_episode(tmp_path, capsys):
    data = tmp_path / "data"
    assert main(["collect", "--driver", "aggressive", "--scenario", "straight:random", "--episodes", "2",
                 "--seed", "3", "--out", str(data), "--no-progress"]) == 0
    manifest = json.loads((data / "manifest.json").read_text())
    assert manifest["scenarios"] == ["straight_random"]
    episodes = manifest["episodes"]
    assert len({e["map"]["name"] for e in episodes}) == 2
    for entry in episodes:
        # The map seed is the episode seed, and the recorded parameters are that map's.
        assert entry["map"]["seed"] == entry["seed"]
        assert entry["map"]["parameters"] == generate_map("straight", entry["seed"]).parameters
        stored = json.loads(pq.read_schema(data / entry["file"]).metadata[EPISODE_METADATA_KEY])
        assert stored["map"] == entry["map"]


def test_one_resolution_for_every_spelling(maps, tmp_path):
    names = [s.label for s in resolve_scenarios(f"left_turn,{maps},right_turn:random,straight:7")]
    assert names == ["left_turn", "right_turn_s000500", "right_turn_s000501", "right_turn_random", "straight_s000007"]
    (fixed, folder) = resolve_scenarios(f"straight,{maps / 'right_turn_s000500' / 'scenario.yaml'}")
    assert fixed.scenario().name == "straight" and folder.scenario().generated["seed"] == 500
    # The labels a dataset gives generated scenarios resolve back to their source.
    assert [s.spec for s in resolve_scenarios("left_turn_random,right_turn_s000500")] == ["left_turn:random",
                                                                                          "right_turn:500"]
    random_source, = resolve_scenarios("left_turn:random")
    assert random_source.scenario(11).name == "left_turn_s000011"
    assert random_source.scenario(11).folder == random_source.scenario(11).folder  # cached, not rewritten
    for bad, expect in (("left_turn:random,left_turn:random", "twice"), ("nowhere:random", "unknown family"),
                        ("nowhere", "unknown scenario 'nowhere'"), (str(tmp_path), "holds no scenario.yaml")):
        with pytest.raises(UserError, match=expect):
            resolve_scenarios(bad)


def test_eval_refuses_generated_maps_seen_in_training(tmp_path, monkeypatch):
    from stage_sumo.evaluation import methods

    ckpt = tiny_checkpoint(tmp_path / "ckpt")
    stage = methods.resolve_methods(str(ckpt), None, None)
    # Trained on the folder of map 100000 (as `scenarios generate` writes it): its episodes say so.
    monkeypatch.setattr(methods, "training_episodes", lambda path: {("left_turn_s100000", 7)})
    with pytest.raises(UserError, match="generated map 'left_turn_s100000' is in the training data"):
        methods.check_unseen(stage, ["left_turn_random"], [100000, 100001])
    methods.check_unseen(stage, ["left_turn_random"], [100001])
    # Trained on `left_turn:random` episode 100001: the same map.
    monkeypatch.setattr(methods, "training_episodes", lambda path: {("left_turn_random", 100001)})
    with pytest.raises(UserError, match="in the training data"):
        methods.check_unseen(stage, ["left_turn_random"], [100001])


def test_gym_env_draws_the_map_of_each_reset_seed():
    from stage_sumo.env import StageSumoEnv

    env = StageSumoEnv("left_turn:random")
    try:
        env.reset(seed=3)
        assert env.world.scenario.name == "left_turn_s000003"
        obs, *_ = env.step(env.action_space.sample())
        env.reset(seed=4)
        assert env.world.scenario.name == "left_turn_s000004" and env.world.state.step == 0
        assert set(obs) == set(env.observation_space.spaces)
    finally:
        env.close()
