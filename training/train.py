"""The train loop: read the data, build the policy, optimise L = L_mae + l1 L_pref + l2 L_kl, write checkpoints.

`train()` reads top to bottom: set up (processes, data, split, normalisation, model,
optimiser, resume), then one loop over optimiser steps that logs, evaluates and writes
checkpoints. Under `torchrun` every process runs the same function: each draws the same
global batch (a pure function of seed and step), keeps its shard, and DDP averages the
gradients; process 0 alone evaluates and writes files.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from training.checkpoint import (checkpoint_config_values, load_checkpoint, restore_training, save_checkpoint,
                                 seen_episode_ids, snapshot_payload, training_payload)
from training.configuration import OFFLINE_VARIANTS, StageConfig
from training.data import (
    CONTROL_COLUMNS,
    BatchPlan,
    BatchSampler,
    DatasetSplit,
    EpisodeDataset,
    PreferencePairs,
    load_episode_dataset,
    load_pairs,
    load_sample_scores,
    sample_weights,
    split_dataset,
    style_class_thresholds,
    style_classes,
)
from training.errors import CheckpointError, ConfigError, DatasetError
from training.losses import (LossTargets, LossTerms, kl_to_standard_normal, preference_correct, preference_loss_sum,
                             stage_loss)
from training.modeling import StagePolicyModel
from training.processing import Normalizer
from training.widening import grown_features, widened_normalizer, widened_state

METRICS_FILE = "metrics.jsonl"
BEST_CHECKPOINT = "best.pt"
LAST_CHECKPOINT = "last.pt"
SNAPSHOT_DIR = "snapshots"
"""`snapshots/step_NNNNNN.pt` at every validation pass (weights, no optimiser): the candidates
`stage-sumo select` drives in closed loop to choose best.pt (validation loss says little about
whether a policy stays on the road)."""
EVAL_BATCH = 256
#: Fields a resumed run may change; any other difference from the checkpoint's config is an error.
RESUMABLE_FIELDS = ("max_steps", "log_interval", "eval_interval", "device", "num_threads", "keep_snapshots")

#: Config fields a warm start (`--init-from`) may change: how the network is trained, not which network it
#: is (`network_field_difference`; `training.interpolate` asks it too whether two checkpoints are one network).
WARM_START_FREE_FIELDS = frozenset(RESUMABLE_FIELDS) | frozenset({
    "learning_rate", "warmup_steps", "lr_schedule", "final_lr_fraction", "batch_size", "pair_fraction",
    "weight_decay", "seed", "eval_max_samples", "eval_max_pairs", "calibration_max_samples", "val_fraction",
    "pref_weight", "kl_weight", "dropout", "correction_weight", "correction_threshold", "hide_ego_motion",
    "onset_weight", "onset_threshold", "onset_window_steps", "brake_correction_weight", "give_way_weight",
    "give_way_distance_m", "give_way_arrival_s", "style_condition", "style_refresh_interval",
    "style_episode_samples",
})


@dataclass
class ProcessGroup:
    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0


@dataclass
class TrainResult:
    out_dir: Path
    step: int
    best_val_loss: float
    val_metrics: dict[str, Any]


def setup_process_group(config: StageConfig) -> ProcessGroup:
    """One process, or one of `torchrun`'s (WORLD_SIZE > 1): gloo on CPU, NCCL on GPUs."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    wants_cuda = config.device.startswith("cuda") or (config.device == "auto" and torch.cuda.is_available())
    if wants_cuda and not torch.cuda.is_available():
        raise ConfigError(f"field 'device' is {config.device!r} but no CUDA device is available")
    if wants_cuda:
        index = int(config.device.split(":")[1]) if ":" in config.device else local_rank
        device = torch.device("cuda", index)
        torch.cuda.set_device(device)
    else:
        device = torch.device("cpu")
    if config.num_threads > 0:
        torch.set_num_threads(config.num_threads)
    elif world_size > 1 and device.type == "cpu":
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", world_size))
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // local_world))
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return ProcessGroup(rank, world_size, local_rank, device)


