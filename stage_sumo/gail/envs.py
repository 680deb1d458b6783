"""The generator's environments: scenarios in turn, one SUMO per process, and the GAIL reward.

* `ScenarioCycleEnv`: the project's `StageSumoEnv`, cycling through scenarios episode by
  episode with seeds from a documented range (`ROLLOUT_SEED_LOW` .. 2**31 - 1, apart from
  `collect`'s and `eval`'s seeds), because libsumo holds one simulation per process: the
  previous scenario's SUMO is closed before the next one starts.
* `make_vec_env`: `num_envs` of them in subprocesses (stable-baselines3's SubprocVecEnv).
* `GailRewardVecEnv`: a VecEnvWrapper between PPO and the simulators. PPO acts in *raw*
  control space (the BC network's pre-tanh/sigmoid outputs); the wrapper squashes them into
  steer/throttle/brake (training.modeling.squash_controls: the very function the policy uses
  at inference), replaces the simulator's reward by the discriminator's, adds the absorbing
  state's return at an episode end, and keeps the (observation, controls) pairs and episode
  ends the discriminator trains on.
"""

from __future__ import annotations

import numpy as np
import gymnasium as gym
import torch
from gymnasium import spaces
from stable_baselines3.common.vec_env import SubprocVecEnv, VecEnvWrapper

from stage_sumo.collect.format import SEED_RANGE
from stage_sumo.env import StageSumoEnv
from stage_sumo.sim.world import FAILURE_OUTCOMES
from training.adversarial import ABSORBING_KINDS, Discriminator, absorbing_return, gail_reward, normalize
from training.modeling import squash_controls
from training.processing import Normalizer

ROLLOUT_SEED_LOW = SEED_RANGE
"""Rollout episode seeds are drawn from [ROLLOUT_SEED_LOW, 2**31 - 1): `collect` draws below
SEED_RANGE and `eval` starts at 100000, so a generator episode is never an evaluation episode."""
ROLLOUT_SEED_HIGH = 2**31 - 1

ABSORBING_FAILURES = tuple(o for o in FAILURE_OUTCOMES if o != "sumo_error")
"""Outcomes that end an episode in the `failed` absorbing state: the world's failures that are the
policy's doing (a `sumo_error` is not: it is bootstrapped like a time limit)."""


def absorbing_kind(outcome: str | None) -> str | None:
    """The absorbing state an outcome enters; None: not an absorbing end (running, timeout, sumo_error)."""
    if outcome == "completed":
        return "completed"
    if outcome in ABSORBING_FAILURES:
        return "failed"
    return None


class ScenarioCycleEnv(gym.Env):
    """StageSumoEnv over several scenarios: episode k of worker `rank` plays scenario
    (k * num_workers + rank) mod len(scenarios), seed drawn from rng(seed, rank, k)."""

    metadata = {"render_modes": []}

    def __init__(self, scenarios: list[str] | tuple[str, ...], seed: int = 0, rank: int = 0, num_workers: int = 1,
                 first_episode: int = 0, observation_spec: dict | None = None):
        """`observation_spec`: the demonstrations' (so the discriminator and the policy see what the data
        holds, e.g. how many neighbours the history carries); None = today's default observations."""
        if not scenarios:
            raise ValueError("ScenarioCycleEnv needs at least one scenario")
        self.scenarios = tuple(scenarios)
        self.base_seed, self.rank, self.num_workers = int(seed), int(rank), int(num_workers)
        self.episode = int(first_episode)
        self.observation_spec = observation_spec
        self._envs: dict[str, StageSumoEnv] = {}
        self._active: StageSumoEnv | None = None
        first = self._env(self.scenarios[0])
        self.observation_space = first.observation_space
        self.action_space = first.action_space

    def _env(self, scenario: str) -> StageSumoEnv:
        if scenario not in self._envs:
            config = None
            if self.observation_spec is not None:
                from stage_sumo.observations import observation_config_for

                config = observation_config_for(self.observation_spec)
            self._envs[scenario] = StageSumoEnv(scenario, observation_config=config)
        return self._envs[scenario]

    def episode_plan(self, episode: int) -> tuple[str, int]:
        """(scenario, seed) of this worker's episode number `episode`."""
        scenario = self.scenarios[(episode * self.num_workers + self.rank) % len(self.scenarios)]
        rng = np.random.default_rng([self.base_seed, self.rank, episode])
        return scenario, int(rng.integers(ROLLOUT_SEED_LOW, ROLLOUT_SEED_HIGH))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:  # a new schedule: the same seed gives the same episodes
            self.base_seed, self.episode = int(seed), 0
        scenario, episode_seed = self.episode_plan(self.episode)
        self.episode += 1
        env = self._env(scenario)
        if self._active is not None and self._active is not env:
            self._active.close()  # libsumo: one simulation per process
        self._active = env
        observation, info = env.reset(seed=episode_seed)
        info.update(scenario=scenario, seed=episode_seed, max_steps=env.world.max_steps)
        return observation, info

    def step(self, action):
        observation, reward, terminated, truncated, info = self._active.step(action)
        info.update(scenario=self._active.world.scenario.name, max_steps=self._active.world.max_steps)
        return observation, reward, terminated, truncated, info

    def close(self):
        for env in self._envs.values():
            env.close()


