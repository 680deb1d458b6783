"""Benchmark of generated maps: generation + netconvert per map (cold and cached), and collect steps/s on
`<family>:random` against the fixed `<family>` (issue 12's performance note).

    python scripts/bench_generated_maps.py --maps 10 --episodes 8 [--family left_turn]

Cold: a fresh cache directory (every map generated, written and built by netconvert); cached: the same
maps again (generation in memory, digest, cache hit). Collect: the `normal` driver, same episode count and
base seed on both, one worker; steps/s = recorded steps / wall time, map changes included.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--maps", type=int, default=10)
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--family", default="left_turn")
    p.add_argument("--families", default="left_turn,right_turn,straight", help="for the per-map build timing")
    args = p.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="bench-maps-"))
    os.environ["STAGE_SUMO_CACHE"] = str(root / "cache")

    from stage_sumo.collect.runner import CollectConfig, collect
    from stage_sumo.scenarios import resolve_scenario
    from stage_sumo.scenarios.generate import cached_map

    out = {"build": {}, "collect": {}}
    for family in args.families.split(","):
        timings = {}
        for phase in ("cold", "cached"):
            times = []
            for seed in range(args.maps):
                t0 = time.perf_counter()
                cached_map(family, 10_000 + seed)
                times.append(time.perf_counter() - t0)
            timings[phase] = {"median_s": statistics.median(times), "max_s": max(times)}
        out["build"][family] = timings
        print(f"{family:<11} per map: cold {timings['cold']['median_s'] * 1000:.0f} ms median "
              f"(max {timings['cold']['max_s'] * 1000:.0f}), cached {timings['cached']['median_s'] * 1000:.1f} ms",
              flush=True)
    for spec in (args.family, f"{args.family}:random"):
        source = resolve_scenario(spec)
        config = CollectConfig(driver="normal", scenarios=(source.label,), scenario_sources=(source.spec,),
                               episodes=args.episodes, seed=0, out=root / source.label, progress=False)
        t0 = time.perf_counter()
        result = collect(config, stream=open(os.devnull, "w"))
        wall = time.perf_counter() - t0
        steps = sum(e["steps"] for e in result.entries)
        out["collect"][spec] = {"episodes": len(result.entries), "steps": steps, "wall_s": wall,
                                "steps_per_s": steps / wall}
        print(f"collect {spec:<20} {len(result.entries)} episodes, {steps} steps in {wall:.1f} s: "
              f"{steps / wall:.0f} steps/s", flush=True)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
