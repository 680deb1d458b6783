"""Recompute a checkpoint's style calibration without retraining.

    python -m training.recalibrate CKPT DATA_DIR [--unit episode|sample] [--out PATH]

The calibration (raw style values mapped to -1 / +1) is a property of the trained style
encoder over the training split, not of the weights' optimisation, so it can be changed after
training: e.g. to move a checkpoint trained with per-sample percentiles to the per-episode
default. The training split is the one stored in the checkpoint; the dataset must be the one
it was trained on. Written atomically (in place unless --out is given).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch

from training.checkpoint import DIGEST_KEY, checkpoint_config_values, load_checkpoint, save_checkpoint
from training.configuration import StageConfig
from training.data import EpisodeDataset, load_episode_dataset
from training.errors import TrainingError
from training.modeling import StagePolicyModel
from training.processing import Normalizer
from training.train import style_calibration


def calibration_for(payload: dict, dataset: EpisodeDataset, config: StageConfig, source: str | Path) -> dict:
    """The style calibration of `payload`'s weights over its own training split of `dataset` (the one it was
    trained on; `source` names both in errors)."""
    train_episodes = payload["training_state"].get("train_episodes")
    if not train_episodes:
        raise TrainingError(f"{source}: has no training split recorded (a bundled copy?); use the training run's checkpoint")
    known = set(dataset.episode_ids)
    missing = [e for e in train_episodes if e not in known]
    if missing:
        raise TrainingError(f"{dataset.data_dir}: not the dataset of {source} (episode {missing[0]!r} is missing)")
    wanted = np.isin(np.asarray(dataset.episode_ids), np.asarray(train_episodes))
    train_samples = np.flatnonzero(wanted[dataset.sample_episode()])
    model = StagePolicyModel(config, payload["observation_spec"])
    model.load_state_dict(payload["model_state"])
    normalizer = Normalizer.from_state_dict(payload["normalization"])
    thresholds = payload["style_calibration"].get("score_thresholds")
    return style_calibration(model, normalizer, dataset, train_samples, config,
                             tuple(thresholds) if thresholds else None, torch.device("cpu"))


def recalibrate(checkpoint: str | Path, data_dir: str | Path, unit: str = "episode",
                out: str | Path | None = None) -> dict:
    payload = load_checkpoint(checkpoint)
    config = dataclasses.replace(StageConfig.from_dict(checkpoint_config_values(payload), source=f"{checkpoint} (config)"),
                                 calibration_unit=unit)
    calibration = calibration_for(payload, load_episode_dataset(data_dir), config, checkpoint)
    payload.pop(DIGEST_KEY)
    payload["config"] = config.to_dict()
    payload["style_calibration"] = calibration
    save_checkpoint(Path(out) if out else Path(checkpoint), payload)
    return calibration


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.recalibrate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint")
    parser.add_argument("data_dir")
    parser.add_argument("--unit", choices=("episode", "sample"), default="episode")
    parser.add_argument("--out")
    args = parser.parse_args(argv)
    try:
        calibration = recalibrate(args.checkpoint, args.data_dir, args.unit, args.out)
    except TrainingError as err:
        print(f"recalibrate: error: {err}", file=sys.stderr)
        return 2
    print(f"style calibration: {calibration}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
