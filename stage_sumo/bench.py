"""`stage-sumo bench`: env steps/s with full observations vs the same network stepped bare in libsumo."""

from __future__ import annotations

import argparse
import time

from stage_sumo.errors import UserError
from stage_sumo.scenarios.resolve import SCENARIO_HELP

EXAMPLE = "example:\n  stage-sumo bench --steps 2000 --scenario all\n"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmark env steps/s (full observations) against bare libsumo",
                       description=__doc__, epilog=EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="all", help=SCENARIO_HELP)
    p.add_argument("--steps", type=int, default=2000, help="env steps per scenario (default: 2000)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def bench_scenario(source, steps: int, seed: int) -> dict:
    """`source`: a ScenarioSource (or spec); a per-episode family changes map at every reset, which is timed too."""
    from stage_sumo.drivers.lane_keeping import LaneKeepingDriver
    from stage_sumo.observations import ObservationBuilder
    from stage_sumo.scenarios import EpisodeWorlds, resolve_scenario

    source = resolve_scenario(source) if isinstance(source, str) else source
    worlds = EpisodeWorlds()
    world = worlds.get(source, seed)
    builder = ObservationBuilder()
    driver = LaneKeepingDriver()
    try:
        episode_seed = seed
        world.reset(episode_seed)
        driver.reset(world, episode_seed)
        builder.build(world)
        driver_s = 0.0
        t0 = time.perf_counter()
        for _ in range(steps):
            td = time.perf_counter()
            action = driver.act(world)
            driver_s += time.perf_counter() - td  # the driver is not part of the env's cost
            state = world.step(action)
            builder.build(world)
            if state.done:  # resets (and map changes) are part of the cost: they happen in every real run
                episode_seed += 1
                world = worlds.get(source, episode_seed)
                world.reset(episode_seed)
                driver.reset(world, episode_seed)
        env_rate = steps / (time.perf_counter() - t0 - driver_s)

        world = worlds.get(source, seed)
        world.reset(seed)
        vehicles = len(world.sumo.vehicle.getIDList())
        t0 = time.perf_counter()
        for _ in range(steps):
            world.sumo.simulationStep()
        bare_rate = steps / (time.perf_counter() - t0)
    finally:
        worlds.close()
    return {"scenario": source.label, "env_steps_per_s": env_rate, "bare_steps_per_s": bare_rate,
            "vehicles_at_start": vehicles, "ratio": env_rate / bare_rate}


def run(args: argparse.Namespace) -> int:
    from stage_sumo.scenarios import resolve_scenarios

    if args.steps < 1:
        raise UserError(f"--steps must be >= 1, got {args.steps}")
    sources = resolve_scenarios(args.scenario)
    print(f"{'scenario':<16} {'env steps/s':>12} {'bare libsumo':>13} {'ratio':>7} {'vehicles':>9}")
    for source in sources:
        r = bench_scenario(source, args.steps, args.seed)
        print(f"{source.label:<16} {r['env_steps_per_s']:>12.0f} {r['bare_steps_per_s']:>13.0f} {r['ratio']:>7.3f} {r['vehicles_at_start']:>9d}")
    return 0
