"""GAIL's benchmark: PPO env steps/s with the discriminator in the loop, on this machine.

    python -m stage_sumo.gail.bench DATA_DIR [--env-steps 4096] [--envs 2] [--warm-start BC_CKPT] [--config cpu]

Runs `train_gail` for a small budget into a temporary directory and prints, from its metrics,
the rollout collection rate (simulators + policy + discriminator reward, per second of
collection) and the end-to-end rate (env steps per second of the whole loop: collection,
discriminator and PPO updates).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    import torch

    from stage_sumo.gail.config import GailConfig
    from stage_sumo.gail.train import METRICS_FILE, train_gail

    parser = argparse.ArgumentParser(prog="python -m stage_sumo.gail.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data_dir")
    parser.add_argument("--env-steps", type=int, default=4096)
    parser.add_argument("--envs", type=int, default=2)
    parser.add_argument("--warm-start", help="a BC checkpoint (default: none, the network from --config)")
    parser.add_argument("--config", default="cpu", help="network preset or YAML (default cpu)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    config = GailConfig(total_env_steps=args.env_steps, num_envs=args.envs, bc_warm_start=args.warm_start is not None,
                        value_warmup_rollouts=0)
    with tempfile.TemporaryDirectory() as tmp:
        summary = train_gail(args.data_dir, Path(tmp) / "gail", config, network_spec=args.config,
                             warm_start=args.warm_start, progress=False)
        lines = [json.loads(line) for line in (Path(tmp) / "gail" / METRICS_FILE).read_text().splitlines()]
    collection = sum(r["env_steps_per_s"] for r in lines) / len(lines)
    print(f"{summary['env_steps']} env steps, {args.envs} simulators, network {args.config}: collection "
          f"{collection:.0f} env steps/s (policy + SUMO + discriminator reward), end to end "
          f"{summary['env_steps'] / summary['wall_time_s']:.0f} env steps/s (with discriminator and PPO updates)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