def batch_tensors(dataset: EpisodeDataset, samples: np.ndarray, device: torch.device,
                  style_class: np.ndarray | None = None, images: bool = True) -> dict[str, Any]:
    """Raw tensors of some samples (observations as stored, trajectory in metres; `images=False`: no BEV,
    for the style encoder, which reads the vectors alone)."""
    arrays = dataset.gather(samples, images=images)
    batch = {
        "observation": {name: torch.from_numpy(values).to(device) for name, values in arrays["observation"].items()},
        "trajectory": torch.from_numpy(arrays["trajectory"]).to(device),
        "trajectory_valid": torch.from_numpy(arrays["trajectory_valid"]).to(device),
        "controls": torch.from_numpy(arrays["controls"]).to(device),
        "control_window": torch.from_numpy(arrays["control_window"]).to(device),
    }
    if style_class is not None:
        batch["style_class"] = torch.from_numpy(style_class[samples]).to(device)
    return batch


def forward_and_loss(model: torch.nn.Module, normalizer: Normalizer, batch: dict[str, Any], plan: BatchPlan,
                     config: StageConfig, style_value: torch.Tensor | None = None) -> LossTerms:
    """One training forward pass (modality encoder on the recorded action) and its loss terms.

    `style_value` [B]: the style the decoder is conditioned on instead of V(x, a) (the episode's,
    `StageConfig.style_condition`); V(x, a) still takes the preference loss."""
    observation = normalizer.normalize_observation(batch["observation"])
    target_trajectory = normalizer.normalize_trajectory(batch["trajectory"])
    action = {"trajectory": target_trajectory, "controls": normalizer.normalize_controls(batch["control_window"])}
    latent_noise = None
    if config.uses_latent:
        latent_noise = torch.from_numpy(plan.latent_noise).to(target_trajectory.device)
    output = model(observation, action=action if config.uses_modality else None,
                   latent_noise=latent_noise, style_class=batch.get("style_class"), style_value=style_value)
    targets = LossTargets(
        trajectory=target_trajectory, trajectory_valid=batch["trajectory_valid"],
        controls=normalizer.normalize_controls(batch["controls"]), global_samples=plan.global_samples,
        global_trajectory_points=plan.global_trajectory_points, global_pairs=plan.global_pairs,
        pair_label=(torch.from_numpy(plan.pair_label).to(target_trajectory.device)
                    if output.style_value is not None else None),
        style_class=batch.get("style_class"))
    return stage_loss(output, targets, config.pref_weight, config.kl_weight)


def learning_rate_factor(config: StageConfig):
    """The LambdaLR factor of a step: linear warm-up, then 1 ("constant", independent of max_steps,
    so runs can be extended) or a half cosine down to final_lr_fraction at max_steps ("cosine")."""
    warmup, total, final = config.warmup_steps, config.max_steps, config.final_lr_fraction
    cosine = config.lr_schedule == "cosine"

    def factor(step: int) -> float:
        if warmup > 0 and step < warmup:
            return (step + 1) / warmup
        if not cosine:
            return 1.0
        progress = min(1.0, (step - warmup) / max(1, total - warmup))
        return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * progress))
    return factor


def _subset(samples: np.ndarray, limit: int, seed: int, salt: int) -> np.ndarray:
    if len(samples) <= limit:
        return samples
    return np.sort(np.random.default_rng([seed, salt]).choice(samples, size=limit, replace=False))


