"""What the policy does, step by step, beside what its shadow expert would do in the same state.

    python scripts/trace_junction.py --seed 130003 --style -0.5 [--checkpoint CKPT] [--scenario left_turn]
    python scripts/trace_junction.py --scenario straight --seed 100016 --style 1 --steps 0:60
    python scripts/trace_junction.py --scenario right_turn:random --seed 100013 --style -1  (that seed's map)

Drives the policy (controls executed, z = 0) for one episode and prints, at every step within `--within-m` of
the next conflict area (or, with `--steps A:B`, at steps A to B-1 wherever the car is): the junction features
the policy observes (`WorldState.safety.junction`: path metres to the area, seconds until the first vehicle it
must give way to arrives, give-way flag), the ego's speed and lane offset, the step's smallest TTC and with
whom, the policy's steer / throttle / brake, and those of a scripted expert with the style's aggressiveness
(`expert_aggressiveness`) run in the shadow on the same states, as a DAgger round labels them. Ends with the
outcome, the event that ended the episode and the accepted gap. This is how the tenth session found the fixed
left turn's and the straight roads' failures (docs/results/issue11/README.md).
"""

from __future__ import annotations

import argparse
import sys


def _steps(text: str | None) -> range | None:
    if text is None:
        return None
    try:
        first, last = (int(v) for v in text.split(":"))
    except ValueError:
        sys.exit(f"--steps must be A:B (two integers), got {text!r}")
    return range(first, last)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", help="default: the bundled model")
    parser.add_argument("--scenario", default="left_turn")
    parser.add_argument("--seed", type=int, default=100_000)
    parser.add_argument("--style", type=float, default=0.0)
    parser.add_argument("--within-m", type=float, default=45.0)
    parser.add_argument("--steps", help="A:B: print steps A to B-1 instead of those near a junction")
    args = parser.parse_args(argv)
    window = _steps(args.steps)
    import torch

    from stage_sumo.checkpoints import load_policy_or_fail
    from stage_sumo.drivers.factory import POLICY_DRIVER, DriverSpec, make_driver
    from stage_sumo.drivers.recovery import expert_aggressiveness
    from stage_sumo.drivers.scripted import ScriptedDriver
    from stage_sumo.errors import UserError
    from stage_sumo.scenarios.resolve import resolve_scenario
    from stage_sumo.sim.world import World

    torch.set_num_threads(1)
    try:  # a name, a folder, or FAMILY:random (the map of this episode seed), as every command takes it
        scenario = resolve_scenario(args.scenario).scenario(args.seed)
    except UserError as error:
        sys.exit(f"error: {error}")
    policy = load_policy_or_fail(args.checkpoint)
    driver = make_driver(DriverSpec(POLICY_DRIVER, style=args.style, execute="controls"), policy=policy)
    expert = ScriptedDriver(aggressiveness=expert_aggressiveness(args.style))
    print(f"{args.scenario} seed {args.seed} style {args.style:+.2f}; expert aggressiveness "
          f"{expert_aggressiveness(args.style):.3f}")
    print(" step  speed  offset  to_area_m  arrival_s  give_way  ttc_s  (with)        | policy steer  thr  brk "
          "| expert steer  thr  brk")
    with World(scenario) as world:
        state = world.reset(args.seed)
        driver.reset(world, args.seed)
        expert.reset(world, args.seed)
        while not state.done:
            action, label = driver.act(world), expert.act(world)
            j, safety = state.safety.junction, state.safety
            if (state.step in window) if window is not None else j.distance_m < args.within_m:
                print(f"{state.step:5d} {world.ego.speed:6.2f} {state.lane_offset:+7.2f} {j.distance_m:10.1f} "
                      f"{j.priority_arrival_s:10.1f} {int(j.give_way):9d} {safety.min_ttc_s:6.1f}  "
                      f"({safety.ttc_vehicle or '-'}) | {action.steer:+12.3f} {action.throttle:4.2f} {action.brake:4.2f} "
                      f"| {label.steer:+12.3f} {label.throttle:4.2f} {label.brake:4.2f}")
            if window is not None and state.step >= window.stop:
                break
            state = world.step(action)
        event = state.event.as_dict() if state.event is not None else None
        print(f"outcome {state.outcome}; event {event}; accepted gap {world.safety.report()['accepted_gap_s']} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
