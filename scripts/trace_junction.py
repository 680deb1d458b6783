"""What the policy does at a junction, step by step, beside what its shadow expert would do in the same state.

    python scripts/trace_junction.py --seed 130003 --style -0.5 [--checkpoint CKPT] [--scenario left_turn]

Drives the policy (controls executed, z = 0) for one episode and, at every step within `--within-m` of the
next conflict area, prints the junction features the policy observes (`WorldState.safety.junction`: path
metres to the area, seconds until the first vehicle it must give way to arrives, give-way flag), the ego's
speed, the policy's throttle / brake, and the throttle / brake of a scripted expert with the style's
aggressiveness (`expert_aggressiveness`) run in the shadow on the same states, as a DAgger round labels them.
Ends with the outcome and the accepted gap. This is how the tenth session found the fixed left turn's
failures (docs/results/issue11/README.md).
"""

from __future__ import annotations

import argparse


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", help="default: the bundled model")
    parser.add_argument("--scenario", default="left_turn")
    parser.add_argument("--seed", type=int, default=100_000)
    parser.add_argument("--style", type=float, default=0.0)
    parser.add_argument("--within-m", type=float, default=45.0)
    args = parser.parse_args(argv)
    import torch

    from stage_sumo.checkpoints import load_policy_or_fail
    from stage_sumo.drivers.factory import POLICY_DRIVER, DriverSpec, make_driver
    from stage_sumo.drivers.recovery import expert_aggressiveness
    from stage_sumo.drivers.scripted import ScriptedDriver
    from stage_sumo.sim.world import World

    torch.set_num_threads(1)
    policy = load_policy_or_fail(args.checkpoint)
    driver = make_driver(DriverSpec(POLICY_DRIVER, style=args.style, execute="controls"), policy=policy)
    expert = ScriptedDriver(aggressiveness=expert_aggressiveness(args.style))
    print(f"{args.scenario} seed {args.seed} style {args.style:+.2f}; expert aggressiveness "
          f"{expert_aggressiveness(args.style):.3f}")
    print(" step  speed  to_area_m  arrival_s  give_way | policy thr  brk | expert thr  brk")
    with World(args.scenario) as world:
        state = world.reset(args.seed)
        driver.reset(world, args.seed)
        expert.reset(world, args.seed)
        while not state.done:
            action, label = driver.act(world), expert.act(world)
            j = state.safety.junction
            if j.distance_m < args.within_m:
                print(f"{state.step:5d} {world.ego.speed:6.2f} {j.distance_m:10.1f} {j.priority_arrival_s:10.1f} "
                      f"{int(j.give_way):9d} | {action.throttle:10.2f} {action.brake:4.2f} | {label.throttle:10.2f} "
                      f"{label.brake:4.2f}")
            state = world.step(action)
        print(f"outcome {state.outcome}; accepted gap {world.safety.report()['accepted_gap_s']} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
