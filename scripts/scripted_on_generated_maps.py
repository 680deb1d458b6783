"""Scripted drivers on generated maps: completion, conflicts and outcomes per family and preset (issue 12).

A conflict (docs/safety.md) ends the episode with outcome `conflict`, as in collect.

    python scripts/scripted_on_generated_maps.py --maps 50 --first-seed 5000 --out results.json [--families left_turn]

Map seed = episode seed (`<family>:random`), so every episode drives a different map and every
preset meets the same map and traffic. Prints one row per family and preset and writes every
episode to --out (JSON).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--maps", type=int, default=50)
    p.add_argument("--first-seed", type=int, default=5000)
    p.add_argument("--families", default="left_turn,right_turn,straight")
    p.add_argument("--drivers", default="conservative,normal,aggressive")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    from stage_sumo.closed_loop import run_episode
    from stage_sumo.drivers.factory import DriverSpec, make_driver
    from stage_sumo.episode_metrics import summarize
    from stage_sumo.scenarios import EpisodeWorlds, resolve_scenario

    rows, started = [], time.perf_counter()
    worlds = EpisodeWorlds()
    progress = open(args.out + ".partial.jsonl", "w")  # every episode as it ends: a long run can be read early
    for family in args.families.split(","):
        source = resolve_scenario(f"{family}:random")
        for seed in range(args.first_seed, args.first_seed + args.maps):
            for name in args.drivers.split(","):
                world = worlds.get(source, seed)
                driver = make_driver(DriverSpec(name))
                trace = run_episode(world, driver, seed)
                row = summarize(trace, style=None)
                row.update(family=family, driver=name, map=world.scenario.name)
                rows.append(row)
                progress.write(json.dumps(row) + "\n")
                progress.flush()
                if row["outcome"] != "completed":
                    print(f"  {family} {name} seed {seed}: {row['outcome']} at {row['route_completion']:.0%}",
                          file=sys.stderr, flush=True)
    worlds.close()
    print(f"{'family':<11} {'driver':<13} {'maps':>5} {'completed':>10} {'conflicts':>10} {'route':>7}  outcomes")
    for family in args.families.split(","):
        for name in args.drivers.split(","):
            cell = [r for r in rows if r["family"] == family and r["driver"] == name]
            done = sum(r["outcome"] == "completed" for r in cell) / len(cell)
            route = sum(r["route_completion"] for r in cell) / len(cell)
            conflicts = sum(r["outcome"] == "conflict" for r in cell) / len(cell)
            outcomes = dict(Counter(r["outcome"] for r in cell))
            print(f"{family:<11} {name:<13} {len(cell):>5} {done:>10.1%} {conflicts:>10.1%} {route:>7.1%}  {outcomes}")
    with open(args.out, "w") as handle:
        json.dump({"wall_s": round(time.perf_counter() - started, 1), "episodes": rows}, handle, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
