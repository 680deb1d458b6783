"""The policy driver: the style value reaches the policy, and the execute mode decides what is applied.

The oracle is the loaded policy itself, called directly on an observation built by an independent
ObservationBuilder: the driver under test must hand it the style it was given and apply its output.
"""

from __future__ import annotations

import numpy as np
import pytest

from drive_fixtures import RecordingPolicy
from stage_sumo.checkpoints import load_policy_or_fail
from stage_sumo.drivers.policy import CAUTIOUS_BRAKE_MARGIN, PolicyDriver, check_style
from stage_sumo.errors import UserError
from stage_sumo.observations import observation_config_for
from stage_sumo.observations import ObservationBuilder
from stage_sumo.sim.world import World
from training.inference import PolicyOutput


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


class PlannedPolicy:
    """The real policy's observation spec, but a plan and controls the test chooses (the driver is under test)."""

    def __init__(self, policy, trajectory, steer=0.0, throttle=0.0, brake=0.0):
        self.observation_spec = policy.observation_spec
        self.output = PolicyOutput(np.asarray(trajectory, np.float32), steer, throttle, brake)

    def act(self, observation, style=0.0):
        return self.output


def _plan(speed_mps: float, lateral_m_per_step2: float = 0.0, decel_mps2: float = 0.0) -> np.ndarray:
    """A 1 s plan in the ego frame at 0.1 s steps: forward at `speed_mps` (slowing by `decel_mps2`), curving
    sideways by lateral_m_per_step2 * k**2 at step k (+ = left)."""
    k = np.arange(1, 11, dtype=np.float64)
    t = 0.1 * k
    x = speed_mps * t - 0.5 * decel_mps2 * t ** 2
    return np.stack([x, lateral_m_per_step2 * k ** 2], axis=1)


def _tracked(policy, scenario: str, trajectory, execute: str = "trajectory", **controls):
    with World(scenario) as world:
        world.reset(seed=3)
        driver = PolicyDriver(PlannedPolicy(policy, trajectory, **controls), execute=execute)
        driver.reset(world, 3)
        return driver.act(world), world.ego.speed


@pytest.mark.parametrize("scenario", ["straight", "right_turn"])  # ego heading 0 and pi/2: the plan is in the ego frame
def test_tracking_a_plan_speeds_up_slows_down_and_steers_the_way_it_leads(policy, scenario):
    ahead, v0 = _tracked(policy, scenario, _plan(16.0))
    assert ahead.throttle > 0.2 and ahead.brake == 0.0 and abs(ahead.steer) < 0.02, ahead
    slower, _ = _tracked(policy, scenario, _plan(1.0))
    assert slower.brake > 0.1 and slower.throttle == 0.0, (slower, v0)
    # a plan that goes nowhere (within 0.5 m in 1 s) means stop: brake, and no steering from two close points
    stop, _ = _tracked(policy, scenario, np.tile([[0.02, 0.0]], (10, 1)))
    assert stop.brake > 0.2 and stop.throttle == 0.0 and stop.steer == 0.0, stop
    # the same start speed, a plan that decelerates: less throttle (its acceleration target is negative)
    braking, _ = _tracked(policy, scenario, _plan(v0, decel_mps2=4.0))
    steady, _ = _tracked(policy, scenario, _plan(v0))
    assert (braking.throttle, -braking.brake) < (steady.throttle, -steady.brake), (braking, steady)
    left, _ = _tracked(policy, scenario, _plan(v0, 0.02))
    sharper, _ = _tracked(policy, scenario, _plan(v0, 0.05))
    right, _ = _tracked(policy, scenario, _plan(v0, -0.02))
    assert 0.02 < left.steer < sharper.steer and right.steer < -0.02, (left, sharper, right)
    assert right.steer == pytest.approx(-left.steer, abs=0.02)


def test_cautious_mode_applies_the_controls_unless_the_plan_brakes_harder(policy):
    """`cautious`: the policy's steer always; its throttle/brake unless tracking its own plan would brake
    harder (by more than CAUTIOUS_BRAKE_MARGIN), then the plan's braking."""
    _, v0 = _tracked(policy, "straight", _plan(8.0))
    controls = {"steer": 0.1, "throttle": 0.4, "brake": 0.0}
    steady, _ = _tracked(policy, "straight", _plan(v0), execute="cautious", **controls)
    assert (steady.steer, steady.throttle, steady.brake) == pytest.approx((0.1, 0.4, 0.0))
    slowing, _ = _tracked(policy, "straight", _plan(1.0), execute="cautious", **controls)
    tracked, _ = _tracked(policy, "straight", _plan(1.0), execute="trajectory", **controls)
    assert slowing.steer == pytest.approx(0.1) and slowing.throttle == 0.0 and tracked.brake > 0.1
    assert slowing.brake == pytest.approx(tracked.brake)
    harder, _ = _tracked(policy, "straight", _plan(1.0), execute="cautious", steer=-0.2, throttle=0.0, brake=1.0)
    assert (harder.steer, harder.throttle, harder.brake) == pytest.approx((-0.2, 0.0, 1.0))
    # a plan that brakes a little more than the controls (within the margin) leaves the controls alone
    light = tracked.brake - CAUTIOUS_BRAKE_MARGIN / 2
    close, _ = _tracked(policy, "straight", _plan(1.0), execute="cautious", steer=0.0, throttle=0.0, brake=light)
    assert (close.throttle, close.brake) == pytest.approx((0.0, light))


def test_controls_mode_applies_the_policys_controls_clipped_to_their_ranges(policy):
    with World("straight") as world:
        world.reset(seed=3)
        for given, applied in [((3.0, 2.0, -1.0), (1.0, 1.0, 0.0)), ((-3.0, -0.5, 4.0), (-1.0, 0.0, 1.0)),
                               ((0.25, 0.5, 0.125), (0.25, 0.5, 0.125))]:
            driver = PolicyDriver(PlannedPolicy(policy, _plan(8.0), *given))
            driver.reset(world, 3)
            action = driver.act(world)
            assert (action.steer, action.throttle, action.brake) == applied
            assert len(driver.step_times_s) == 1 and 0.0 < driver.step_times_s[0] < 5.0


def test_reset_forgets_the_last_plan(policy):
    driver = PolicyDriver(policy, show_extremes=True)
    with World("straight") as world:
        world.reset(seed=3)
        driver.reset(world, 3)
        driver.act(world)
        assert driver.last_trajectory is not None and set(driver.extreme_trajectories) == {-1.0, 1.0}
        driver.reset(world, 4)
        assert driver.last_trajectory is None and driver.extreme_trajectories == {}


@pytest.mark.parametrize("value, message", [
    (1.5, "style must be in [-1, 1], got 1.5"), (-1.01, "style must be in [-1, 1], got -1.01"),
    (float("nan"), "style must be in [-1, 1], got nan"), ("fast", "style must be a number in [-1, 1], got 'fast'"),
])
def test_a_style_outside_the_knob_is_refused_by_name(value, message):
    with pytest.raises(UserError) as err:
        check_style(value)
    assert str(err.value) == message
    assert check_style(1.0) == 1.0 and check_style(-1.0) == -1.0 and check_style("0.25") == 0.25


def test_an_unknown_execute_mode_is_refused_by_name(policy):
    with pytest.raises(UserError) as err:
        PolicyDriver(policy, execute="plan")
    assert str(err.value) == "--execute must be one of controls, trajectory, cautious, got 'plan'"
