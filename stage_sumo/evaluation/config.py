"""What an evaluation run measures and how its verdicts are decided (plain, documented dataclasses)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from stage_sumo.checkpoints import FIRST_EVAL_SEED
from stage_sumo.drivers.style import PRESET_AGGRESSIVENESS

DEFAULT_STYLES = (-1.0, -0.5, 0.0, 0.5, 1.0)
"""The paper's figure uses increasing style values left to right; five cover the scale evenly."""

DEFAULT_AGGRESSIVENESS = (0.0, 0.15, 0.5, 0.85, 1.0)
"""Scripted drivers for (B)(iii) and the expert rows of (C): the presets plus both ends of the scale."""


@dataclass(frozen=True)
class CapabilityCriteria:
    """The thresholds that turn measurements into the table's ✓ / ✗ (documented in the report).

    Controllability: in every scenario, Spearman ρ between the style set and the rule
    aggressiveness score of the resulting episode (over styles x seeds) is at least `min_rho`
    with p below `max_p`.
    Continuity: in every scenario the per-style behaviour (mean rule score) has at least
    `min_level_fraction` x (number of styles) distinct increasing levels and never decreases
    (see `metrics.style_levels`, with `level_floor` and `level_se_multiple`).
    A method that has no style input at all gets ✗ for both, without measurement.
    """

    min_rho: float = 0.5
    max_p: float = 0.05
    min_level_fraction: float = 0.8
    """0.8 of 5 styles = 4 distinct levels: a 3-class style (-1 = -0.5, 0.5 = 1) cannot pass."""
    level_floor: float = 0.01
    """Rule-score units (a score is ~0.5-3); a smaller mean change between styles is "flat"."""
    level_se_multiple: float = 2.0
    """A change must also exceed this many standard errors of the paired (same seed) difference."""

    def min_levels(self, n_styles: int) -> int:
        return max(2, math.ceil(self.min_level_fraction * n_styles - 1e-9))


@dataclass(frozen=True)
class EvalConfig:
    """One evaluation run. Every field has the default `stage-sumo eval` uses.

    scenarios: scenario names or folders (every scenario of `networks/` by default).
    seeds: episodes per scenario; seeds first_seed, first_seed + 1, ... (checked unseen against every
        checkpoint's episode ids by `methods.check_unseen` before anything runs).
    styles: the style values of the sweep (A, B-i, C); sorted.
    discrete_styles: the styles at which cvae-discrete's completion rate is reported (its classes).
    aggressiveness: scripted driver aggressiveness values (B-iii; C's expert rows use the presets).
    imitation_episodes: held-out `mixed` scripted episodes per scenario for the imitation test (B-ii).
    execute: how the policy's output is applied ("controls" as the paper, "trajectory", or "cautious":
        the controls, braking as the trajectory does where it brakes harder; drivers/policy.py).
    shield: every policy drives inside the shield (`drivers.shield`: give-way, following, lane change): what a
        deployed stack would run; off, the policies alone (the paper's measure).
    max_steps: cap on episode length in steps (None: the scenario's own time limit). For quick runs.
    plan_every_steps: the figure draws the planned 1 s trajectory every this many steps.
    workers: processes (one SUMO each); results do not depend on it.
    torch_threads: torch threads per process for the policies (set once per process; 1 = the
        fastest at batch 1, and results then match bit for bit whatever the worker count).
    ray_address: run the episodes on this Ray cluster instead ("auto", "local", HOST:PORT); see
        `stage_sumo.parallel.Backend`. Results do not depend on it either.
    criteria: thresholds of the ✓ / ✗ decisions.
    """

    scenarios: tuple[str, ...] = ()
    seeds: int = 20
    first_seed: int = FIRST_EVAL_SEED
    styles: tuple[float, ...] = DEFAULT_STYLES
    discrete_styles: tuple[float, ...] = (-1.0, 0.0, 1.0)
    aggressiveness: tuple[float, ...] = DEFAULT_AGGRESSIVENESS
    imitation_episodes: int = 3
    execute: str = "controls"
    shield: bool = False
    max_steps: int | None = None
    plan_every_steps: int = 20
    workers: int = 1
    torch_threads: int = 1
    ray_address: str | None = None
    criteria: CapabilityCriteria = field(default_factory=CapabilityCriteria)

    def __post_init__(self):
        if self.seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {self.seeds}")
        if self.first_seed < 0:
            raise ValueError(f"--first-seed must be >= 0, got {self.first_seed}")
        if len(self.styles) < 2:
            raise ValueError("--styles needs at least two style values")
        if any(not (math.isfinite(s) and -1.0 <= s <= 1.0) for s in self.styles):
            raise ValueError(f"--styles must be in [-1, 1], got {list(self.styles)}")
        if len(set(self.styles)) != len(self.styles):
            raise ValueError(f"--styles repeats a value: {list(self.styles)}")
        if any(not (math.isfinite(a) and 0.0 <= a <= 1.0) for a in self.aggressiveness):
            raise ValueError(f"--aggressiveness must be in [0, 1], got {list(self.aggressiveness)}")
        if self.imitation_episodes < 0:
            raise ValueError(f"--imitation-episodes must be >= 0, got {self.imitation_episodes}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"--max-steps must be >= 1, got {self.max_steps}")
        if self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")
        if self.torch_threads < 1:
            raise ValueError(f"--torch-threads must be >= 1, got {self.torch_threads}")
        if self.plan_every_steps < 1:
            raise ValueError(f"plan_every_steps must be >= 1, got {self.plan_every_steps}")
        object.__setattr__(self, "styles", tuple(sorted(float(s) for s in self.styles)))
        # The expert rows need the presets, whatever else was asked for.
        levels = set(float(a) for a in self.aggressiveness) | set(PRESET_AGGRESSIVENESS.values())
        object.__setattr__(self, "aggressiveness", tuple(sorted(levels)))

    @property
    def backend(self):
        from stage_sumo.parallel import Backend

        return Backend(workers=self.workers, ray_address=self.ray_address)

    @property
    def seed_list(self) -> list[int]:
        return [self.first_seed + k for k in range(self.seeds)]

    @property
    def imitation_seeds(self) -> list[int]:
        """The imitation sources' seeds: evaluation seeds too (first_seed on), whatever `seeds` is."""
        return [self.first_seed + k for k in range(self.imitation_episodes)]
