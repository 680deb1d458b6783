"""Drive scripted episodes without recording observations: the fast path for behaviour checks.

Used by the benchmark's competence table and by the tests that check that
behaviour is ordered by aggressiveness; the metrics are the same
`EpisodeMetrics` the collector writes into the manifest.
"""

from __future__ import annotations

from dataclasses import dataclass

from stage_sumo.collect.format import episode_seed
from stage_sumo.episode_metrics import EpisodeMetrics
from stage_sumo.drivers.scripted import ScriptedDriver
from stage_sumo.sim.world import World


@dataclass
class DrivenEpisode:
    scenario: str
    driver: str
    seed: int
    aggressiveness: float
    outcome: str
    steps: int
    metrics: dict
    wide_turn: bool


def collect_seeds(base_seed: int, scenario: str, episodes: int) -> list[int]:
    """The seeds `stage-sumo collect --seed base_seed` gives the first `episodes` episodes of a scenario."""
    seeds: list[int] = []
    for index in range(episodes):
        seed = episode_seed(base_seed, scenario, index, set(seeds))
        seeds.append(seed)
    return seeds


def drive_episodes(world: World, driver: ScriptedDriver, seeds: list[int]) -> list[DrivenEpisode]:
    """Run one episode per seed with `driver` in `world` and measure it."""
    out = []
    for seed in seeds:
        state = world.reset(seed)
        driver.reset(world, seed)
        metrics = EpisodeMetrics(step_length_s=world.config.step_length_s)
        steps = 0
        while not state.done:
            action = driver.act(world)
            metrics.observe(world, state, action)
            state = world.step(action)
            steps += 1
        out.append(DrivenEpisode(scenario=world.scenario.name, driver=driver.name, seed=seed,
                                 aggressiveness=driver.aggressiveness, outcome=state.outcome, steps=steps,
                                 metrics=metrics.finish(), wide_turn=bool(driver.style.wide_turn)))
    return out
