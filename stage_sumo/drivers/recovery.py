"""Recovery data: drive with one action, record another as the label (DART noise, DAgger shadow expert).

Behavioural cloning trained on clean expert driving never sees the states its own small errors
lead to, so errors compound. Two ways of driving fix that, both producing ordinary episodes:

* `NoisyDriver` (DART, Laskey et al. 2017): the scripted driver chooses its action, zero-mean
  noise is added to what is *executed*, and the row records the driver's clean action as the
  label. The 1 s future targets come from the poses actually reached, i.e. from what was executed.
* `ShadowExpertDriver` (DAgger, Ross et al. 2011): a trained policy drives at a style drawn per
  episode; a scripted expert with the matching aggressiveness runs in the shadow on the same
  world and its action is the label in every state the policy reaches. When the policy drifts
  beyond `TakeoverConfig`'s bound the expert drives for a while, so episodes keep producing
  states near the road instead of ending at the first mistake.

A driver here returns the executed `Action` from `act` (so `run_episode` and the world need no
special case) and exposes the step's `LabelledAction` as `last_labelled` for the collector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stage_sumo.drivers.base import LabelledAction
from stage_sumo.sim.ego import Action

_ACTION_NOISE_STREAM = 0xDA27
_STYLE_DRAW_STREAM = 0xDA66E


@dataclass(frozen=True)
class ActionNoiseConfig:
    """Zero-mean noise on the executed controls (fractions of each control's full range).

    Defaults are off; `stage-sumo collect --noise SIGMA` sets all three sigmas, the per-channel
    options override one each. `correlation_s` > 0 makes the noise an Ornstein-Uhlenbeck process
    with that time constant (stationary std = sigma): a slow drift, like a driver's inattention,
    moves the car further from the clean path than white noise of the same size, which the
    scripted driver's own corrections would average out within a few steps.
    """

    steer_sigma: float = 0.0
    throttle_sigma: float = 0.0
    brake_sigma: float = 0.0
    correlation_s: float = 0.0
    min_speed_mps: float = 0.5
    """Below this speed the longitudinal noise is off: a car held at a stop line does not creep."""

    def __post_init__(self):
        for name in ("steer_sigma", "throttle_sigma", "brake_sigma", "correlation_s", "min_speed_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")

    @property
    def active(self) -> bool:
        return max(self.steer_sigma, self.throttle_sigma, self.brake_sigma) > 0.0

    @property
    def sigmas(self) -> np.ndarray:
        return np.array([self.steer_sigma, self.throttle_sigma, self.brake_sigma])


class NoisyDriver:
    """Wraps a scripted driver: executes its action plus noise, labels the row with its clean action.

    The noise is a pure function of the episode seed (its own random stream), so the same seed
    gives the same episode; the wrapped driver's own behaviour noise is untouched.
    """

    def __init__(self, driver, noise: ActionNoiseConfig):
        self.driver = driver
        self.noise = noise
        self.name = driver.name
        self.last_labelled: LabelledAction | None = None

    @property
    def aggressiveness(self) -> float:
        return self.driver.aggressiveness

    def reset(self, world, seed: int) -> None:
        self.driver.reset(world, seed)
        self._rng = np.random.default_rng([int(seed), _ACTION_NOISE_STREAM])
        self._state = np.zeros(3)
        self.last_labelled = None

    def _next_noise(self, dt: float) -> np.ndarray:
        white = self._rng.normal(size=3)
        if self.noise.correlation_s <= 0.0:
            self._state = white * self.noise.sigmas
        else:  # exact OU discretisation: stationary std = sigma
            decay = math.exp(-dt / self.noise.correlation_s)
            self._state = decay * self._state + math.sqrt(1.0 - decay * decay) * self.noise.sigmas * white
        return self._state

    def act(self, world) -> Action:
        label = self.driver.act(world)
        noise = self._next_noise(world.config.step_length_s)
        if world.ego.speed < self.noise.min_speed_mps:
            noise = np.array([noise[0], 0.0, 0.0])
        executed = as_recorded(Action(float(np.clip(label.steer + noise[0], -1.0, 1.0)),
                                      float(np.clip(label.throttle + noise[1], 0.0, 1.0)),
                                      float(np.clip(label.brake + noise[2], 0.0, 1.0))))
        self.last_labelled = LabelledAction(executed=executed, label=label, executed_action="perturbed")
        return executed

    def episode_info(self) -> dict:
        """Manifest entry fields: the noise this episode was driven with."""
        n = self.noise
        return {"action_noise": {"steer_sigma": n.steer_sigma, "throttle_sigma": n.throttle_sigma,
                                 "brake_sigma": n.brake_sigma, "correlation_s": n.correlation_s}}


def as_recorded(action: Action) -> Action:
    """The action rounded to the dataset's float32, so the executed columns are exactly what moved the car."""
    return Action(*(float(np.float32(v)) for v in (action.steer, action.throttle, action.brake)))


# -- DAgger -----------------------------------------------------------------------------
def expert_aggressiveness(style: float, calibration_percentiles: tuple[float, float] = (5.0, 95.0)) -> float:
    """The scripted aggressiveness that corresponds to a commanded style in [-1, 1].

    The policy's style scale is calibrated so that the style value at the `calibration_percentiles`
    (5th / 95th) of the training drivers maps to -1 / +1 (training.inference). The training drivers
    are `mixed`, aggressiveness uniform in [0, 1], and the rule score rises with aggressiveness,
    so style s sits at percentile p(s) = low + (s + 1) / 2 (high - low) of those drivers, whose
    aggressiveness is p(s) / 100: a = 0.05 + 0.45 (s + 1) with the default percentiles. The
    mapping is monotone, so a more aggressive command is labelled by a more aggressive expert and
    the rule scorer's preference pairs keep their order.
    """
    low, high = (float(p) / 100.0 for p in calibration_percentiles)
    s = float(np.clip(style, -1.0, 1.0))
    return float(np.clip(low + (s + 1.0) / 2.0 * (high - low), 0.0, 1.0))


def style_for_aggressiveness(aggressiveness: float, calibration_percentiles: tuple[float, float] = (5.0, 95.0)) -> float:
    """The inverse of `expert_aggressiveness` (clipped to [-1, 1])."""
    low, high = (float(p) / 100.0 for p in calibration_percentiles)
    return float(np.clip(2.0 * (float(aggressiveness) - low) / (high - low) - 1.0, -1.0, 1.0))


@dataclass(frozen=True)
class TakeoverConfig:
    """When the shadow expert takes the wheel from the policy, and for how long.

    The bound is where a policy's state stops being a useful lesson and becomes a lost
    episode: more than `max_lane_offset_m` from its lane's centre (a 3.2 m lane leaves ~0.7 m
    on each side of a 1.8 m car at 0.75 m), a heading error above `max_heading_error_rad`
    (~17 degrees: it is leaving the lane), off any lane, or a conflict about to happen. The last
    reads the world's safety measures (`WorldState.safety`, docs/safety.md), at about half the
    margin that ends an episode as `conflict` (TTC 1.0 s, forced braking 6 m/s²): a TTC below
    `min_ttc_s`, or a vehicle with the ego in its path braking harder than `max_decel_caused_mps2`;
    or the expert brakes hard (`expert_brake_alarm`) while the policy does not
    (`policy_brake_calm`), i.e. the expert refuses a gap the policy is taking.
    """

    max_lane_offset_m: float = 0.75
    max_heading_error_rad: float = 0.3
    min_ttc_s: float = 2.0
    max_decel_caused_mps2: float = 3.0
    expert_brake_alarm: float = 0.5
    policy_brake_calm: float = 0.2
    takeover_s: float = 2.0
    """The expert drives this long once it has taken over (then the policy again)."""

    def drifted(self, state, policy_action: Action, expert_action: Action) -> str | None:
        """Why the policy must hand over now, or None."""
        if not state.lane_id:
            return "off_lane"
        if abs(state.lane_offset) > self.max_lane_offset_m:
            return "lane_offset"
        if abs(state.heading_error) > self.max_heading_error_rad:
            return "heading_error"
        safety = getattr(state, "safety", None)
        if safety is not None and (safety.min_ttc_s < self.min_ttc_s
                                   or safety.max_decel_caused > self.max_decel_caused_mps2):
            return "conflict_ahead"
        if expert_action.brake >= self.expert_brake_alarm and policy_action.brake < self.policy_brake_calm:
            return "conflict"
        return None


def episode_style(seed: int) -> float:
    """The style the policy drives an episode at: uniform over [-1, 1], a pure function of the seed."""
    return float(np.random.default_rng([int(seed), _STYLE_DRAW_STREAM]).uniform(-1.0, 1.0))


class ShadowExpertDriver:
    """The policy drives; a scripted expert in the shadow labels every state; the expert takes over on drift.

    `expert` is a ScriptedDriver built without a fixed aggressiveness (name 'mixed'); each episode
    it gets `expert_aggressiveness(style)`. With `fixed_aggressiveness` the expert keeps that
    value and the policy is commanded the matching style instead.
    """

    name = "policy"

    def __init__(self, policy_driver, expert_factory, takeover: TakeoverConfig | None = None,
                 calibration_percentiles: tuple[float, float] = (5.0, 95.0),
                 fixed_aggressiveness: float | None = None):
        self.policy_driver = policy_driver
        self.expert_factory = expert_factory
        self.takeover = takeover or TakeoverConfig()
        self.calibration_percentiles = tuple(calibration_percentiles)
        self.fixed_aggressiveness = fixed_aggressiveness
        self.expert = None
        self.style = 0.0
        self.aggressiveness = math.nan
        self.last_labelled: LabelledAction | None = None
        self.takeovers: list[tuple[int, str]] = []

    def reset(self, world, seed: int) -> None:
        if self.fixed_aggressiveness is None:
            self.style = episode_style(seed)
            self.aggressiveness = expert_aggressiveness(self.style, self.calibration_percentiles)
        else:
            self.aggressiveness = float(self.fixed_aggressiveness)
            self.style = style_for_aggressiveness(self.aggressiveness, self.calibration_percentiles)
        self.expert = self.expert_factory(self.aggressiveness)
        self.expert.reset(world, seed)
        self.aggressiveness = float(self.expert.aggressiveness)
        self.policy_driver.style = self.style
        self.policy_driver.reset(world, seed)
        self._expert_steps_left = 0
        self.takeovers = []
        self.last_labelled = None

    def act(self, world) -> Action:
        # The expert acts every step (its internal state: path position, junction decisions,
        # waiting time, follows the world the policy creates).
        label = self.expert.act(world)
        policy_action = self.policy_driver.act(world)
        if self._expert_steps_left == 0:
            reason = self.takeover.drifted(world.state, policy_action, label)
            if reason is not None:
                self._expert_steps_left = max(1, round(self.takeover.takeover_s / world.config.step_length_s))
                self.takeovers.append((int(world.state.step), reason))
        if self._expert_steps_left > 0:
            self._expert_steps_left -= 1
            executed = as_recorded(label)
            self.last_labelled = LabelledAction(executed=executed, label=label, executed_action="label")
            return executed
        executed = as_recorded(policy_action)
        self.last_labelled = LabelledAction(executed=executed, label=label, executed_action="policy")
        return executed

    def episode_info(self) -> dict:
        """Manifest entry fields: the commanded style and every takeover (step, reason)."""
        return {"policy_style": round(self.style, 6),
                "takeovers": [{"step": step, "reason": reason} for step, reason in self.takeovers]}