@torch.no_grad()
def raw_style_values(model: StagePolicyModel, normalizer: Normalizer, dataset: EpisodeDataset,
                     samples: np.ndarray, device: torch.device) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(style value V [N] or None, discrete-style logits [N, 3] or None) of the modality encoder."""
    values, logits = [], []
    for start in range(0, len(samples), EVAL_BATCH):
        batch = batch_tensors(dataset, samples[start: start + EVAL_BATCH], device, images=False)
        observation = normalizer.normalize_observation(batch["observation"])
        action = {"trajectory": normalizer.normalize_trajectory(batch["trajectory"]),
                  "controls": normalizer.normalize_controls(batch["control_window"])}
        posterior = model.encode_modality(observation, action)
        if posterior.style_value is not None:
            values.append(posterior.style_value.cpu().numpy())
        if posterior.style_logits is not None:
            logits.append(posterior.style_logits.cpu().numpy())
    return (np.concatenate(values) if values else None, np.concatenate(logits) if logits else None)


def episode_style_values(model: StagePolicyModel, normalizer: Normalizer, dataset: EpisodeDataset,
                         samples: np.ndarray, per_episode: int, device: torch.device) -> np.ndarray:
    """[E] float64: each episode's mean style value V(x, a) over up to `per_episode` of its rows among
    `samples`, spread evenly over the episode (NaN for an episode with none): the style of the driver
    who drove it, which `StageConfig.style_condition` "episode" conditions the decoder on and the
    "episode" calibration maps the user's -1 / +1 to. Run in eval mode, without gradient."""
    samples = np.sort(np.asarray(samples, dtype=np.int64))
    episode = dataset.sample_episode()[samples]
    starts = np.searchsorted(episode, np.arange(len(dataset.episode_ids) + 1))
    positions = [first + np.round(np.linspace(0, end - first - 1, min(per_episode, end - first))).astype(np.int64)
                 for first, end in zip(starts[:-1], starts[1:]) if end > first]  # into `samples`
    out = np.full(len(dataset.episode_ids), np.nan)
    if not positions:
        return out
    chosen = np.concatenate(positions)
    was_training = model.training
    model.eval()
    values, _ = raw_style_values(model, normalizer, dataset, samples[chosen], device)
    model.train(was_training)
    row_episode = episode[chosen]
    counts = np.bincount(row_episode, minlength=len(out))
    sums = np.bincount(row_episode, weights=values.astype(np.float64), minlength=len(out))
    seen = counts > 0
    out[seen] = sums[seen] / counts[seen]
    return out


def style_calibration(model: StagePolicyModel, normalizer: Normalizer, dataset: EpisodeDataset,
                      train_samples: np.ndarray, config: StageConfig,
                      score_thresholds: tuple[float, float] | None, device: torch.device) -> dict[str, Any]:
    """What maps a user style s in [-1, 1] to the model's style input (see inference.Policy)."""
    if config.uses_style_value:
        was_training = model.training
        model.eval()
        unit = config.calibration_unit
        episode_means = np.array([])
        if unit == "episode":
            # the same per-episode means as the decoder's condition (style_condition "episode")
            episode_means = episode_style_values(model, normalizer, dataset, train_samples,
                                                 config.style_episode_samples, device)
            episode_means = episode_means[np.isfinite(episode_means)]
        if len(episode_means) >= 2:
            values = episode_means
        else:  # a sample calibration, or one episode: its samples are all there is
            unit = "sample"
            samples = _subset(train_samples, config.calibration_max_samples, config.seed, 17)
            values, _ = raw_style_values(model, normalizer, dataset, samples, device)
        model.train(was_training)
        low, high = (float(v) for v in np.percentile(values, config.calibration_percentiles))
        if not high - low > 1e-6:  # a style encoder that has not separated anything yet
            high = low + 1e-6
        return {"kind": "continuous", "raw_low": low, "raw_high": high,
                "percentiles": list(config.calibration_percentiles), "unit": unit}
    if config.uses_discrete_style:
        return {"kind": "discrete", "score_thresholds": list(score_thresholds),
                "classes": ["conservative", "normal", "aggressive"]}
    return {"kind": "none"}


