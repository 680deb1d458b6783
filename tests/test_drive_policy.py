"""The policy driver: the style value reaches the policy, and the execute mode decides what is applied.

The oracle is the loaded policy itself, called directly on an observation built by an independent
ObservationBuilder: the driver under test must hand it the style it was given and apply its output.
"""

from __future__ import annotations

import numpy as np
import pytest

from drive_fixtures import RecordingPolicy
from stage_sumo.checkpoints import load_policy_or_fail
from stage_sumo.drivers.policy import PolicyDriver
from stage_sumo.observations import observation_config_for
from stage_sumo.observations import ObservationBuilder
from stage_sumo.sim.world import World


@pytest.fixture(scope="module")
def policy(tiny_checkpoint_path):
    return load_policy_or_fail(str(tiny_checkpoint_path))


def _controls(out) -> tuple[float, float, float]:
    return (float(np.clip(out.steer, -1, 1)), float(np.clip(out.throttle, 0, 1)), float(np.clip(out.brake, 0, 1)))


@pytest.mark.parametrize("show_extremes", [False, True])
def test_the_style_reaches_the_policy_and_changes_the_action(policy, show_extremes):
    builder = ObservationBuilder(observation_config_for(policy.observation_spec))
    with World("straight") as world:
        world.reset(seed=3)
        obs = builder.build(world)
        expected = {style: policy.act(obs, style) for style in (-1.0, 0.0, 1.0)}
        # The set-up can tell the styles apart: the policy plans differently at -1, 0 and +1.
        assert not np.allclose(expected[-1.0].trajectory, expected[1.0].trajectory, atol=1e-4)
        assert not np.allclose(expected[0.0].trajectory, expected[1.0].trajectory, atol=1e-4)
        for style in (-1.0, 1.0):
            driver = PolicyDriver(policy, style=style, show_extremes=show_extremes)
            driver.reset(world, 3)
            action = driver.act(world)
            np.testing.assert_allclose(driver.last_trajectory, expected[style].trajectory, atol=1e-5)
            np.testing.assert_allclose([action.steer, action.throttle, action.brake], _controls(expected[style]),
                                       atol=1e-5)
            if show_extremes:
                np.testing.assert_allclose(driver.extreme_trajectories[1.0], expected[1.0].trajectory, atol=1e-5)
                np.testing.assert_allclose(driver.extreme_trajectories[-1.0], expected[-1.0].trajectory, atol=1e-5)


def test_a_style_changed_between_steps_is_used_from_the_next_step(policy):
    recording = RecordingPolicy(policy)
    driver = PolicyDriver(recording, style=0.0)
    styles = [0.0, 0.0, 0.7, 0.7, -0.4, 1.0]
    with World("straight") as world:
        world.reset(seed=5)
        driver.reset(world, 5)
        for style in styles:
            driver.style = style
            world.step(driver.act(world))
    assert recording.styles == styles


def test_execute_trajectory_tracks_the_plan_instead_of_applying_the_controls(policy):
    """Same states, two modes: `controls` applies the policy's steer/throttle/brake, `trajectory`
    applies what tracking its plan needs, which is a different action."""
    builder = ObservationBuilder(observation_config_for(policy.observation_spec))
    tracking = PolicyDriver(policy, style=0.5, execute="trajectory")
    differs = 0
    with World("straight") as world:
        world.reset(seed=4)
        tracking.reset(world, 4)
        for _ in range(10):
            out = policy.act(builder.build(world), 0.5)
            action = tracking.act(world)
            np.testing.assert_allclose(tracking.last_trajectory, out.trajectory, atol=1e-5)
            applied = np.array([action.steer, action.throttle, action.brake])
            differs += not np.allclose(applied, _controls(out), atol=1e-3)
            world.step(action)
            if world.state.done:
                break
    assert differs >= 5
