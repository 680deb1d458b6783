"""Recovery data against real SUMO episodes: DART noise and the DAgger shadow expert.

The label of a row must be what the scripted driver chooses in the state the row records; the
executed action is what moved the car. Both are checked by replay: a fresh world on the same seed
driven with the recorded *executed* actions reaches the same states, and a fresh scripted driver
acting in it (shadow) must produce exactly the recorded labels.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from stage_sumo.collect.episode import CollectJob, record_episode
from stage_sumo.checkpoints import BUNDLED_MODEL
from stage_sumo.drivers.policy import PolicyDriver
from stage_sumo.drivers.recovery import (
    ActionNoiseConfig,
    NoisyDriver,
    ShadowExpertDriver,
    TakeoverConfig,
    episode_style,
    expert_aggressiveness,
    style_for_aggressiveness,
)
from stage_sumo.drivers.scripted import ScriptedDriver
from stage_sumo.observations import ObservationBuilder
from stage_sumo.sim.ego import Action
from stage_sumo.sim.scenario import load_scenario
from stage_sumo.sim.world import World
from training.data import expert_consistent_valid

SEED = 4242
STEPS_S = 6.0
NOISE = ActionNoiseConfig(steer_sigma=0.05, throttle_sigma=0.1, brake_sigma=0.1)


@pytest.fixture(scope="module")
def world():
    scenario = dataclasses.replace(load_scenario("left_turn"), episode_length_s=STEPS_S)
    with World(scenario) as w:
        yield w


def _record(world, driver, seed=SEED):
    job = CollectJob(scenario=world.scenario.name, driver=driver.name, seed=seed, index=0, base_seed=0)
    return record_episode(world, driver, ObservationBuilder(), job).table.to_pandas()


def _replayed_labels(world, rows, shadow) -> np.ndarray:
    """Drive the recorded executed actions; the shadow driver's action in every state reached."""
    world.reset(SEED)
    shadow.reset(world, SEED)
    labels = []
    for _, row in rows.iterrows():
        assert world.state.step == row["step"] and world.ego.x == pytest.approx(row["x"], abs=1e-9)
        a = shadow.act(world)
        labels.append((a.steer, a.throttle, a.brake))
        if world.state.done:
            break
        world.step(Action(float(row["executed_steer"]), float(row["executed_throttle"]), float(row["executed_brake"])))
    return np.asarray(labels, dtype=np.float32)


def _labels(rows) -> np.ndarray:
    return rows[["steer", "throttle", "brake"]].to_numpy(np.float32)


def _executed(rows) -> np.ndarray:
    return rows[["executed_steer", "executed_throttle", "executed_brake"]].to_numpy(np.float32)


def test_noise_perturbs_the_executed_action_and_keeps_the_label_clean(world):
    noisy = _record(world, NoisyDriver(ScriptedDriver("normal"), NOISE))
    again = _record(world, NoisyDriver(ScriptedDriver("normal"), NOISE))
    other_seed = _record(world, NoisyDriver(ScriptedDriver("normal"), NOISE), seed=SEED + 1)
    clean = _record(world, ScriptedDriver("normal"))

    assert set(noisy["executed_action"]) == {"perturbed"} and set(clean["executed_action"]) == {"label"}
    np.testing.assert_array_equal(_executed(clean), _labels(clean))
    # deterministic per seed, different for another seed
    np.testing.assert_array_equal(_executed(noisy), _executed(again))
    np.testing.assert_array_equal(_labels(noisy), _labels(again))
    assert len(other_seed) != len(noisy) or not np.array_equal(_executed(other_seed), _executed(noisy))
    # perturbed: the steer residual is the configured noise (unclipped region)
    residual = noisy["executed_steer"] - noisy["steer"]
    assert 0.6 * NOISE.steer_sigma < residual.std() < 1.4 * NOISE.steer_sigma
    assert abs(residual.mean()) < 0.5 * NOISE.steer_sigma
    # the same first state gives the same clean label; the noise changes only what was executed
    np.testing.assert_array_equal(_labels(noisy)[0], _labels(clean)[0])
    assert not np.array_equal(_executed(noisy)[0], _labels(noisy)[0])
    # labels are the clean driver's action in the states the perturbed car reached
    np.testing.assert_array_equal(_replayed_labels(world, noisy, ScriptedDriver("normal")), _labels(noisy))
    # the 1 s targets follow the executed motion: first target point = next pose in the ego frame
    x, y, h = (noisy[c].to_numpy() for c in ("x", "y", "heading"))
    dx, dy = x[1:] - x[:-1], y[1:] - y[:-1]
    forward = dx * np.cos(h[:-1]) + dy * np.sin(h[:-1])
    first = np.stack(noisy["target_traj"].to_numpy())[:-1, 0]
    np.testing.assert_allclose(first, forward, atol=1e-4)


def test_style_to_aggressiveness_mapping_is_monotone_and_invertible():
    styles = np.linspace(-1, 1, 21)
    aggressiveness = [expert_aggressiveness(s) for s in styles]
    assert aggressiveness[0] == pytest.approx(0.05) and aggressiveness[10] == pytest.approx(0.5)
    assert aggressiveness[-1] == pytest.approx(0.95) and np.all(np.diff(aggressiveness) > 0)
    for s in styles:
        assert style_for_aggressiveness(expert_aggressiveness(s)) == pytest.approx(s)
    assert expert_aggressiveness(1.0, (10.0, 90.0)) == pytest.approx(0.9)
    drawn = [episode_style(seed) for seed in range(200)]
    assert min(drawn) < -0.8 and max(drawn) > 0.8 and episode_style(7) == episode_style(7)