@torch.no_grad()
def evaluate(model: StagePolicyModel, normalizer: Normalizer, dataset: EpisodeDataset, split: DatasetSplit,
             config: StageConfig, style_class: np.ndarray | None, device: torch.device) -> dict[str, Any]:
    """Validation metrics, with the policy as it runs at inference (z = 0) and the style the
    decoder is trained with: the encoder's for the recorded action, or its mean over the validation
    episode (style_condition "episode"; the true tercile for cvae-discrete); pref_accuracy is the
    share of validation pairs the style encoder orders as labelled (cvae-discrete: by the
    expected class value -1/0/+1)."""
    was_training = model.training
    model.eval()
    samples = _subset(split.val_samples, config.eval_max_samples, config.seed, 19)
    val_episode_style = sample_episode = None
    if config.conditions_on_episode_style:  # as in training: the style of the validation episode's driver
        val_episode_style = torch.from_numpy(episode_style_values(
            model, normalizer, dataset, split.val_samples, config.style_episode_samples, device)).float().to(device)
        sample_episode = dataset.sample_episode()
    sums = {"trajectory": 0.0, "trajectory_m": 0.0, "points": 0, "controls": 0.0, "kl": 0.0,
            "controls_raw": np.zeros(len(CONTROL_COLUMNS)), "controls_normalised": np.zeros(len(CONTROL_COLUMNS))}
    for start in range(0, len(samples), EVAL_BATCH):
        batch = batch_tensors(dataset, samples[start: start + EVAL_BATCH], device, style_class)
        observation = normalizer.normalize_observation(batch["observation"])
        target = normalizer.normalize_trajectory(batch["trajectory"])
        style_value = None
        if config.uses_modality:
            posterior = model.encode_modality(observation, {
                "trajectory": target, "controls": normalizer.normalize_controls(batch["control_window"])})
            style_value = posterior.style_value
            if val_episode_style is not None:
                style_value = val_episode_style[torch.from_numpy(
                    sample_episode[samples[start: start + EVAL_BATCH]]).to(device)]
            if posterior.latent_mean is not None:
                sums["kl"] += float(kl_to_standard_normal(posterior.latent_mean, posterior.latent_logvar).sum())
        output = model(observation, style_value=style_value, style_class=batch.get("style_class"))
        steps = target.shape[1]
        mask = (torch.arange(steps, device=device)[None, :] < batch["trajectory_valid"][:, None]).float()[..., None]
        sums["trajectory"] += float(((output.trajectory - target).abs() * mask).sum())
        metres = normalizer.denormalize_trajectory(output.trajectory)
        sums["trajectory_m"] += float((((metres - batch["trajectory"]) ** 2).sum(-1).sqrt() * mask[..., 0]).sum())
        sums["points"] += int(batch["trajectory_valid"].sum())
        target_controls = normalizer.normalize_controls(batch["controls"])
        sums["controls"] += float((output.controls - target_controls).abs().sum())
        raw = normalizer.denormalize_controls(output.controls)
        sums["controls_raw"] += (raw - batch["controls"]).abs().sum(0).double().cpu().numpy()
        # the same error in units of each channel's training-split std (1e-2 floor): what the loss weighs
        scale = normalizer.control_std if normalizer.normalizes_controls else torch.ones(3, device=raw.device)
        sums["controls_normalised"] += ((raw - batch["controls"]).abs() / scale).sum(0).double().cpu().numpy()
    count = max(len(samples), 1)
    metrics: dict[str, Any] = {
        "split": "val",
        "trajectory_mae": sums["trajectory"] / max(2 * sums["points"], 1),
        "control_mae": sums["controls"] / (3 * count),
        "trajectory_ade_m": sums["trajectory_m"] / max(sums["points"], 1),
        "kl": sums["kl"] / count if config.uses_latent else None,
        "pref_loss": None,
        "pref_accuracy": None,
        "val_samples": int(len(samples)),
        # the per-channel report: mean |error| of the executed controls in their own units and in
        # training-split standard deviations (a steer error of 0.01 is large when the std is 0.02)
        "control_mae_per_channel": {c: float(v / count) for c, v in zip(CONTROL_COLUMNS, sums["controls_raw"])},
        "control_mae_per_channel_std": {c: float(v / count)
                                        for c, v in zip(CONTROL_COLUMNS, sums["controls_normalised"])},
    }
    metrics["mae"] = metrics["trajectory_mae"] + metrics["control_mae"]
    pairs = split.val_pairs
    if pairs is not None and len(pairs) and config.needs_pairs:
        rows = _subset(np.arange(len(pairs)), config.eval_max_pairs, config.seed, 23)
        both = np.concatenate([pairs.a[rows], pairs.b[rows]])
        values, logits = raw_style_values(model, normalizer, dataset, both, device)
        if values is None:  # cvae-discrete: expected class value as its continuous stand-in
            probabilities = torch.softmax(torch.from_numpy(logits), dim=1).numpy()
            values = probabilities @ np.array([-1.0, 0.0, 1.0])
        value_a, value_b = torch.from_numpy(values[: len(rows)]).double(), torch.from_numpy(values[len(rows):]).double()
        label = torch.from_numpy(pairs.label[rows]).double()
        decided = label != 0.5
        metrics["pref_accuracy"] = float(preference_correct(value_a, value_b, label).sum() / max(int(decided.sum()), 1))
        if config.uses_style_value:
            metrics["pref_loss"] = float(preference_loss_sum(value_a, value_b, label) / len(rows))
        metrics["val_pairs"] = int(len(rows))
    metrics["loss"] = (metrics["mae"] + config.pref_weight * (metrics["pref_loss"] or 0.0)
                       + config.kl_weight * (metrics["kl"] or 0.0))
    model.train(was_training)
    return metrics


