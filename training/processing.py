"""Normalisation of observations and trajectories, kept apart from the model.

The statistics (per element mean and standard deviation of every vector observation and of
the target trajectory) are computed on the training split only and travel in the checkpoint,
so the policy normalises a live observation exactly as it normalised the training data.
The BEV raster is uint8 in {0, 255}: it is only scaled to [0, 1]; it needs no statistics.
Controls (steer, throttle, brake) are standardised per channel when the config asks for it
(`normalize_controls`): raw steer while keeping a lane is ~0.01, so an unscaled L1 loss barely
sees it. Their statistics travel in the checkpoint beside the others (`"controls"`); older
checkpoints have none and their decoder emits bounded controls.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
import torch

from training.errors import CheckpointError

BEV_SCALE = 1.0 / 255.0


def is_image_feature(spec_entry: Mapping) -> bool:
    """An image observation: 3-D ([C, H, W]) uint8 raster, e.g. the BEV."""
    return spec_entry.get("dtype") == "uint8" and len(spec_entry["shape"]) == 3


def element_names(entry: Mapping) -> list[str]:
    """The element names a vector's description lists after its colon ("ego state: a, b, c (...)"), or the
    channel names an image's lists ("...; channels ['a', 'b']; ..."); the spec names its elements only there."""
    text = str(entry.get("description", ""))
    if is_image_feature(entry):
        listed = text.split("channels [", 1)[-1].split("]", 1)[0] if "channels [" in text else ""
        return [name.strip(" '\"") for name in listed.split(",") if name.strip(" '\"")]
    text = text.split(":", 1)[-1].split("(", 1)[0]
    return [name.strip() for name in text.split(",") if name.strip()]


class Normalizer:
    """Per-element standardisation of vector observations and of the trajectory (ego frame, metres)."""

    def __init__(self, observation_stats: dict[str, tuple[torch.Tensor, torch.Tensor]],
                 trajectory_stats: tuple[torch.Tensor, torch.Tensor], image_features: tuple[str, ...],
                 control_stats: tuple[torch.Tensor, torch.Tensor] | None = None):
        self.observation_stats = {name: (mean.float(), std.float()) for name, (mean, std) in observation_stats.items()}
        self.trajectory_mean, self.trajectory_std = (t.float() for t in trajectory_stats)
        self.image_features = tuple(image_features)
        self.control_mean, self.control_std = (None, None) if control_stats is None else \
            (control_stats[0].float(), control_stats[1].float())

    @property
    def normalizes_controls(self) -> bool:
        return self.control_mean is not None

    @classmethod
    def fit(cls, observations: Mapping[str, np.ndarray], observation_spec: Mapping[str, Mapping],
            trajectory: np.ndarray, trajectory_valid: np.ndarray, min_std: float,
            controls: np.ndarray | None = None) -> "Normalizer":
        """Statistics over the given (training) samples; trajectory points past an episode end are skipped.

        `controls` [N, 3] (steer, throttle, brake): per-channel statistics when given.
        """
        stats = {}
        images = []
        for name, entry in observation_spec.items():
            if is_image_feature(entry):
                images.append(name)
                continue
            values = observations[name].astype(np.float64)
            stats[name] = _mean_std(values, min_std)
        steps = trajectory.shape[1]
        real = (np.arange(steps)[None, :] < trajectory_valid[:, None]).astype(np.float64)  # [N, T]
        weight = real[:, :, None]
        count = np.maximum(weight.sum(axis=0), 1.0)
        mean = (trajectory * weight).sum(axis=0) / count
        var = (((trajectory - mean) ** 2) * weight).sum(axis=0) / count
        std = np.maximum(np.sqrt(var), min_std)
        control_stats = None if controls is None else _mean_std(np.asarray(controls, dtype=np.float64), min_std)
        return cls(stats, (torch.from_numpy(mean), torch.from_numpy(std)), tuple(images), control_stats)

    def to(self, device: torch.device | str) -> "Normalizer":
        self.observation_stats = {n: (m.to(device), s.to(device)) for n, (m, s) in self.observation_stats.items()}
        self.trajectory_mean = self.trajectory_mean.to(device)
        self.trajectory_std = self.trajectory_std.to(device)
        if self.normalizes_controls:
            self.control_mean, self.control_std = self.control_mean.to(device), self.control_std.to(device)
        return self

    def normalize_observation(self, observation: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Raw observation tensors ([B, *shape]) -> the model's inputs (float32).

        Only the features given are normalised (GAIL's discriminator reads the vectors alone);
        the model itself fails on a missing one, and the inference API checks inputs first.
        """
        out = {}
        for name in self.image_features:
            if name in observation:
                out[name] = observation[name].float() * BEV_SCALE
        for name, (mean, std) in self.observation_stats.items():
            if name in observation:
                out[name] = (observation[name].float() - mean) / std
        return out

    def normalize_trajectory(self, trajectory: torch.Tensor) -> torch.Tensor:
        return (trajectory - self.trajectory_mean) / self.trajectory_std

    def denormalize_trajectory(self, trajectory: torch.Tensor) -> torch.Tensor:
        return trajectory * self.trajectory_std + self.trajectory_mean

    def normalize_controls(self, controls: torch.Tensor) -> torch.Tensor:
        """Raw controls [..., 3] -> the model's units (unchanged when the controls are not normalised)."""
        if not self.normalizes_controls:
            return controls
        return (controls - self.control_mean) / self.control_std

    def denormalize_controls(self, controls: torch.Tensor) -> torch.Tensor:
        if not self.normalizes_controls:
            return controls
        return controls * self.control_std + self.control_mean

    def state_dict(self) -> dict:
        """Tensors and plain types only (loadable with torch.load(weights_only=True))."""
        state = {
            "observation": {n: {"mean": m.cpu(), "std": s.cpu()} for n, (m, s) in self.observation_stats.items()},
            "trajectory": {"mean": self.trajectory_mean.cpu(), "std": self.trajectory_std.cpu()},
            "image_features": list(self.image_features),
        }
        if self.normalizes_controls:
            state["controls"] = {"mean": self.control_mean.cpu(), "std": self.control_std.cpu(),
                                 "channels": ["steer", "throttle", "brake"]}
        return state

    @classmethod
    def from_state_dict(cls, state: Mapping) -> "Normalizer":
        try:
            obs = {n: (v["mean"], v["std"]) for n, v in state["observation"].items()}
            traj = (state["trajectory"]["mean"], state["trajectory"]["std"])
            controls = (state["controls"]["mean"], state["controls"]["std"]) if "controls" in state else None
            return cls(obs, traj, tuple(state["image_features"]), controls)
        except (KeyError, TypeError, AttributeError) as err:
            raise CheckpointError(f"normalisation statistics are incomplete ({err})") from None


def _mean_std(values: np.ndarray, min_std: float) -> tuple[torch.Tensor, torch.Tensor]:
    finite = np.where(np.isfinite(values), values, 0.0)
    mean = finite.mean(axis=0)
    std = np.maximum(finite.std(axis=0), min_std)
    return torch.from_numpy(mean), torch.from_numpy(std)
