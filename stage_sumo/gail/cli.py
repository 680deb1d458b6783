"""`stage-sumo gail`: train the GAIL baseline (PPO generator in SUMO, discriminator on the demonstrations)."""

from __future__ import annotations

import argparse

EXAMPLE = """\
examples:
  stage-sumo gail data/ --out baselines/gail --env-steps 40000             # BC warm start trained first
  stage-sumo gail data/ --out baselines/gail --warm-start ckpt_bc/best.pt  # warm start from this BC checkpoint
  stage-sumo gail data/ --out gail_scratch/ --no-warm-start --env-steps 20000
  stage-sumo gail data/ --out baselines/gail --resume --env-steps 80000    # continue the same run

writes OUT/last.pt (loads with `stage-sumo drive --checkpoint` and `stage-sumo eval --baselines`),
OUT/metrics.jsonl (one line per rollout) and OUT/summary.json (budget, discriminator accuracy).
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("gail", help="train the GAIL baseline online in SUMO (PPO + discriminator)",
                       description=__doc__, epilog=EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data_dir", metavar="DATA_DIR", help="demonstrations: a `stage-sumo collect` output")
    p.add_argument("--out", required=True, metavar="OUT", help="output directory (last.pt, metrics.jsonl, summary.json)")
    p.add_argument("--env-steps", type=int, metavar="N", help="budget: simulator steps of the generator (default 40000)")
    p.add_argument("--max-wall-time", type=float, metavar="S",
                   help="also stop (with a checkpoint) after the rollout that passes S seconds in this session")
    p.add_argument("--envs", type=int, metavar="K", help="simulator processes (default 2)")
    p.add_argument("--scenario", action="append", metavar="NAME",
                   help="scenarios of the rollouts (repeatable; default: those of the demonstrations)")
    warm = p.add_mutually_exclusive_group()
    warm.add_argument("--warm-start", metavar="BC_CKPT", help="start the actor from this BC checkpoint")
    warm.add_argument("--no-warm-start", action="store_true", help="start the actor from scratch")
    p.add_argument("--bc-steps", type=int, metavar="N",
                   help="steps of the BC warm start trained into OUT/warm_start when no --warm-start is given (1500)")
    p.add_argument("--config", metavar="PRESET|FILE", help="network config (as `stage-sumo train`; default cpu); "
                   "with a warm start the BC checkpoint's network is used")
    p.add_argument("--seed", type=int, default=None, metavar="S", help="seed of PPO, discriminator and rollouts (0)")
    p.add_argument("--resume", action="store_true", help="continue OUT/last.pt (a GAIL run) to --env-steps")
    p.add_argument("--overwrite", action="store_true", help="replace the run in OUT")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from stage_sumo.errors import UserError
    from stage_sumo.gail.config import GailConfig

    torch.set_num_threads(1)  # the simulators run beside it; one thread is the fastest on a shared CPU
    for name, value in (("--env-steps", args.env_steps), ("--envs", args.envs), ("--bc-steps", args.bc_steps)):
        if value is not None and value < 1:
            raise UserError(f"{name} must be >= 1, got {value}")
    overrides = {}
    if args.env_steps is not None:
        overrides["total_env_steps"] = args.env_steps
    if args.envs is not None:
        overrides["num_envs"] = args.envs
    if args.scenario:
        overrides["scenarios"] = tuple(args.scenario)
    if args.bc_steps is not None:
        overrides["bc_steps"] = args.bc_steps
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.no_warm_start:
        overrides["bc_warm_start"] = False
    config = GailConfig.from_dict({**GailConfig().to_dict(), **overrides})
    from stage_sumo.gail.train import train_gail

    summary = train_gail(args.data_dir, args.out, config, network_spec=args.config, warm_start=args.warm_start,
                         resume=args.resume, overwrite=args.overwrite, progress=not args.no_progress,
                         max_wall_time_s=args.max_wall_time)
    acc = summary["disc_accuracy"]
    print(f"trained gail to {summary['env_steps']} env steps in {summary['wall_time_s']:.0f} s; discriminator "
          f"accuracy {'n/a' if acc is None else f'{acc:.3f}'}; checkpoint {summary['checkpoint']}")
    return 0
