"""The driver interface shared by scripted, human and policy drivers."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from stage_sumo.sim.ego import Action
from stage_sumo.sim.world import World


class Driver(Protocol):
    """Chooses the ego's action each step. `reset` is called after `world.reset(seed)`."""

    name: str
    aggressiveness: float
    """In [0, 1] for scripted drivers; NaN for people and policies."""

    def reset(self, world: World, seed: int) -> None: ...

    def act(self, world: World) -> Action: ...


EXECUTED_ACTIONS = ("label", "perturbed", "policy")
"""What moved the ego at a dataset row (column `executed_action`): the label itself (scripted and
human drivers, expert takeovers), the label plus noise (DART), or a policy's action with the
shadow expert's action as the label (DAgger)."""


@dataclass(frozen=True)
class LabelledAction:
    """One step of a driver that executes one action and labels the state with another."""

    executed: Action
    label: Action
    executed_action: str

    def __post_init__(self):
        if self.executed_action not in EXECUTED_ACTIONS:
            raise ValueError(f"executed_action must be one of {EXECUTED_ACTIONS}, got {self.executed_action!r}")