class _EnvFactory:
    """Picklable constructor of one worker's env (SubprocVecEnv starts each in its own process)."""

    def __init__(self, scenarios, seed, rank, num_workers, first_episode, observation_spec=None):
        self.args = (tuple(scenarios), seed, rank, num_workers, first_episode, observation_spec)

    def __call__(self) -> gym.Env:
        import torch as _torch

        _torch.set_num_threads(1)
        scenarios, seed, rank, num_workers, first_episode, observation_spec = self.args
        return ScenarioCycleEnv(scenarios, seed, rank, num_workers, first_episode, observation_spec)


def make_vec_env(scenarios, num_envs: int, seed: int, first_episodes: list[int] | None = None,
                 observation_spec: dict | None = None) -> SubprocVecEnv:
    """`num_envs` ScenarioCycleEnv processes; `first_episodes` resumes each worker's episode schedule."""
    first = list(first_episodes or [0] * num_envs)
    first += [0] * (num_envs - len(first))
    return SubprocVecEnv([_EnvFactory(scenarios, seed, rank, num_envs, first[rank], observation_spec)
                          for rank in range(num_envs)],
                         start_method="spawn")


class GailRewardVecEnv(VecEnvWrapper):
    """Raw controls in, discriminator reward out; records what the discriminator trains on."""

    def __init__(self, venv, discriminator: Discriminator, normalizer: Normalizer, gamma: float,
                 raw_action_limit: float, reward_clip: float):
        limit = np.full(3, raw_action_limit, dtype=np.float32)
        super().__init__(venv, action_space=spaces.Box(-limit, limit, dtype=np.float32))
        self.discriminator, self.normalizer = discriminator, normalizer
        self.gamma, self.reward_clip = gamma, reward_clip
        self._last_obs: dict[str, np.ndarray] | None = None
        self._controls: np.ndarray | None = None
        self._episode_steps = np.zeros(self.num_envs, dtype=np.int64)
        self._episode_reward = np.zeros(self.num_envs)
        self._episode_env_return = np.zeros(self.num_envs)
        self.clear()

    def clear(self) -> None:
        """Start a new rollout's records."""
        self.transitions: dict[str, list[np.ndarray]] = {name: [] for name in self.discriminator.vector_features}
        self.transition_controls: list[np.ndarray] = []
        self.absorbing_counts = np.zeros(len(ABSORBING_KINDS), dtype=np.int64)
        self.finished: list[dict] = []

    def reset(self):
        self._last_obs = self.venv.reset()
        self._episode_steps[:] = 0
        self._episode_reward[:] = 0.0
        self._episode_env_return[:] = 0.0
        return self._last_obs

    def step_async(self, actions: np.ndarray) -> None:
        raw = torch.as_tensor(np.asarray(actions, dtype=np.float32))
        self._controls = squash_controls(raw).numpy()
        self.venv.step_async(self._controls)

    @torch.no_grad()
    def _logits(self, observation: dict[str, np.ndarray], controls: np.ndarray) -> np.ndarray:
        tensors = {name: torch.as_tensor(observation[name]) for name in self.discriminator.vector_features}
        normalised = normalize(self.normalizer, tensors)
        return self.discriminator(normalised, torch.as_tensor(controls)).numpy()

    def step_wait(self):
        observation, env_reward, dones, infos = self.venv.step_wait()
        logits = self._logits(self._last_obs, self._controls)
        rewards = gail_reward(torch.as_tensor(logits), self.reward_clip).numpy().astype(np.float32)
        for name in self.discriminator.vector_features:
            self.transitions[name].append(np.asarray(self._last_obs[name]).copy())
        self.transition_controls.append(self._controls.copy())
        self._episode_steps += 1
        self._episode_env_return += env_reward
        with torch.no_grad():
            absorbing_rewards = gail_reward(self.discriminator.absorbing_logits, self.reward_clip).numpy()
        ended = [index for index, done in enumerate(dones) if done]
        for index in ended:
            info = infos[index]
            kind = absorbing_kind(info.get("outcome"))
            if kind is None and info.get("outcome") == "sumo_error":
                info["TimeLimit.truncated"] = True  # not the policy's doing: bootstrap like a time limit
            if kind is not None:
                k = ABSORBING_KINDS.index(kind)
                self.absorbing_counts[k] += 1
                steps_left = int(info.get("max_steps", 0)) - int(info.get("step", self._episode_steps[index]))
                rewards[index] += np.float32(absorbing_return(float(absorbing_rewards[k]), steps_left, self.gamma))
        self._episode_reward += rewards
        for index in ended:
            info = infos[index]
            self.finished.append({
                "scenario": info.get("scenario"), "outcome": info.get("outcome"),
                "route_completion": float(info.get("progress_fraction", 0.0)),
                "steps": int(self._episode_steps[index]), "env_return": float(self._episode_env_return[index]),
                "gail_return": float(self._episode_reward[index]),
            })
            self._episode_steps[index] = 0
            self._episode_env_return[index] = 0.0
            self._episode_reward[index] = 0.0
        self._last_obs = observation
        return observation, rewards, dones, infos

    def rollout_transitions(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """The rollout's (vector observations [N, ...], controls [N, 3]) in step order."""
        observation = {name: np.concatenate(parts) for name, parts in self.transitions.items()}
        return observation, np.concatenate(self.transition_controls)
