"""Checkpoints as the closed-loop commands use them: the bundled model, loading one, its inference threads.

`drive`, `eval`, `select`, `bench` and `collect --driver policy` all run a trained policy in closed loop;
they find the default model, turn a checkpoint that cannot be used into one line, and set the torch threads
the same way, from here. The first seed they drive by default is here too, because whether those seeds are
unseen is a question for the checkpoint (its episode ids, `check_unseen`), not for the seed's size.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from stage_sumo.errors import UserError

BUNDLED_MODEL = Path(__file__).resolve().parent / "models" / "stage_cpu.pt"
"""The default model shipped in the package, trained by scripts/train_bundled_model.sh."""

FIRST_EVAL_SEED = 100_000
"""Default first seed of `drive` and `eval`. Not a guard by itself (training seeds are hashed into
0-999,999): evaluation checks its seeds against the checkpoint's episode ids (`check_unseen`)."""


def load_policy_or_fail(checkpoint: str | Path | None, fast: bool = True):
    """The checkpoint (or the bundled model) as a Policy, with a one-line error if it cannot be used.

    `fast=False`: the eager model call instead of the traced graph (the same actions; `bench` times both)."""
    path = Path(checkpoint) if checkpoint else BUNDLED_MODEL
    if not checkpoint and not path.is_file():
        raise UserError(f"no bundled model at {path}: pass --checkpoint CKPT (see scripts/train_bundled_model.sh)")
    from training import load_policy
    from training.errors import TrainingError

    try:
        return load_policy(path, fast=fast)  # missing, directory, truncated, foreign: one line each (training.checkpoint)
    except TrainingError as err:
        raise UserError(str(err).strip().splitlines()[0]) from None


def add_torch_threads_option(parser: argparse.ArgumentParser) -> None:
    """`--torch-threads N` for the commands that run a policy in closed loop (drive, eval)."""
    parser.add_argument("--torch-threads", type=int, default=1, metavar="N",
                        help="torch threads per process for the policy (default 1: at batch 1 more threads "
                             "only add waiting when the machine is busy)")


def apply_torch_threads(threads: int) -> int:
    """Set this process's inference threads once, before the policy runs (a one-line error if < 1)."""
    if threads < 1:
        raise UserError(f"--torch-threads must be >= 1, got {threads}")
    from training import set_inference_threads

    return set_inference_threads(threads)


def threads_in_use() -> int:
    """The torch threads this process runs with (what a report records)."""
    import torch

    return torch.get_num_threads()
