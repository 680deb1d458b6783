"""`stage-sumo demo`: a headless scripted drive through each scenario, with a summary per episode."""

from __future__ import annotations

import argparse

from stage_sumo.drivers.factory import LANE_KEEPING_DRIVER, SCRIPTED_DRIVERS, DriverSpec, check_driver_name, make_driver
from stage_sumo.errors import UserError
from stage_sumo.scenarios.resolve import SCENARIO_HELP

DEMO_DRIVERS = (*SCRIPTED_DRIVERS, LANE_KEEPING_DRIVER)
EXAMPLE = "example:\n  stage-sumo demo --scenario all --driver normal --episodes 2\n"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="headless scripted drive with a printed summary", description=__doc__,
                       epilog=EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="all", help=SCENARIO_HELP)
    p.add_argument("--driver", default="normal", help=f"one of {', '.join(DEMO_DRIVERS)} (default: normal)")
    p.add_argument("--episodes", type=int, default=1, help="episodes per scenario (default: 1)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from stage_sumo.closed_loop import run_episode
    from stage_sumo.episode_metrics import summarize
    from stage_sumo.scenarios import EpisodeWorlds, resolve_scenarios

    if args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    sources = resolve_scenarios(args.scenario)
    driver = make_driver(DriverSpec(check_driver_name(args.driver, DEMO_DRIVERS)))
    worlds = EpisodeWorlds()
    print(f"{'scenario':<16} {'seed':>5} {'outcome':<10} {'route':>6} {'steps':>6} {'mean v':>7} {'min gap':>8}")
    try:
        for source in sources:
            for k in range(args.episodes):
                seed = args.seed + k
                row = summarize(run_episode(worlds.get(source, seed), driver, seed), style=None)
                gap = "-" if row["min_gap_m"] is None else f"{row['min_gap_m']:.1f}"
                print(f"{source.label:<16} {row['seed']:>5} {row['outcome']:<10} {row['route_completion']:>6.0%} "
                      f"{row['steps']:>6} {row['mean_speed_mps']:>6.1f}  {gap:>7}")
    finally:
        worlds.close()
    return 0
