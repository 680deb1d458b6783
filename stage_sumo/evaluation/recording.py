"""Record what the alignment experiments need from a rollout, and turn it into style-encoder inputs.

The style encoder reads (observation at t, action window): the ego positions at t+1..t+10 in
the ego frame at t and the controls at t..t+9, exactly as the dataset defines `target_traj` and
as `training.control_window` defines the controls window (one definition for both). Recording that during the
rollout (instead of writing an episode file and reading it back) keeps a worker's evaluation
in memory; `future_trajectories` is tested against the dataset's own `target_traj`.
"""

from __future__ import annotations

import math

import numpy as np

from stage_sumo.collect.episode import future_targets



def future_trajectories(x, y, heading, future_steps: int = 10) -> np.ndarray:
    """[N, future_steps, 2] float32: positions t+1..t+future_steps in the ego frame at t, for t < N.

    Past the last pose the last position is repeated: the collector's `future_targets`, so the
    encoder sees exactly what the dataset's `target_traj` holds.
    """
    poses = np.stack([np.asarray(v, dtype=np.float64) for v in (x, y, heading)], axis=-1)
    targets, _ = future_targets(poses, len(poses), future_steps)
    return targets


def control_windows(steer, throttle, brake, window: int = 10) -> np.ndarray:
    """[N, window, 3] float32: (steer, throttle, brake) at t..t+window-1 (`training.control_window`'s definition)."""
    from training import control_window

    controls = np.stack([np.asarray(v, dtype=np.float32) for v in (steer, throttle, brake)], axis=1)
    return control_window(controls, window)


class InstrumentedDriver:
    """Wraps a driver: optional time-varying style, and a record of poses, observations and plans.

    style_schedule: style at step t = schedule[min(t, len - 1)], clipped to [-1, 1] (imitation).
    builders: {key: ObservationBuilder}; each step's observation is built (before the driver
        acts, from the same world state) with each of them.
    plan_every_steps: every this many steps keep the inner driver's planned trajectory (world
        frame) and a snapshot of the traffic (for the behaviour figure); 0 keeps none.
    """

    def __init__(self, inner, builders: dict | None = None, style_schedule=None, plan_every_steps: int = 0):
        self.inner = inner
        self.builders = builders or {}
        self.style_schedule = None if style_schedule is None else np.clip(np.asarray(style_schedule, float), -1, 1)
        self.plan_every_steps = plan_every_steps
        self.name = getattr(inner, "name", "driver")
        self.aggressiveness = getattr(inner, "aggressiveness", math.nan)

    @property
    def style(self):
        return getattr(self.inner, "style", math.nan)

    def reset(self, world, seed: int) -> None:
        self.inner.reset(world, seed)
        self.aggressiveness = getattr(self.inner, "aggressiveness", math.nan)
        self.poses: list[tuple[float, float, float]] = []
        self.observations: dict = {key: [] for key in self.builders}
        self.plans: list[dict] = []
        self.snapshots: list[dict] = []

    def act(self, world):
        state = world.state
        step = len(self.poses)
        if self.style_schedule is not None and len(self.style_schedule):
            self.inner.style = float(self.style_schedule[min(step, len(self.style_schedule) - 1)])
        self.poses.append((world.ego.x, world.ego.y, world.ego.heading))
        for key, builder in self.builders.items():
            self.observations[key].append(builder.build(world))
        action = self.inner.act(world)
        if self.plan_every_steps and step % self.plan_every_steps == 0:
            self._keep_plan(world, state, step)
        return action

    def _keep_plan(self, world, state, step: int) -> None:
        ego = world.ego
        plan = getattr(self.inner, "last_trajectory", None)
        if plan is not None:
            c, s = math.cos(ego.heading), math.sin(ego.heading)
            local = np.asarray(plan, dtype=np.float64)
            wx = ego.x + local[:, 0] * c - local[:, 1] * s
            wy = ego.y + local[:, 0] * s + local[:, 1] * c
            self.plans.append({"step": step, "x": round_values(wx), "y": round_values(wy)})
        traffic = state.traffic
        self.snapshots.append({
            "step": step,
            "ego": round_values([ego.x, ego.y, ego.heading, world.params.length_m, world.params.width_m]),
            "traffic": [round_values(v) for v in zip(traffic.x, traffic.y, traffic.heading, traffic.length, traffic.width)],
        })

    def encoder_inputs(self, trace, key, future_steps: int = 10) -> tuple[dict, dict]:
        """(observation batch, action batch) for `Policy.encode_style` over every step of the episode."""
        n = len(self.poses)
        obs = {name: np.stack([o[name] for o in self.observations[key]]) for name in self.observations[key][0]}
        # Poses 0..n-1 were seen before each action; the pose after the last action is the trace's last.
        x = [p[0] for p in self.poses] + [trace.x[-1]]
        y = [p[1] for p in self.poses] + [trace.y[-1]]
        heading = [p[2] for p in self.poses] + [self.poses[-1][2]]
        trajectory = future_trajectories(x, y, heading, future_steps)[:n]
        controls = control_windows(trace.steer[:n], trace.throttle[:n], trace.brake[:n], future_steps)
        return obs, {"trajectory": trajectory, "controls": controls}


def round_values(values, digits: int = 3) -> list[float | None]:
    """Values for results.json: rounded (3 digits: mm, mm/s), non-finite ones as null (JSON has no NaN)."""
    return [round(float(v), digits) if math.isfinite(float(v)) else None for v in values]

