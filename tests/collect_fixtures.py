"""Helpers for the driver and collection tests: CLI runs, cached preset runs, the left-turn gap ladder."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PRESETS = ("conservative", "normal", "aggressive")
SCENARIOS = ("left_turn", "right_turn", "straight")
ORDERING_SEEDS = 6
"""Paired seeds per preset for the ordering tests (same traffic for every preset): enough for a
clear ordering of means (margins are several times the seed-to-seed spread), cheap enough to
run every scenario in ~10 s."""


def run_cli(*args: str, env: dict | None = None, timeout: float = 240) -> subprocess.CompletedProcess:
    """`stage-sumo ARGS` in a fresh interpreter (one SUMO per process), headless."""
    full_env = dict(os.environ, SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy")
    if env is not None:
        full_env = env
    return subprocess.run([sys.executable, "-m", "stage_sumo.cli", *args], capture_output=True, text=True,
                          env=full_env, timeout=timeout, cwd=REPO)


@lru_cache(maxsize=None)
def preset_runs(scenario: str) -> dict[str, list]:
    """Each preset on the same `ORDERING_SEEDS` collect seeds of a scenario (no observations: fast)."""
    from stage_sumo.collect.competence import collect_seeds, drive_episodes
    from stage_sumo.drivers.scripted import ScriptedDriver
    from stage_sumo.sim.world import World

    seeds = collect_seeds(0, scenario, ORDERING_SEEDS)
    with World(scenario) as world:
        return {name: drive_episodes(world, ScriptedDriver(name), seeds) for name in PRESETS}


def mean_metric(episodes, key: str, cap: float | None = None) -> float:
    values = [e.metrics[key] for e in episodes if e.metrics[key] is not None]
    if cap is not None:
        values = [min(v, cap) for v in values]
    return float(np.mean(values))


# -- the left-turn gap ladder -------------------------------------------------------
LADDER_HEADWAYS_S = (3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 14.0, 16.0)
"""Once the ego waits at the line, oncoming cars come with these growing time gaps: a driver takes
the first gap it accepts, so the gap taken measures its gap acceptance directly."""


def ladder_scenario():
    """left_turn with no random traffic (routes kept), a longer episode, no warm-up."""
    from stage_sumo.sim.scenario import load_scenario

    sc = load_scenario("left_turn")
    flows = tuple(dataclasses.replace(f, vehicles_per_hour=0.0) for f in sc.traffic.flows)
    traffic = dataclasses.replace(sc.traffic, flows=flows, warmup_s=0.0, density_range=(1.0, 1.0))
    return dataclasses.replace(sc, episode_length_s=90.0, traffic=traffic)


def run_gap_ladder(world, driver, seed: int) -> dict:
    """Drive one ladder episode; returns outcome, the measured accepted gap and the headway taken."""
    from stage_sumo.episode_metrics import EpisodeMetrics

    state = world.reset(seed)
    driver.reset(world, seed)
    metrics = EpisodeMetrics(step_length_s=world.config.step_length_s)
    added: list[tuple[str, float]] = []
    last_add, waiting, k = -1e9, False, 0
    crossed: set[str] = set()
    passed_at_entry = None
    while not state.done:
        waiting = waiting or (state.ego.speed < 0.05 and state.progress_m > 80.0)
        headway = LADDER_HEADWAYS_S[min(k, len(LADDER_HEADWAYS_S) - 1)] if waiting else 2.5
        if state.t - last_add >= headway - 1e-6:
            # Inserted 130 m before the junction, out of the ego's 100 m view, at full speed.
            vid = f"ladder.{len(added)}"
            world.sumo.vehicle.add(vid, "route_oncoming", typeID="idm", depart="now", departSpeed="max",
                                   departPos="60", departLane="0")
            added.append((vid, headway))
            last_add = state.t
            k += waiting
        action = driver.act(world)
        metrics.observe(world, state, action)
        state = world.step(action)
        crossed.update(v for v, x in zip(state.traffic.ids, state.traffic.x) if v.startswith("ladder") and x < 0)
        if passed_at_entry is None and state.lane_id.startswith(":"):
            passed_at_entry = len(crossed)
    n = passed_at_entry if passed_at_entry is not None else len(added)
    return {"outcome": state.outcome, "accepted_gap_s": metrics.finish()["accepted_gap_s"],
            "headway_taken_s": added[n][1] if n < len(added) else float("inf")}