def _check_output_dir(out_dir: Path, resume: bool, overwrite: bool) -> None:
    existing = [name for name in (BEST_CHECKPOINT, LAST_CHECKPOINT) if (out_dir / name).exists()]
    if resume:
        if not (out_dir / LAST_CHECKPOINT).exists():
            raise CheckpointError(f"{out_dir / LAST_CHECKPOINT}: nothing to resume (train without --resume first)")
    elif existing and not overwrite:
        raise DatasetError(f"{out_dir}: already holds {existing[0]}; pass --resume to continue it or "
                           "--overwrite to start again")


def _check_resume_config(saved: StageConfig, config: StageConfig, path: Path) -> None:
    for field in dataclasses.fields(StageConfig):
        if field.name in RESUMABLE_FIELDS:
            continue
        if getattr(saved, field.name) != getattr(config, field.name):
            raise ConfigError(f"{path}: field {field.name!r} is {getattr(saved, field.name)!r} in the checkpoint but "
                              f"{getattr(config, field.name)!r} now; resume with the same config")


def inherited_episodes(initial: dict, split) -> list[str]:
    """The episodes a warm start's weights saw before this run (the initial checkpoint's own and inherited
    ones) and this run's split does not hold: the seed guard must refuse them too, whatever data this run has."""
    seen = seen_episode_ids(initial.get("training_state", {}) or {})
    return sorted(seen - set(split.train_episodes) - set(split.val_episodes))


def network_field_difference(a: StageConfig, b: StageConfig) -> str | None:
    """The first config field in which `a` and `b` are not one network (outside WARM_START_FREE_FIELDS), or None."""
    differing = (field.name for field in dataclasses.fields(StageConfig)
                 if field.name not in WARM_START_FREE_FIELDS and getattr(a, field.name) != getattr(b, field.name))
    return next(differing, None)


def _check_initial(initial: dict, config: StageConfig, observation_spec: dict, path) -> dict[str, tuple[int, int]]:
    """`--init-from` needs the same network (every config field but the schedule and bookkeeping) and inputs,
    or inputs that gained trailing elements or image channels (returned: name -> (old, new) size;
    `training.widening`)."""
    saved = StageConfig.from_dict(checkpoint_config_values(initial), source=str(path))
    name = network_field_difference(saved, config)
    if name is not None:
        raise ConfigError(f"{path}: field {name!r} is {getattr(saved, name)!r} in the checkpoint but "
                          f"{getattr(config, name)!r} now; --init-from needs the same network")
    try:
        return grown_features(initial["observation_spec"], observation_spec)
    except DatasetError as err:
        raise DatasetError(f"{path}: {err}") from None


def _restart_metrics(path: Path, resume_step: int | None) -> None:
    """Keep the lines up to the resumed step (later ones came after the last checkpoint); else start empty."""
    kept = []
    if resume_step is not None and path.exists():
        for line in path.read_text().splitlines():
            try:
                if json.loads(line).get("step", 0) <= resume_step:
                    kept.append(line)
            except json.JSONDecodeError:
                continue
    path.write_text("".join(line + "\n" for line in kept))


SCORES_FILE = "scores.parquet"
"""Per-sample rule scores (`stage-sumo score` writes them beside pairs.parquet); cvae-discrete's classes."""


def default_scores_path(pairs_path: str | Path | None) -> Path | None:
    """Where the scores are unless `--scores` says otherwise: the sibling of the pairs file."""
    return Path(pairs_path).parent / SCORES_FILE if pairs_path else None