def test_shadow_expert_labels_the_policys_states_and_takes_over_on_drift(world):
    from training import load_policy

    policy = load_policy(BUNDLED_MODEL)

    def make(takeover):
        return ShadowExpertDriver(PolicyDriver(policy), lambda a: ScriptedDriver("normal", aggressiveness=a),
                                  takeover=takeover)

    # how far from its lane's centre the policy gets in these 6 s when nothing takes over (a bound no state
    # reaches); a bound at half of that is certainly crossed, whichever model is bundled, and the run is the
    # same as this one up to that step (same seed)
    never = TakeoverConfig(max_lane_offset_m=1e9, max_heading_error_rad=1e9, min_ttc_s=-1.0,
                           max_decel_caused_mps2=1e9, expert_brake_alarm=2.0)
    free = _record(world, make(never))
    assert set(free["executed_action"]) == {"policy"}
    reached = float(np.abs(free["lane_offset"]).max())
    assert reached > 0.0
    takeover = dataclasses.replace(never, max_lane_offset_m=reached / 2, takeover_s=0.5)

    driver = make(takeover)
    rows = _record(world, driver)
    kinds = set(rows["executed_action"])
    assert kinds == {"policy", "label"}, kinds
    assert driver.takeovers and all(reason for _, reason in driver.takeovers)
    assert driver.takeovers[0][1] == "lane_offset"
    first = int(np.flatnonzero(rows["executed_action"].to_numpy() == "label")[0])
    np.testing.assert_array_equal(_executed(rows.iloc[:first]), _executed(free.iloc[:first]))
    expected_a = expert_aggressiveness(episode_style(SEED))
    assert rows["aggressiveness"].iloc[0] == pytest.approx(expected_a, abs=1e-9)
    by_policy = rows["executed_action"] == "policy"
    # where the policy drove, what moved the car is not the label; during takeovers it is
    assert np.abs(_executed(rows[by_policy]) - _labels(rows[by_policy])).max() > 1e-3
    np.testing.assert_array_equal(_executed(rows[~by_policy]), _labels(rows[~by_policy]))
    # the trainer's trajectory target ends at the policy's first own step: a policy row has none
    valid = expert_consistent_valid(rows["target_valid"].to_numpy(), rows["executed_action"].to_numpy())
    assert (valid[by_policy.to_numpy()] == 0).all()
    takeover_rows = np.flatnonzero(~by_policy.to_numpy())
    assert valid[takeover_rows].max() > 0 and (valid <= rows["target_valid"].to_numpy()).all()
    # the label is the expert's action in the states the policy reached
    shadow = ScriptedDriver("normal", aggressiveness=expected_a)
    np.testing.assert_array_equal(_replayed_labels(world, rows, shadow), _labels(rows))
    # deterministic: the same seed gives the same episode
    np.testing.assert_array_equal(_executed(_record(world, make(takeover))), _executed(rows))


@pytest.mark.parametrize("argv, message", [
    (["--driver", "mixed", "--noise", "-0.1"], "--noise must be >= 0"),
    (["--driver", "mixed", "--noise-steer", "x"], "--noise-steer must be a number"),
    (["--driver", "policy", "--noise", "0.1"], "--noise applies to the scripted drivers"),
    (["--driver", "normal", "--expert", "aggressive"], "--checkpoint and --expert apply to --driver policy"),
    (["--driver", "policy", "--expert", "wild"], "unknown --expert 'wild'"),
    (["--driver", "policy", "--checkpoint", "/no/such.pt"], "does not exist"),
])
def test_recovery_options_are_checked_before_anything_is_written(argv, message, tmp_path):
    import argparse

    from stage_sumo.collect.cli import add_parser, config_from_args
    from stage_sumo.errors import UserError

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    args = parser.parse_args(["collect", *argv, "--scenario", "straight", "--out", str(tmp_path / "out")])
    with pytest.raises(UserError, match=message.replace("(", r"\(")):
        config_from_args(args)
    assert not (tmp_path / "out").exists()


def test_noise_options_set_every_channel_and_override_one():
    import argparse

    from stage_sumo.collect.cli import add_parser, config_from_args

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    args = parser.parse_args(["collect", "--driver", "mixed", "--noise", "0.1", "--noise-steer", "0.03",
                              "--noise-correlation-s", "0.5", "--scenario", "straight", "--out", "unused"])
    noise = config_from_args(args).noise
    assert (noise.steer_sigma, noise.throttle_sigma, noise.brake_sigma, noise.correlation_s) == (0.03, 0.1, 0.1, 0.5)


def test_correlated_noise_is_an_ou_process_with_the_configured_std_and_time_constant():
    class _Quiet:  # the noise stream alone: the wrapped driver is not consulted by _next_noise
        name, aggressiveness = "normal", 0.5

        def reset(self, world, seed):
            pass

    noisy = NoisyDriver(_Quiet(), ActionNoiseConfig(steer_sigma=0.05, throttle_sigma=0.1, correlation_s=1.0))
    noisy.reset(None, 7)
    series = np.array([noisy._next_noise(0.1).copy() for _ in range(20000)])
    assert series[:, 0].std() == pytest.approx(0.05, rel=0.1) and series[:, 1].std() == pytest.approx(0.1, rel=0.1)
    assert np.all(series[:, 2] == 0.0)
    lag1 = np.corrcoef(series[:-1, 0], series[1:, 0])[0, 1]
    assert lag1 == pytest.approx(np.exp(-0.1 / 1.0), abs=0.02)
    noisy.reset(None, 7)
    np.testing.assert_array_equal(noisy._next_noise(0.1), series[0])  # same seed, same stream
