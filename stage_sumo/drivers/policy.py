"""The trained STAGE policy as a driver: observation -> policy -> action, with a live style value.

`execute="controls"` applies the predicted steer/throttle/brake (as the paper);
`execute="trajectory"` tracks the predicted 1 s trajectory with the project's
path tracker and speed controller instead;
`execute="cautious"` applies the predicted controls, except that when tracking the predicted
trajectory would brake harder (by more than `CAUTIOUS_BRAKE_MARGIN`), it brakes as the plan says.
Why: the two heads fail differently. The controls head copies the ego's own motion and keeps its
speed into the right turn (docs/results/issue11: it enters at 12-16 m/s where the experts enter at
4-6); the trajectory head slows down there, but its path tracker leaves the road and closes on
leaders. Both are the same network's output for the same observation and style.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from stage_sumo.drivers.control import speed_control, track_path
from stage_sumo.errors import UserError
from stage_sumo.observations import ObservationBuilder, observation_config_for
from stage_sumo.sim.ego import Action
from stage_sumo.sim.geometry import Polyline
from stage_sumo.sim.world import World

EXECUTE_MODES = ("controls", "trajectory", "cautious")
EXECUTE_HELP = ("apply the predicted controls (default, as the paper), track the predicted trajectory, or 'cautious': "
                "the controls, braking as the trajectory does where it brakes harder")
"""The `--execute` help of every command that drives a policy (drive, eval, the measurement scripts)."""
CAUTIOUS_BRAKE_MARGIN = 0.05
"""`cautious` takes the plan's braking only when it brakes harder than the controls by more than this: the
plan's speed runs a little below the ego's when nothing is in the way, and following every such small
braking made the conservative style too slow to finish the straight road in time (chosen on validation
seeds 61000-61007, not on the evaluation seeds)."""


def check_style(value: float) -> float:
    """A style value must be a number in [-1, 1]."""
    try:
        style = float(value)
    except (TypeError, ValueError):
        raise UserError(f"style must be a number in [-1, 1], got {value!r}") from None
    if not math.isfinite(style) or not -1.0 <= style <= 1.0:
        raise UserError(f"style must be in [-1, 1], got {value!r}")
    return style


@dataclass
class PolicyDriver:
    """Drives with a trained policy; `style` may be changed between steps (the slider)."""

    policy: object
    style: float = 0.0
    execute: str = "controls"
    show_extremes: bool = False
    """Also plan for style -1 and +1 each step (the faint trajectories of the window)."""
    name: str = "policy"
    aggressiveness: float = math.nan
    shield: object = None
    """A `drivers.shield.Shield` (or one of its parts) filtering every action (None: the actions as they are)."""
    last_trajectory: np.ndarray | None = field(default=None, init=False)
    extreme_trajectories: dict[float, np.ndarray] = field(default_factory=dict, init=False)
    step_times_s: list[float] = field(default_factory=list, init=False)

    def __post_init__(self):
        if self.execute not in EXECUTE_MODES:
            raise UserError(f"--execute must be one of {', '.join(EXECUTE_MODES)}, got {self.execute!r}")
        self.style = check_style(self.style)
        self.builder = ObservationBuilder(observation_config_for(self.policy.observation_spec))

    def reset(self, world: World, seed: int) -> None:
        self._s = None
        self.last_trajectory = None
        self.extreme_trajectories = {}
        if self.shield is not None:
            self.shield.reset()

    def act(self, world: World) -> Action:
        t0 = time.perf_counter()
        obs = self.builder.build(world)
        if self.show_extremes:
            batch = {k: np.repeat(v[None], 3, axis=0) for k, v in obs.items()}
            outs = self.policy.act_batch(batch, np.array([self.style, -1.0, 1.0]))
            out = outs[0]
            self.extreme_trajectories = {-1.0: outs.trajectory[1], 1.0: outs.trajectory[2]}
        else:
            out = self.policy.act(obs, self.style)
        self.last_trajectory = out.trajectory
        controls = Action(float(np.clip(out.steer, -1, 1)), float(np.clip(out.throttle, 0, 1)),
                          float(np.clip(out.brake, 0, 1)))
        if self.execute == "controls":
            action = controls
        elif self.execute == "trajectory":
            action = self._track(world, out.trajectory)
        else:
            throttle, brake = self._plan_speed_control(world, self._plan_in_ego_frame(out.trajectory))
            # the plan slows down harder than the controls: follow its braking, keep the controls' steer
            action = Action(controls.steer, throttle, brake) if brake > controls.brake + CAUTIOUS_BRAKE_MARGIN \
                else controls
        if self.shield is not None:
            action = self.shield.filter(world, action)
        self.step_times_s.append(time.perf_counter() - t0)
        return action

    @staticmethod
    def _plan_in_ego_frame(trajectory: np.ndarray) -> np.ndarray:
        """The plan with the ego's position (the origin) in front: [T + 1, 2] float64."""
        return np.vstack([[0.0, 0.0], np.asarray(trajectory, dtype=np.float64)])

    @staticmethod
    def _plan_speed_control(world: World, local: np.ndarray) -> tuple[float, float]:
        """(throttle, brake) to drive at the speed the plan implies (`local`: `_plan_in_ego_frame`)."""
        dt = world.config.step_length_s
        step_len = np.linalg.norm(np.diff(local, axis=0), axis=1)
        # Speed over the first half second of the plan; the end of the plan says whether to stop.
        target_speed = float(step_len[:5].mean() / dt)
        accel = float((step_len[5:].mean() - step_len[:5].mean()) / dt / (5 * dt))
        if np.linalg.norm(local[-1]) < 0.5:
            target_speed = 0.0
        return speed_control(world.ego.speed, target_speed, world.params, accel_target=accel)

    def _track(self, world: World, trajectory: np.ndarray) -> Action:
        """Follow the planned trajectory: steer along it, and drive at the speed it implies."""
        ego = world.ego
        c, s = math.cos(ego.heading), math.sin(ego.heading)
        local = self._plan_in_ego_frame(trajectory)
        world_pts = np.stack([ego.x + local[:, 0] * c - local[:, 1] * s, ego.y + local[:, 0] * s + local[:, 1] * c], -1)
        throttle, brake = self._plan_speed_control(world, local)
        if local.shape[0] >= 3 and np.linalg.norm(local[-1]) > 1.0:
            steer, _ = track_path(ego, Polyline(world_pts), world.params)
        else:
            steer = 0.0
        return Action(steer, throttle, brake)
