"""The trainer's configuration: one dataclass, its presets, and YAML loading.

Every field is documented where it is declared and validated in `__post_init__`, so a bad
value fails when the config is built, naming the field, not deep inside the train loop.
Presets (`tiny`, `cpu`, `paper`) are plain dictionaries of overrides on the defaults; a
YAML file may start from one with `preset: NAME` and override any field.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from training.errors import ConfigError

#: The method and the paper's baselines, all trained by the same code path.
#: stage: style value + VAE latent; bc: no action-modality token; cvae: VAE latent only;
#: cvae-discrete: VAE latent + a 3-class style from score terciles; bc-pref: style value only.
#: gail: BC's network (no modality token) trained adversarially online in the simulator by
#: `stage-sumo gail` (stage_sumo/gail/), not by `stage-sumo train`, which reads files only.
VARIANTS = ("stage", "bc", "cvae", "cvae-discrete", "bc-pref", "gail")
OFFLINE_VARIANTS = ("stage", "bc", "cvae", "cvae-discrete", "bc-pref")
"""The variants `stage-sumo train` trains from a dataset."""
IMAGE_ENCODERS = ("small_cnn", "resnet18")
#: Learning-rate schedules after the warm-up (StageConfig.lr_schedule).
LR_SCHEDULES = ("constant", "cosine")


@dataclass
class StageConfig:
    """Everything that shapes a training run. Defaults are the `cpu` preset.

    Model
    -----
    variant: which model of the paper's comparison to train (see `VARIANTS`).
    hidden_dim: width of every token and of the transformer (paper: 512).
    feedforward_dim: width of the transformer feed-forward layers (paper: 3200).
    num_heads: attention heads; must divide hidden_dim (paper: 8).
    num_encoder_layers / num_decoder_layers: transformer depth (paper: 4 / 1).
    dropout: dropout inside the transformer layers (paper: 0.1).
    image_encoder: "small_cnn" (a few strided convolutions, fast on a CPU) or "resnet18"
        (ResNet-18-sized, written with torch.nn, GroupNorm instead of BatchNorm so a DDP
        shard computes exactly what one process does on the same global batch).
    image_channels: channel widths of the small CNN's stride-2 stages.
    bev_token_grid: the BEV feature map is pooled to a G x G grid: G*G encoder tokens.
    latent_dim: size of the VAE latent z (paper: 32).
    modality_hidden_dim / modality_layers: the MLP of the action-modality encoder.
    chunk_size: future trajectory points predicted (paper: 10 = 1 s); must equal the
        dataset's `target_spec` length. It is also the length of the control window
        (steer/throttle/brake at t..t+chunk_size-1) the modality encoder reads.
    hide_ego_motion: the policy's observation tokens do not see the ego's own motion: the ego
        vector's accel_mps2 and yaw_rate_radps and the ego's past in the history (its "now" stays).
        They reveal the previous action, and a policy that reads them copies it instead of reacting
        (the copycat / inertia problem of imitation from histories: Codevilla et al. 2019, Wen et al.
        2020; ChauffeurNet drops the past motion out for the same reason). Measured on the round-5
        model: on a right-turn approach where the expert brakes, zeroing the accel input alone turns
        its brake 0.57 into throttle 0.14, i.e. it brakes because it is already braking. Applied in
        training and at inference (the checkpoint's config); the style encoder still reads them.
        Free for `--init-from` (same weights, other inputs).

    Loss (L = L_mae + pref_weight * L_pref + kl_weight * L_kl)
    ----
    pref_weight: lambda_1, weight of the preference loss (cvae-discrete: of the tercile
        cross-entropy that trains its discrete style encoder).
    kl_weight: lambda_2, weight of the KL term (ACT's value, 10, as the reference).
    include_tie_pairs: train on tie pairs (label 0.5) too, as a soft target; off by default.

    Optimisation
    ------------
    batch_size: samples per optimiser step over all processes (the global batch).
    pair_fraction: share of the batch that is the two samples of preference pairs; the
        rest are extra random samples for the imitation loss. Variants without a learnt
        style draw random samples only.
    correction_weight, correction_threshold: the random samples draw a DAgger *correction*
        (a row a trained policy drove whose expert label differs from what the policy did by more
        than correction_threshold in any control, `EpisodeDataset.label_disagreement`)
        correction_weight times as often as any other row. These are the states where the policy
        was wrong, e.g. the expert brakes 1.0 where the policy kept 0.2; 1 (the default) draws
        every row alike, as before.
    onset_weight, onset_threshold, onset_window_steps: the random samples draw an *onset* row (the
        expert's label differs from its own label onset_window_steps rows earlier in the episode by
        more than onset_threshold in any control: a braking, a release, a lane change starting)
        onset_weight times as often (multiplied with the correction weight). A policy that reads its
        own motion learns to continue what it was doing; these are the rows where continuing is wrong
        (Wen et al. 2021 weight such change points). 1 (the default) draws every row alike.
    brake_correction_weight: the random samples draw a DAgger *brake correction* (the shadow expert
        braked harder than the policy did by more than correction_threshold, `EpisodeDataset.brake_shortfall`)
        brake_correction_weight times as often (multiplied with the other weights). They are the states
        where the policy should have braked and did not, before a turn with priority traffic coming or
        behind a slow leader: ~1.4 % of a DAgger-aggregated dataset, 9 % of its corrections, and a model
        that copies its own motion predicts the executed throttle there (scripts/measure_junction_corrections.py).
        1 (the default) draws them like any other row.
    give_way_weight, give_way_distance_m, give_way_arrival_s: the random samples draw a *give-way stop*
        (the expert brakes more than correction_threshold with a give-way conflict area 0-give_way_distance_m
        ahead and a vehicle it must give way to under give_way_arrival_s away; `data.give_way_stops`)
        give_way_weight times as often (multiplied with the other weights): the fixed left turn's failures
        are policies that creep in where their teacher brakes there, a state of ~0.8 % of the rows. Needs
        the junction features of observation spec 5. 1 (the default) draws them like any other row.
    learning_rate, weight_decay: AdamW (paper: 5e-5, 1e-4).
    warmup_steps: linear learning-rate warm-up, then as `lr_schedule` says.
    lr_schedule: "constant" (default, as the reference: a schedule that does not depend on
        max_steps lets `--resume --max-steps` extend a run without changing the steps already
        taken) or "cosine": after the warm-up, a half cosine from learning_rate down to
        final_lr_fraction * learning_rate at max_steps. A small CPU budget stops long before a
        constant rate has settled; the decay lets the last steps fit finely (the snapshots of a
        constant run wander by a few points of closed-loop score). It is tied to max_steps:
        extending a cosine run with `--resume --max-steps` stretches the rest of the curve.
    final_lr_fraction: the cosine schedule's last factor, in [0, 1].
    grad_clip_norm: clip the gradient norm to this (0 = no clipping).
    max_steps: optimiser steps of the run.

    Data
    ----
    val_fraction: share of episodes held out for validation (episode-level split).
    min_std: lower bound of a normalisation standard deviation, so constant features
        (e.g. a speed limit that never changes) are not blown up.
    normalize_controls: learn steer/throttle/brake standardised per channel (mean/std of the
        training split, std floored at min_std = 1e-2, as the STAGE authors' code), so a
        lane-keeping steer of ~0.01 is as visible to the loss as a throttle of ~0.3; the
        decoder's control head is then linear and inference un-standardises and clips. False:
        the decoder emits them in their ranges (tanh, sigmoid; checkpoints before this field,
        and always for `gail`, whose PPO actor squashes the head: `StageConfig.standardises_controls`).

    Bookkeeping
    -----------
    log_interval: steps between training lines in metrics.jsonl.
    eval_interval: steps between validation passes (and best/last checkpoints).
    keep_snapshots: also keep every validation pass's weights as snapshots/step_NNNNNN.pt, the
        candidates of closed-loop model selection (`stage-sumo select`); best.pt is by validation
        loss until `select` replaces it.
    eval_max_samples / eval_max_pairs: cap on the validation samples / pairs evaluated.
    calibration_max_samples: training samples whose style values give a "sample" calibration (an "episode"
        one takes up to style_episode_samples rows of every training episode, `train.episode_style_values`).
    calibration_percentiles: the raw style values at these percentiles map to -1 and +1.
    style_condition: what style value the decoder is conditioned on in training. "episode" (default):
        the mean of the style encoder's V(x, a) over the sample's episode (`train.episode_style_values`,
        refreshed every style_refresh_interval steps from up to style_episode_samples rows per episode,
        not differentiated: V then learns from the preference pairs alone). "sample": V(x, a) of the sample
        itself, as the paper writes it. Why: V(x, a) reads the action it is asked to reproduce, so a
        per-sample V tells the decoder whether this row brakes; measured on the bundled model at the left
        turn (junction within 30 m, a priority car under 4 s away), its brake prediction correlates 0.78
        with the expert's label given the row's own V and 0.10 given the driver's style, the input it gets
        at inference: it never learnt to read the oncoming car. An episode's mean is what the user's knob
        stands for (a driver's style, `calibration_unit` "episode"), and it cannot say which row brakes.
    style_refresh_interval / style_episode_samples: see style_condition ("episode" only).
    calibration_unit: "episode" (default): percentiles of the per-episode mean style value, so
        -1 / +1 are the most conservative / aggressive recorded *drivers* and 0 a typical one;
        "sample": percentiles over single samples (the extremes are then moments, e.g. waiting
        at a junction, and a policy held at -1 behaves like a car that waits everywhere).
    seed: seeds the split, the batch sampling, the latent noise and torch.
    device: "auto" (cuda if available), "cpu", "cuda" or "cuda:N".
    num_threads: torch CPU threads (0 = torch's default; under DDP, cores / processes).
    """

    variant: str = "stage"
    hidden_dim: int = 128
    feedforward_dim: int = 512
    num_heads: int = 4
    num_encoder_layers: int = 2
    num_decoder_layers: int = 1
    dropout: float = 0.1
    image_encoder: str = "small_cnn"
    image_channels: tuple[int, ...] = (16, 32, 64)
    bev_token_grid: int = 4
    latent_dim: int = 16
    modality_hidden_dim: int = 256
    modality_layers: int = 2
    chunk_size: int = 10
    hide_ego_motion: bool = False

    pref_weight: float = 1.0
    kl_weight: float = 10.0
    include_tie_pairs: bool = False

    batch_size: int = 64
    pair_fraction: float = 0.5
    correction_weight: float = 1.0
    correction_threshold: float = 0.3
    onset_weight: float = 1.0
    onset_threshold: float = 0.2
    onset_window_steps: int = 5
    brake_correction_weight: float = 1.0
    give_way_weight: float = 1.0
    give_way_distance_m: float = 8.0
    give_way_arrival_s: float = 3.0
    learning_rate: float = 5e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 200
    lr_schedule: str = "constant"
    final_lr_fraction: float = 0.1
    grad_clip_norm: float = 1.0
    max_steps: int = 8000

    val_fraction: float = 0.1
    min_std: float = 1e-2
    normalize_controls: bool = True

    log_interval: int = 50
    eval_interval: int = 500
    keep_snapshots: bool = True
    eval_max_samples: int = 2048
    eval_max_pairs: int = 4096
    calibration_max_samples: int = 20000
    calibration_percentiles: tuple[float, float] = (5.0, 95.0)
    calibration_unit: str = "episode"
    style_condition: str = "episode"
    style_refresh_interval: int = 100
    style_episode_samples: int = 64
    seed: int = 0
    device: str = "auto"
    num_threads: int = 0

    def __post_init__(self) -> None:
        self.image_channels = tuple(self.image_channels)
        self.calibration_percentiles = tuple(self.calibration_percentiles)
        _check(self.calibration_unit in ("episode", "sample"), "calibration_unit",
               f"must be 'episode' or 'sample', got {self.calibration_unit!r}")
        _check(self.style_condition in ("episode", "sample"), "style_condition",
               f"must be 'episode' or 'sample', got {self.style_condition!r}")
        for name in ("style_refresh_interval", "style_episode_samples"):
            value = getattr(self, name)
            _check(isinstance(value, int) and not isinstance(value, bool) and value >= 1, name,
                   f"must be an integer >= 1, got {value!r}")
        _check(self.variant in VARIANTS, "variant", f"must be one of {', '.join(VARIANTS)}, got {self.variant!r}")
        _check(self.image_encoder in IMAGE_ENCODERS, "image_encoder",
               f"must be one of {', '.join(IMAGE_ENCODERS)}, got {self.image_encoder!r}")
        for name in ("hidden_dim", "feedforward_dim", "num_heads", "num_encoder_layers", "num_decoder_layers",
                     "bev_token_grid", "latent_dim", "modality_hidden_dim", "modality_layers", "chunk_size",
                     "max_steps", "log_interval", "eval_interval", "eval_max_samples", "eval_max_pairs",
                     "calibration_max_samples"):
            value = getattr(self, name)
            _check(isinstance(value, int) and not isinstance(value, bool) and value >= 1, name,
                   f"must be a positive integer, got {value!r}")
        for name in ("warmup_steps", "seed", "num_threads"):
            value = getattr(self, name)
            _check(isinstance(value, int) and not isinstance(value, bool) and value >= 0, name,
                   f"must be a non-negative integer, got {value!r}")
        _check(isinstance(self.batch_size, int) and self.batch_size >= 2, "batch_size",
               f"must be an integer >= 2, got {self.batch_size!r}")
        _check(self.hidden_dim % self.num_heads == 0, "num_heads",
               f"must divide hidden_dim ({self.hidden_dim}), got {self.num_heads}")
        _check(len(self.image_channels) >= 1 and all(isinstance(c, int) and c >= 1 for c in self.image_channels),
               "image_channels", f"must be a non-empty list of positive integers, got {list(self.image_channels)!r}")
        _check(0.0 <= self.dropout < 1.0, "dropout", f"must be in [0, 1), got {self.dropout!r}")
        _check(0.0 < self.pair_fraction <= 1.0, "pair_fraction", f"must be in (0, 1], got {self.pair_fraction!r}")
        _check(isinstance(self.correction_weight, (int, float)) and math.isfinite(self.correction_weight)
               and self.correction_weight >= 1.0, "correction_weight",
               f"must be a number >= 1, got {self.correction_weight!r}")
        _check(isinstance(self.brake_correction_weight, (int, float)) and math.isfinite(self.brake_correction_weight)
               and self.brake_correction_weight >= 1.0, "brake_correction_weight",
               f"must be a number >= 1, got {self.brake_correction_weight!r}")
        _check(isinstance(self.give_way_weight, (int, float)) and math.isfinite(self.give_way_weight)
               and self.give_way_weight >= 1.0, "give_way_weight", f"must be a number >= 1, got {self.give_way_weight!r}")
        _check(isinstance(self.give_way_distance_m, (int, float)) and math.isfinite(self.give_way_distance_m)
               and self.give_way_distance_m > 0, "give_way_distance_m", f"must be a number > 0, got {self.give_way_distance_m!r}")
        _check(isinstance(self.give_way_arrival_s, (int, float)) and math.isfinite(self.give_way_arrival_s)
               and self.give_way_arrival_s > 0, "give_way_arrival_s", f"must be a number > 0, got {self.give_way_arrival_s!r}")
        _check(isinstance(self.correction_threshold, (int, float)) and 0.0 <= self.correction_threshold < 2.0,
               "correction_threshold", f"must be in [0, 2), got {self.correction_threshold!r}")
        _check(isinstance(self.onset_weight, (int, float)) and math.isfinite(self.onset_weight)
               and self.onset_weight >= 1.0, "onset_weight", f"must be a number >= 1, got {self.onset_weight!r}")
        _check(isinstance(self.onset_threshold, (int, float)) and 0.0 <= self.onset_threshold < 2.0,
               "onset_threshold", f"must be in [0, 2), got {self.onset_threshold!r}")
        _check(isinstance(self.onset_window_steps, int) and not isinstance(self.onset_window_steps, bool)
               and self.onset_window_steps >= 1, "onset_window_steps",
               f"must be an integer >= 1, got {self.onset_window_steps!r}")
        _check(0.0 < self.val_fraction < 1.0, "val_fraction", f"must be in (0, 1), got {self.val_fraction!r}")
        for name in ("pref_weight", "kl_weight", "weight_decay", "grad_clip_norm"):
            value = getattr(self, name)
            _check(isinstance(value, (int, float)) and value >= 0, name, f"must be a number >= 0, got {value!r}")
        _check(isinstance(self.learning_rate, (int, float)) and self.learning_rate > 0, "learning_rate",
               f"must be a number > 0, got {self.learning_rate!r}")
        _check(self.min_std > 0, "min_std", f"must be > 0, got {self.min_std!r}")
        low_high = self.calibration_percentiles
        _check(len(low_high) == 2 and 0.0 <= low_high[0] < low_high[1] <= 100.0, "calibration_percentiles",
               f"must be [low, high] with 0 <= low < high <= 100, got {list(low_high)!r}")
        _check(self.device in ("auto", "cpu", "cuda") or str(self.device).startswith("cuda:"), "device",
               f"must be auto, cpu, cuda or cuda:N, got {self.device!r}")
        _check(isinstance(self.include_tie_pairs, bool), "include_tie_pairs",
               f"must be true or false, got {self.include_tie_pairs!r}")
        _check(self.lr_schedule in LR_SCHEDULES, "lr_schedule",
               f"must be one of {', '.join(LR_SCHEDULES)}, got {self.lr_schedule!r}")
        _check(isinstance(self.final_lr_fraction, (int, float)) and not isinstance(self.final_lr_fraction, bool)
               and 0.0 <= self.final_lr_fraction <= 1.0, "final_lr_fraction",
               f"must be a number in [0, 1], got {self.final_lr_fraction!r}")
        _check(isinstance(self.hide_ego_motion, bool), "hide_ego_motion",
               f"must be true or false, got {self.hide_ego_motion!r}")

    # --- what the variant has: derived from `variant`, not fields (never in to_dict or a checkpoint's config)
    @property
    def uses_style_value(self) -> bool:
        """A continuous style value V(x, a) learnt from preference pairs (stage, bc-pref)."""
        return self.variant in ("stage", "bc-pref")

    @property
    def uses_discrete_style(self) -> bool:
        """A 3-class style (conservative / normal / aggressive) from score terciles (cvae-discrete)."""
        return self.variant == "cvae-discrete"

    @property
    def uses_latent(self) -> bool:
        """A VAE latent z with a KL term to N(0, I) (stage, cvae, cvae-discrete)."""
        return self.variant in ("stage", "cvae", "cvae-discrete")

    @property
    def uses_modality(self) -> bool:
        """Whether the action-modality module (and its encoder token) exists at all (not bc, gail)."""
        return self.variant not in ("bc", "gail")

    @property
    def conditions_on_episode_style(self) -> bool:
        """Whether training gives the decoder the episode's mean style value (`style_condition`)."""
        return self.uses_style_value and self.style_condition == "episode"

    @property
    def needs_pairs(self) -> bool:
        """Whose style is learnt from preference pairs (or, cvae-discrete, the scores beside them)."""
        return self.uses_style_value or self.uses_discrete_style

    @property
    def standardises_controls(self) -> bool:
        """Whether the control head is linear in standardised units (`normalize_controls`). GAIL's actor
        is PPO over the squashed head (training.adversarial), so `gail` keeps bounded controls always."""
        return bool(self.normalize_controls) and self.variant in OFFLINE_VARIANTS

    def pairs_per_batch(self, have_pairs: bool = True) -> int:
        """Preference pairs in one global batch (both samples of each are in the same forward pass)."""
        if not have_pairs or not self.needs_pairs:
            return 0
        return max(1, int(round(self.batch_size * self.pair_fraction / 2)))

    def to_dict(self) -> dict[str, Any]:
        """Plain types only (lists, not tuples), for YAML and the checkpoint."""
        out = dataclasses.asdict(self)
        out["image_channels"] = list(self.image_channels)
        out["calibration_percentiles"] = list(self.calibration_percentiles)
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any], source: str = "config") -> "StageConfig":
        """Build from a mapping; an unknown key is an error naming it (a typo must not be ignored)."""
        known = {f.name for f in dataclasses.fields(cls)}
        for key in values:
            if key not in known:
                raise ConfigError(f"{source}: unknown config field {key!r} (known fields: see training/README.md)")
        try:
            return cls(**values)
        except ConfigError as err:
            raise ConfigError(f"{source}: {err}") from None
        except TypeError as err:  # e.g. a list where a number was expected
            raise ConfigError(f"{source}: {err}") from None

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "StageConfig":
        """One of PRESETS, with optional field overrides."""
        if name not in PRESETS:
            raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)} or give a .yaml file")
        return cls.from_dict({**PRESETS[name], **overrides}, source=f"preset {name}")


def _check(ok: bool, name: str, message: str) -> None:
    if not ok:
        raise ConfigError(f"field {name!r} {message}")


#: Overrides on the defaults (which are the `cpu` preset).
PRESETS: dict[str, dict[str, Any]] = {
    # Seconds per run: for tests. No dropout, so a 2-process DDP run equals one process.
    "tiny": dict(
        hidden_dim=32, feedforward_dim=64, num_heads=2, num_encoder_layers=1, num_decoder_layers=1,
        dropout=0.0, image_channels=(8, 16), bev_token_grid=2, latent_dim=4, modality_hidden_dim=32,
        modality_layers=2, batch_size=16, learning_rate=1e-3, warmup_steps=0, max_steps=20,
        log_interval=5, eval_interval=10, eval_max_samples=256, eval_max_pairs=256,
        calibration_max_samples=2000,
    ),
    # The defaults: a small model that trains on a 2-core CPU in about 20 minutes.
    "cpu": dict(),
    # As the reference implementation (ACT-style DETR policy with a ResNet-18 image encoder).
    "paper": dict(
        hidden_dim=512, feedforward_dim=3200, num_heads=8, num_encoder_layers=4, num_decoder_layers=1,
        dropout=0.1, image_encoder="resnet18", bev_token_grid=2, latent_dim=32, modality_hidden_dim=512,
        modality_layers=2, chunk_size=10, batch_size=1024, learning_rate=5e-5, weight_decay=1e-4,
        warmup_steps=0, max_steps=50000, log_interval=50, eval_interval=1000,
    ),
}


def load_config(spec: str | Path | None) -> StageConfig:
    """A preset name (`tiny`, `cpu`, `paper`) or a YAML file; None means `cpu`.

    A YAML file is a mapping of fields; an optional `preset: NAME` key picks the base.
    """
    if spec is None:
        return StageConfig.preset("cpu")
    text = str(spec)
    if text in PRESETS:
        return StageConfig.preset(text)
    path = Path(text)
    if path.suffix.lower() not in (".yaml", ".yml"):
        raise ConfigError(f"--config {text!r}: not a preset ({', '.join(PRESETS)}) nor a .yaml file")
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        values = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        first = str(err).splitlines()[0] if str(err) else "invalid YAML"
        raise ConfigError(f"{path}: not valid YAML ({first})") from None
    if not isinstance(values, dict):
        raise ConfigError(f"{path}: must be a mapping of config fields, got {type(values).__name__}")
    base = values.pop("preset", "cpu")
    if base not in PRESETS:
        raise ConfigError(f"{path}: field 'preset' must be one of {', '.join(PRESETS)}, got {base!r}")
    return StageConfig.from_dict({**PRESETS[base], **values}, source=str(path))
