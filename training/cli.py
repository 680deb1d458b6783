"""`stage-sumo train` (and `python -m training`): train a STAGE policy from episodes and pairs."""

from __future__ import annotations

import argparse
import sys

from training.errors import TrainingError

EXAMPLES = """\
examples:
  stage-sumo train data/ --pairs pairs/pairs.parquet --out ckpt/
  stage-sumo train data/ --pairs pairs/pairs.parquet --out ckpt_bc/ --variant bc --max-steps 2000
  stage-sumo train data/ --pairs pairs/pairs.parquet --out ckpt/ --resume --max-steps 12000
  torchrun --nproc_per_node 2 -m training data/ --pairs pairs/pairs.parquet --out ckpt/ --config paper

writes CKPT_DIR/metrics.jsonl, CKPT_DIR/best.pt (lowest validation loss) and CKPT_DIR/last.pt.
"""


def build_parser(prog: str) -> argparse.ArgumentParser:
    from training.configuration import PRESETS, VARIANTS

    parser = argparse.ArgumentParser(
        prog=prog, description="Train a style-controllable (STAGE) driving policy on collected episodes.",
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data_dir", metavar="DATA_DIR", help="a `stage-sumo collect` output (manifest.json + episodes/)")
    parser.add_argument("--pairs", metavar="PAIRS",
                        help="pairs.parquet from `stage-sumo score` (needed by stage, bc-pref, cvae-discrete)")
    parser.add_argument("--scores", metavar="SCORES",
                        help="scores.parquet from `stage-sumo score`: cvae-discrete's per-sample rule scores "
                             "(default: the scores.parquet beside --pairs)")
    parser.add_argument("--out", required=True, metavar="CKPT_DIR", help="output directory for checkpoints and metrics")
    parser.add_argument("--config", metavar="PRESET|FILE",
                        help=f"a preset ({', '.join(PRESETS)}; default cpu) or a YAML file of config fields")
    parser.add_argument("--variant", choices=VARIANTS, help="which model to train (default: the config's, stage)")
    parser.add_argument("--max-steps", type=int, metavar="N", help="optimiser steps (overrides the config)")
    parser.add_argument("--seed", type=int, metavar="S", help="random seed (overrides the config)")
    parser.add_argument("--resume", action="store_true", help="continue CKPT_DIR/last.pt exactly where it stopped")
    parser.add_argument("--overwrite", action="store_true", help="replace checkpoints already in CKPT_DIR")
    parser.add_argument("--init-from", metavar="CKPT",
                        help="start from this checkpoint's weights and normalisation (fresh optimiser, step 0), "
                             "e.g. a DAgger round on the aggregated data")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: list[str] | None = None, prog: str = "stage-sumo train") -> int:
    args = build_parser(prog).parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return _run(args)
    except TrainingError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted (resume with --resume)", file=sys.stderr)
        return 130


def _run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from training.checkpoint import checkpoint_config_values, load_checkpoint
    from training.configuration import StageConfig, load_config
    from training.errors import ConfigError
    from training.train import LAST_CHECKPOINT, train

    if args.resume and args.overwrite:
        raise ConfigError("--resume and --overwrite contradict each other; pick one")
    if args.max_steps is not None and args.max_steps < 1:
        raise ConfigError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.init_from is not None and args.config is None:
        # A warm start trains the same network: its config is the default (schedule from the command line).
        saved = load_checkpoint(args.init_from)
        config = StageConfig.from_dict(checkpoint_config_values(saved), source=args.init_from)
    elif args.resume and args.config is None:
        # Resume with the checkpoint's own config; only what the command line says changes.
        saved = load_checkpoint(Path(args.out) / LAST_CHECKPOINT)
        config = StageConfig.from_dict(checkpoint_config_values(saved), source=str(Path(args.out) / LAST_CHECKPOINT))
    else:
        config = load_config(args.config)
    overrides = {}
    if args.variant is not None:
        overrides["variant"] = args.variant
    if args.max_steps is not None:
        overrides["max_steps"] = args.max_steps
    if args.seed is not None:
        overrides["seed"] = args.seed
    if overrides:
        config = StageConfig.from_dict({**config.to_dict(), **overrides}, source="command line")
    result = train(args.data_dir, args.pairs, args.out, config, resume=args.resume, overwrite=args.overwrite,
                   progress=not args.no_progress, scores_path=args.scores, init_from=args.init_from)
    import os

    if int(os.environ.get("RANK", "0")) == 0:
        metrics = result.val_metrics
        summary = ", ".join(f"{key} {metrics[key]:.4g}" for key in ("mae", "trajectory_ade_m", "pref_accuracy")
                            if isinstance(metrics.get(key), float))
        print(f"trained {config.variant} to step {result.step}; {summary}; checkpoints in {result.out_dir}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