def train(data_dir: str | Path, pairs_path: str | Path | None, out_dir: str | Path, config: StageConfig, *,
          resume: bool = False, overwrite: bool = False, progress: bool = True,
          scores_path: str | Path | None = None, init_from: str | Path | None = None,
          dataset: EpisodeDataset | None = None) -> TrainResult:
    """Train (or, with resume, continue) a policy; write metrics.jsonl, best.pt and last.pt into out_dir.

    `scores_path` (cvae-discrete only; default: scores.parquet beside `pairs_path`) is checked
    before any data is read, so a missing one is a one-line error, not a failure after loading.
    `init_from`: start from another run's weights and normalisation (a fresh optimiser and step 0),
    e.g. a DAgger round on the aggregated dataset, whose changed split `resume` would refuse.
    `dataset`: `load_episode_dataset(data_dir)` already in memory (read-only here), so several runs on
    the same data (`stage-sumo eval --train-baselines`) read it once: reading is minutes on a large dataset.
    """
    if config.variant not in OFFLINE_VARIANTS:
        raise ConfigError(f"variant {config.variant!r} learns online in the simulator: train it with "
                          f"`stage-sumo gail DATA_DIR --out DIR` (see stage_sumo/gail/README.md)")
    out_dir = Path(out_dir)
    _check_output_dir(out_dir, resume, overwrite)
    if resume and init_from is not None:
        raise ConfigError("--resume and --init-from contradict each other; pick one")
    scores_path = Path(scores_path) if scores_path else default_scores_path(pairs_path)
    if config.uses_discrete_style and (scores_path is None or not scores_path.is_file()):
        where = f"{scores_path} does not exist" if scores_path else "no --pairs or --scores was given"
        raise DatasetError(f"variant {config.variant!r} needs the per-sample rule scores (scores.parquet of "
                           f"`stage-sumo score`) but {where}; pass --scores FILE")
    initial = load_checkpoint(init_from) if init_from is not None else None
    saved = None
    if resume:
        saved = load_checkpoint(out_dir / LAST_CHECKPOINT)
        _check_resume_config(StageConfig.from_dict(checkpoint_config_values(saved), source=str(out_dir / LAST_CHECKPOINT)), config,
                             out_dir / LAST_CHECKPOINT)
    group = setup_process_group(config)
    try:
        return _train(Path(data_dir), Path(pairs_path) if pairs_path else None, scores_path, out_dir, config, saved,
                      group, progress, initial, init_from, dataset)
    finally:
        if group.world_size > 1 and dist.is_initialized():
            dist.destroy_process_group()


@dataclass
class TrainingData:
    """What a run trains on: the episodes, its preference pairs, the split, and cvae-discrete's classes."""

    dataset: EpisodeDataset
    pairs: PreferencePairs | None
    split: DatasetSplit
    style_class: np.ndarray | None
    score_thresholds: tuple[float, float] | None


def load_training_data(data_dir: Path, pairs_path: Path | None, scores_path: Path | None, config: StageConfig,
                        saved: dict | None, dataset: EpisodeDataset | None = None) -> TrainingData:
    """Read and check the data (the episodes unless given, read from data_dir); a resumed run must find
    the validation episodes its checkpoint names."""
    if dataset is None:
        dataset = load_episode_dataset(data_dir)
    if dataset.chunk_size != config.chunk_size:
        raise ConfigError(f"field 'chunk_size' is {config.chunk_size} but {data_dir / 'manifest.json'} has "
                          f"{dataset.chunk_size} future steps in target_spec")
    pairs = None
    if config.needs_pairs:
        if pairs_path is None:
            raise DatasetError(f"variant {config.variant!r} needs --pairs (the pairs.parquet of `stage-sumo score`)")
        pairs = load_pairs(pairs_path, dataset, include_ties=config.include_tie_pairs)
    split = split_dataset(dataset, config.val_fraction, config.seed, pairs)
    if saved is not None and saved["training_state"]["val_episodes"] != split.val_episodes:
        raise DatasetError(f"{data_dir}: not the dataset the checkpoint was trained on (the validation episodes "
                           "differ); resume with the same data")
    style_class = score_thresholds = None
    if config.uses_discrete_style:
        scores = load_sample_scores(scores_path, dataset)
        score_thresholds = style_class_thresholds(scores[split.train_samples])
        style_class = style_classes(scores, score_thresholds)
    return TrainingData(dataset, pairs, split, style_class, score_thresholds)


