"""Gymnasium environment over the co-simulation world (`gym.make("stage_sumo/LeftTurn-v0")`).

A thin wrapper in the spirit of sumo-rl: the world does the simulation, the
observation builder the observations; the reward is a simple, documented
default (route progress, minus a penalty when the episode fails) that users can
replace by wrapping the env.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from stage_sumo.observations import ObservationBuilder, ObservationConfig
from stage_sumo.sim.ego import Action
from stage_sumo.sim.world import World, WorldConfig, WorldState

FAILURE_PENALTY = 10.0
"""Reward subtracted when an episode ends in collision, off_road, off_route or sumo_error."""


def _box(spec: dict) -> spaces.Box:
    if spec["dtype"] == "uint8":
        return spaces.Box(0, 255, shape=tuple(spec["shape"]), dtype=np.uint8)
    return spaces.Box(-np.inf, np.inf, shape=tuple(spec["shape"]), dtype=np.float32)


class StageSumoEnv(gym.Env):
    """One scenario (any `--scenario` item: a name, a folder, `left_turn:random` for a new map per reset seed);
    action = [steer in -1..1, throttle 0..1, brake 0..1]; libsumo, or TraCI + sumo-gui."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario: str = "left_turn", gui: bool = False, render_mode: str | None = None,
                 observation_config: ObservationConfig | None = None, world_config: WorldConfig | None = None):
        from stage_sumo.scenarios import EpisodeWorlds, resolve_scenario

        self._source = resolve_scenario(scenario)
        self._worlds = EpisodeWorlds(config=world_config, gui=gui)
        self.world: World = self._worlds.get(self._source, 0)
        self.builder = ObservationBuilder(observation_config)
        self.render_mode = render_mode
        self.observation_space = spaces.Dict({name: _box(spec) for name, spec in self.builder.spec.items()})
        self.action_space = spaces.Box(np.array([-1.0, 0.0, 0.0], dtype=np.float32),
                                       np.array([1.0, 1.0, 1.0], dtype=np.float32), dtype=np.float32)
        self._last_obs: dict[str, np.ndarray] | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        self.world = self._worlds.get(self._source, episode_seed)  # the same world unless the map changes
        state = self.world.reset(episode_seed)
        self._last_obs = self.builder.build(self.world)
        return self._last_obs, self._info(state)

    def step(self, action):
        before = self.world.state.progress_m
        state = self.world.step(Action.from_array(action))
        self._last_obs = self.builder.build(self.world)
        reward = state.progress_m - before
        failed = state.outcome in ("collision", "off_road", "off_route", "sumo_error")
        if failed:
            reward -= FAILURE_PENALTY
        terminated = state.outcome is not None and state.outcome != "timeout"
        truncated = state.outcome == "timeout"
        return self._last_obs, float(reward), terminated, truncated, self._info(state)

    @staticmethod
    def _info(s: WorldState) -> dict:
        return {
            "outcome": s.outcome, "step": s.step, "speed": s.ego.speed, "lane_id": s.lane_id,
            "lane_offset": s.lane_offset, "heading_error": s.heading_error, "gap": s.gap,
            "progress": s.progress_m, "progress_fraction": s.progress_fraction, "collided_with": s.collided_with,
        }

    def render(self):
        """RGB top-down view [256, 256, 3]: road grey, route green, markings white, traffic blue, ego yellow."""
        if self._last_obs is None:
            return None
        return bev_to_rgb(self._last_obs["bev"], scale=4)

    def close(self):
        self._worlds.close()


def bev_to_rgb(bev: np.ndarray, scale: int = 4) -> np.ndarray:
    """Colour picture of a BEV observation (also used by the pygame windows)."""
    drivable, markings, route, vehicles = (bev[i] > 0 for i in range(4))
    n = bev.shape[-1]
    rgb = np.zeros((n, n, 3), dtype=np.uint8)
    rgb[drivable] = (70, 70, 70)
    rgb[route] = (40, 110, 50)
    rgb[markings] = (230, 230, 230)
    rgb[vehicles] = (60, 120, 255)
    ego_row = int(n * 0.75)
    rgb[ego_row - 4:ego_row + 5, n // 2 - 2:n // 2 + 2] = (255, 215, 0)
    return np.kron(rgb, np.ones((scale, scale, 1), dtype=np.uint8))
