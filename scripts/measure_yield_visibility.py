"""Measure whether the policy can see what it must yield to: at a junction approach, is each
priority vehicle that would reach a conflict zone within `--horizon-s` visible in the BEV, the
lidar and the vehicle history of the observation?

    python scripts/measure_yield_visibility.py --scenario left_turn --episodes 10 --seed 900
    python scripts/measure_yield_visibility.py --lidar-range-m 100 --history-vehicles 8   # a candidate config

The scripted `normal` driver drives; every step before the ego enters the junction, the
junction model (the scripted driver's own, `sim.junction`) names the foes arriving within
the horizon; for each such (step, vehicle) event the script checks:
  BEV      the vehicle's box overlaps the raster (it paints pixels of channel 'vehicles');
  lidar    some beam's reading is this vehicle (the first thing the beam hits);
  history  it is one of the `history_vehicles` nearest vehicles.
It prints the share of events each channel sees, and per channel the median time-to-arrival and
distance of the events it misses (what a longer range would have to cover). Observation settings
are ObservationConfig fields, so a candidate configuration is measured before anything is changed.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict

import numpy as np

from stage_sumo.collect.format import episode_seed
from stage_sumo.drivers.factory import DriverSpec, make_driver
from stage_sumo.observations import ObservationBuilder, ObservationConfig
from stage_sumo.sim.geometry import to_ego_frame
from stage_sumo.sim.world import World


def vehicle_in_bev(config: ObservationConfig, rel_xy: np.ndarray, half_diag_m: float) -> bool:
    """The vehicle's bounding circle overlaps the raster window (ego frame, metres)."""
    n, res = config.bev_size_px, config.bev_resolution_m
    ahead = n * config.bev_ego_row_fraction * res
    behind = n * res - ahead
    half_width = n * res / 2
    return (-behind - half_diag_m <= rel_xy[0] <= ahead + half_diag_m) and abs(rel_xy[1]) <= half_width + half_diag_m


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="left_turn")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=900, help="base seed (episode seeds as collect derives them)")
    parser.add_argument("--horizon-s", type=float, default=4.0)
    parser.add_argument("--bev-size-px", type=int, default=ObservationConfig.bev_size_px)
    parser.add_argument("--bev-resolution-m", type=float, default=ObservationConfig.bev_resolution_m)
    parser.add_argument("--lidar-range-m", type=float, default=ObservationConfig.lidar_range_m)
    parser.add_argument("--history-vehicles", type=int, default=ObservationConfig.history_vehicles)
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args(argv)
    config = ObservationConfig(bev_size_px=args.bev_size_px, bev_resolution_m=args.bev_resolution_m,
                               lidar_range_m=args.lidar_range_m, history_vehicles=args.history_vehicles)
    builder = ObservationBuilder(config)
    world = World(args.scenario)
    seen = defaultdict(int)
    missed: dict[str, list[tuple[float, float]]] = defaultdict(list)
    first_seen: dict[str, list[float]] = defaultdict(list)
    events = 0
    taken: set[int] = set()
    for index in range(args.episodes):
        seed = episode_seed(args.seed, args.scenario, index, taken)
        taken.add(seed)
        driver = make_driver(DriverSpec("normal"))
        state = world.reset(seed)
        driver.reset(world, seed)
        earliest: dict[tuple[str, str], float] = {}
        while not state.done:
            junctions = driver._current.junctions
            jm = next((j for j in junctions if j.entry_s > driver.s), None)
            if jm is not None and len(state.traffic):
                arrivals = jm.arrivals(state.traffic)
                ego = state.ego
                obs = builder.build(world)
                rel = to_ego_frame(np.stack([state.traffic.x, state.traffic.y], -1), ego.x, ego.y, ego.heading)
                order = np.argsort(np.hypot(state.traffic.x - ego.x, state.traffic.y - ego.y), kind="stable")
                nearest = {state.traffic.ids[i] for i in order[: config.history_vehicles]}
                lidar = obs["lidar"]
                for conflict, arrival in zip(jm.conflicts, arrivals):
                    if arrival.vehicle_id is None or jm.foe_yields[conflict.foe] or arrival.time_s > args.horizon_s:
                        continue
                    j = state.traffic.index[arrival.vehicle_id]
                    distance = float(np.hypot(*rel[j]))
                    half_diag = float(math.hypot(state.traffic.length[j], state.traffic.width[j]) / 2)
                    only = builder._ray_boxes(ego.x, ego.y, *_rays(builder, ego.heading), state.traffic,
                                              np.arange(len(state.traffic)) == j)
                    visible = {
                        "bev": vehicle_in_bev(config, rel[j], half_diag),
                        "lidar": bool(np.any(np.isfinite(only) & (np.abs(only - lidar) < 1e-3))),
                        "history": arrival.vehicle_id in nearest,
                    }
                    visible["any"] = any(visible.values())
                    events += 1
                    for channel, ok in visible.items():
                        if ok:
                            seen[channel] += 1
                            key = (channel, arrival.vehicle_id)
                            earliest.setdefault(key, arrival.time_s)
                        else:
                            missed[channel].append((arrival.time_s, distance))
            state = world.step(driver.act(world))
        for (channel, _), t in earliest.items():
            first_seen[channel].append(t)
    world.close()
    result = {"scenario": args.scenario, "episodes": args.episodes, "horizon_s": args.horizon_s,
              "observation": config.to_dict(), "events": events, "channels": {}}
    print(f"{events} (step, priority vehicle arriving within {args.horizon_s} s) events over {args.episodes} episodes")
    for channel in ("bev", "lidar", "history", "any"):
        miss = np.array(missed[channel]) if missed[channel] else np.zeros((0, 2))
        row = {"seen_share": seen[channel] / max(events, 1),
               "missed_median_arrival_s": float(np.median(miss[:, 0])) if len(miss) else None,
               "missed_median_distance_m": float(np.median(miss[:, 1])) if len(miss) else None,
               "first_seen_median_arrival_s": float(np.median(first_seen[channel])) if first_seen[channel] else None}
        result["channels"][channel] = row
        print(f"  {channel:8s} sees {100 * row['seen_share']:5.1f} %  missed: median arrival "
              f"{row['missed_median_arrival_s']} s at {row['missed_median_distance_m']} m; first seen at median "
              f"arrival {row['first_seen_median_arrival_s']} s")
    if args.json:
        with open(args.json, "w") as stream:
            json.dump(result, stream, indent=2)
    return 0


def _rays(builder: ObservationBuilder, heading: float):
    cos_h, sin_h = math.cos(heading), math.sin(heading)
    return (builder._beam_cos * cos_h - builder._beam_sin * sin_h, builder._beam_cos * sin_h + builder._beam_sin * cos_h)


if __name__ == "__main__":
    raise SystemExit(main())