def _train(data_dir: Path, pairs_path: Path | None, scores_path: Path | None, out_dir: Path, config: StageConfig,
           saved: dict | None, group: ProcessGroup, progress: bool, initial: dict | None = None,
           init_from: str | Path | None = None, preloaded: EpisodeDataset | None = None) -> TrainResult:
    torch.manual_seed(config.seed)
    device = group.device

    # --- data: episodes, pairs, split, per-sample style classes, normalisation (training split only)
    data = load_training_data(data_dir, pairs_path, scores_path, config, saved, preloaded)
    dataset, pairs, split, style_class = data.dataset, data.pairs, data.split, data.style_class
    train_arrays = dataset.gather(split.train_samples, images=False)
    normalizer = Normalizer.fit(train_arrays["observation"], dataset.observation_spec, train_arrays["trajectory"],
                                train_arrays["trajectory_valid"], config.min_std,
                                controls=train_arrays["controls"] if config.standardises_controls else None)
    del train_arrays
    grown: dict[str, tuple[int, int]] = {}
    if saved is not None:
        normalizer = Normalizer.from_state_dict(saved["normalization"])
    elif initial is not None:
        grown = _check_initial(initial, config, dataset.observation_spec, init_from)
        fitted, normalizer = normalizer, Normalizer.from_state_dict(initial["normalization"])  # the weights' scaling
        if grown:
            normalizer = widened_normalizer(normalizer, fitted, grown)
    normalizer.to(device)

    # --- model, optimiser, schedule (restored exactly when resuming)
    model = StagePolicyModel(config, dataset.observation_spec).to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, learning_rate_factor(config))
    start_step, best_val_loss = 0, float("inf")
    if initial is not None:
        state = initial["model_state"]
        model.load_state_dict(widened_state(state, model, grown) if grown else state)
    if saved is not None:
        start_step, best_val_loss = restore_training(saved, model, optimizer, scheduler, device)
    trained_model = model
    if group.world_size > 1:
        trained_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    sampler = BatchSampler(dataset, split.train_samples, split.train_pairs, config.batch_size,
                           config.pairs_per_batch(pairs is not None), config.latent_dim, config.seed,
                           group.rank, group.world_size,
                           sample_weights=sample_weights(dataset, split.train_samples, config.correction_weight,
                                                         config.correction_threshold, config.onset_weight,
                                                         config.onset_threshold, config.onset_window_steps,
                                                         config.brake_correction_weight, config.give_way_weight,
                                                         config.give_way_distance_m, config.give_way_arrival_s))

    # style_condition "episode": the decoder's style input, one value per episode, refreshed from the
    # current encoder every style_refresh_interval steps (restored on resume, so a resumed run is the same)
    sample_episode = torch.from_numpy(dataset.sample_episode()).to(device)
    episode_style: torch.Tensor | None = None
    if config.conditions_on_episode_style and saved is not None and "episode_style" in saved["training_state"]:
        episode_style = saved["training_state"]["episode_style"].to(device)

    def refreshed_episode_style() -> torch.Tensor:
        values = episode_style_values(model, normalizer, dataset, split.train_samples, config.style_episode_samples,
                                      device)
        return torch.from_numpy(np.nan_to_num(values)).float().to(device)

    metrics_path = out_dir / METRICS_FILE
    if group.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        if saved is None:
            for name in (BEST_CHECKPOINT, LAST_CHECKPOINT):
                (out_dir / name).unlink(missing_ok=True)
            for stale in (out_dir / SNAPSHOT_DIR).glob("step_*.pt"):
                stale.unlink()
        _restart_metrics(metrics_path, start_step if saved is not None else None)

    def write_metrics(record: dict[str, Any]) -> None:
        with metrics_path.open("a") as stream:
            stream.write(json.dumps(record) + "\n")

    provenance = {
        "train_episodes": split.train_episodes,
        "val_episodes": split.val_episodes,
        "data_dir": str(data_dir),
        "pairs_path": str(pairs_path) if pairs_path else None,
        "scores_path": str(scores_path) if style_class is not None else None,
        "world_size": group.world_size,
        "init_from": str(init_from) if init_from is not None else
        (saved["training_state"].get("init_from") if saved is not None else None),
        "inherited_episodes": inherited_episodes(initial, split) if initial is not None else
        (list(saved["training_state"].get("inherited_episodes", [])) if saved is not None else []),
    }

    def run_state() -> dict[str, Any]:
        return {**provenance, **({"episode_style": episode_style.cpu()} if episode_style is not None else {})}

    def checkpoint_payload(step: int, val_metrics: dict[str, Any]) -> dict[str, Any]:
        calibration = style_calibration(model, normalizer, dataset, split.train_samples, config,
                                        data.score_thresholds, device)
        return training_payload(config=config, observation_spec=dataset.observation_spec, normalizer=normalizer,
                                style_calibration=calibration, model=model, optimizer=optimizer, scheduler=scheduler,
                                step=step, best_val_loss=best_val_loss, device=device, provenance=run_state(),
                                metrics=val_metrics)

    # --- the loop
    val_metrics: dict[str, Any] = {}
    bar = tqdm(total=config.max_steps, initial=start_step, desc=f"train {config.variant}", unit="step",
               disable=not (progress and group.is_main), dynamic_ncols=True)
    model.train()
    window_seconds, window_samples = 0.0, 0  # time spent in training steps only (not eval, not saving)
    for step in range(start_step, config.max_steps):
        step_start = time.perf_counter()
        plan = sampler.plan(step)
        batch = batch_tensors(dataset, plan.samples, device, style_class)
        condition = None
        if config.conditions_on_episode_style:
            if episode_style is None or step % config.style_refresh_interval == 0:
                episode_style = refreshed_episode_style()
            condition = episode_style[sample_episode[torch.from_numpy(plan.samples).to(device)]]
        terms = forward_and_loss(trained_model, normalizer, batch, plan, config, condition)
        optimizer.zero_grad(set_to_none=True)
        # Each term is this process's share of the global mean; DDP averages gradients over
        # processes, so scaling by the process count makes the update that of the global mean.
        (terms.total * group.world_size).backward()
        if config.grad_clip_norm > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip_norm)
        optimizer.step()
        scheduler.step()
        done = step + 1
        window_seconds += time.perf_counter() - step_start
        window_samples += plan.global_samples
        bar.update(1)

        if done % config.log_interval == 0 or done == config.max_steps:
            values = terms.as_vector()
            if group.world_size > 1:
                dist.all_reduce(values)
            record = {"split": "train", "step": done, **dict(zip(LossTerms.NAMES, values.tolist())),
                      "lr": scheduler.get_last_lr()[0], "samples_per_s": window_samples / max(window_seconds, 1e-9)}
            window_seconds, window_samples = 0.0, 0
            if not config.needs_pairs:
                record["pref_loss"] = record["pref_accuracy"] = None
            if not config.uses_latent:
                record["kl"] = None
            if group.is_main:
                write_metrics(record)
                bar.set_postfix(loss=f"{record['loss']:.3f}", mae=f"{record['mae']:.3f}")
        if group.is_main and (done % config.eval_interval == 0 or done == config.max_steps):
            val_metrics = {"step": done, **evaluate(model, normalizer, dataset, split, config, style_class, device)}
            write_metrics(val_metrics)
            improved = val_metrics["loss"] < best_val_loss
            if improved:
                best_val_loss = val_metrics["loss"]
            payload = checkpoint_payload(done, val_metrics)
            save_checkpoint(out_dir / LAST_CHECKPOINT, payload)
            if improved:
                save_checkpoint(out_dir / BEST_CHECKPOINT, payload)
            if config.keep_snapshots:
                save_checkpoint(out_dir / SNAPSHOT_DIR / f"step_{done:06d}.pt", snapshot_payload(payload))
    bar.close()
    if group.world_size > 1:
        dist.barrier()
    return TrainResult(out_dir, max(config.max_steps, start_step), best_val_loss, val_metrics)
