"""Does a policy slow down for the road ahead, or only regulate its speed?

The scripted `normal` expert drives each episode (so every checkpoint is asked about the same
states: the ones where the expert slows down for the junction). On every step of the approach
(the next junction with a conflict or a signal within --approach-m ahead, not yet entered), the
policy is asked twice: with its real observation, and with the route points put on a straight line
along the heading. A policy that reads the road brakes on the real approach and not on the straight
one; one that ignores it answers both alike (docs/results/issue11/README.md has the measurements).

Usage: python scripts/measure_route_dependence.py CHECKPOINT [--scenario right_turn,left_turn] [--seeds 4]
           [--style 0] [--approach-m 60] [--out report.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from stage_sumo.drivers.factory import DriverSpec, make_driver
from stage_sumo.observations import ObservationBuilder
from stage_sumo.observations.spec import observation_config_for
from stage_sumo.sim.junction import watched_junctions
from stage_sumo.sim.lanes import LanePath
from stage_sumo.sim.world import World
from training.inference import load_policy, set_inference_threads

BRAKING = 0.05  # brake above this (and above the throttle): braking


def straight_road(observation: dict[str, np.ndarray], config) -> dict[str, np.ndarray]:
    """The observation with the route points on a straight line ahead (same spacing)."""
    out = dict(observation)
    ahead = config.route_spacing_m * np.arange(1, config.route_points + 1)
    out["route"] = np.stack([ahead, np.zeros_like(ahead)], axis=1).astype(np.float32)
    return out


def junction_entries(roadmap) -> list[tuple[float, float]]:
    """(entry, exit) arc lengths of the junctions the scripted drivers watch on the ego's default route."""
    path = LanePath.build(roadmap, roadmap.default_lane_path())
    return [(m.entry_s, m.exit_s) for m in watched_junctions(roadmap, path, roadmap.scenario.ego.width_m)]


def longitudinal(out) -> float:
    return float(out.throttle - out.brake)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--scenario", default="right_turn,left_turn")
    parser.add_argument("--seeds", type=int, default=4, help="episodes per scenario (seeds 100000 on)")
    parser.add_argument("--style", type=float, default=0.0)
    parser.add_argument("--approach-m", type=float, default=60.0)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    set_inference_threads(1)
    policy = load_policy(args.checkpoint)
    config = observation_config_for(policy.observation_spec)
    builder = ObservationBuilder(config)
    report = {"checkpoint": str(args.checkpoint), "style": args.style, "approach_m": args.approach_m, "scenarios": {}}
    for scenario in args.scenario.split(","):
        real, flat, expert_brakes = [], [], []
        with World(scenario) as world:
            for seed in range(100000, 100000 + args.seeds):
                expert = make_driver(DriverSpec("normal"))
                world.reset(seed)
                expert.reset(world, seed)
                junctions = junction_entries(world.roadmap)
                while True:
                    s_now = world.roadmap.start_s + world.state.progress_m
                    entry = next((a - s_now for a, b in junctions if b > s_now), np.inf)
                    action = expert.act(world)
                    if 0.0 < entry <= args.approach_m:
                        observation = builder.build(world)
                        real.append(policy.act(observation, args.style))
                        flat.append(policy.act(straight_road(observation, config), args.style))
                        expert_brakes.append(action.brake > max(BRAKING, action.throttle))
                    if world.step(action).done:
                        break
        delta = np.array([longitudinal(a) - longitudinal(b) for a, b in zip(real, flat)])
        brakes = lambda outs: float(np.mean([o.brake > max(BRAKING, o.throttle) for o in outs])) if outs else float("nan")
        report["scenarios"][scenario] = {
            "approach_steps": len(real),
            "expert_brakes": float(np.mean(expert_brakes)) if expert_brakes else float("nan"),
            "policy_brakes_real_road": brakes(real), "policy_brakes_straight_road": brakes(flat),
            "mean_abs_change_throttle_minus_brake": float(np.abs(delta).mean()) if len(delta) else float("nan"),
            "max_abs_change_throttle_minus_brake": float(np.abs(delta).max()) if len(delta) else float("nan"),
        }
        print(scenario, json.dumps(report["scenarios"][scenario]))
    if args.out:
        args.out.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
