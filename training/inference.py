"""The inference API the closed-loop policy driver calls: load a checkpoint, act with a style.

    policy = training.load_policy("ckpt/best.pt")
    out = policy.act(observation, style=0.5)      # one observation (arrays shaped as the spec)
    out.trajectory  # [10, 2] float32, ego frame at t, metres (x forward, y left)
    out.steer, out.throttle, out.brake  # floats: [-1, 1], [0, 1], [0, 1]

The action-modality encoder is not run here: z = 0 (the prior's mean) and the user's style
s in [-1, 1] becomes the model's raw style value through the checkpoint's calibration,
V = raw_low + (s + 1) / 2 * (raw_high - raw_low) (raw_low/raw_high: the 5th/95th percentiles of V
over the training set). cvae-discrete maps s to a class: s < -1/3 conservative, s > 1/3
aggressive, else normal. bc and cvae ignore the style.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
import torch

from training.checkpoint import checkpoint_config_values, load_checkpoint
from training.configuration import StageConfig
from training.errors import CheckpointError, TrainingError
from training.inference_graph import InferenceGraph, graph_inputs
from training.modeling import StagePolicyModel
from training.processing import Normalizer

#: A user style below / above these picks the conservative / aggressive class (cvae-discrete).
DISCRETE_STYLE_BOUNDS = (-1.0 / 3.0, 1.0 / 3.0)

INFERENCE_THREADS_DEFAULT = 1
"""Torch intra-op threads for closed-loop inference. At batch 1 the network is too small to gain
from more: with torch's default (one thread per core) a step that must wait for a busy core
stalls, measured at 11 ms median / 95 ms p90 against 2.2 ms / 6.4 ms with one thread."""


def set_inference_threads(threads: int = INFERENCE_THREADS_DEFAULT) -> int:
    """Set the torch threads of this process for closed-loop inference; returns the count set.

    Called once per process by the closed-loop entry points (drive, eval and its workers)
    before the first forward pass. Training sets its own count (`StageConfig.num_threads`).
    Inter-op threads are pinned to 1 too where torch still allows it (only before parallel work).
    """
    threads = int(threads)
    if threads < 1:
        raise ValueError(f"torch threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # already set, or parallel work has started: intra-op threads are what matter
        pass
    return threads


class PolicyInputError(TrainingError, ValueError):
    """An observation or action given to the policy does not match its observation spec."""


@dataclass
class PolicyOutput:
    """One step's action: the planned trajectory and the controls to apply now."""

    trajectory: np.ndarray  # [T, 2] float32, ego frame, metres
    steer: float  # [-1, 1], + = left
    throttle: float  # [0, 1]
    brake: float  # [0, 1]


@dataclass
class PolicyBatchOutput:
    """`act_batch`'s output: the same fields with a leading batch dimension."""

    trajectory: np.ndarray  # [B, T, 2] float32
    steer: np.ndarray  # [B] float32
    throttle: np.ndarray  # [B]
    brake: np.ndarray  # [B]

    def __len__(self) -> int:
        return int(self.steer.shape[0])

    def __getitem__(self, index: int) -> PolicyOutput:
        return PolicyOutput(self.trajectory[index], float(self.steer[index]), float(self.throttle[index]),
                            float(self.brake[index]))


class Policy:
    """A trained policy: normalisation, calibration and network, on one device, in inference mode."""

    def __init__(self, model: StagePolicyModel, normalizer: Normalizer, style_calibration: Mapping,
                 config: StageConfig, observation_spec: Mapping[str, Mapping], device: torch.device | str = "cpu",
                 fast: bool = True):
        """`fast`: act through the traced InferenceGraph (bit-equal at batch 1, see inference_graph.py);
        False keeps the eager model call, the reference it is tested against."""
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.normalizer = normalizer.to(self.device)
        self.style_calibration = dict(style_calibration)
        self.config = config
        self._spec = {name: dict(entry) for name, entry in observation_spec.items()}
        self._shapes = {name: tuple(entry["shape"]) for name, entry in self._spec.items()}
        self._fast = bool(fast)
        self._graph: InferenceGraph | None = None  # built on the first act: loading stays cheap

    @property
    def variant(self) -> str:
        return self.config.variant

    @property
    def observation_spec(self) -> dict[str, dict]:
        """The manifest's observation spec the policy was trained on (names, columns, shapes, dtypes)."""
        return {name: dict(entry) for name, entry in self._spec.items()}

    @property
    def chunk_size(self) -> int:
        return self.config.chunk_size

    # --- style mapping
    def raw_style_value(self, style: np.ndarray) -> np.ndarray:
        """User style in [-1, 1] -> the raw style value the network was trained with."""
        low, high = self.style_calibration["raw_low"], self.style_calibration["raw_high"]
        return low + (np.asarray(style, dtype=np.float64) + 1.0) / 2.0 * (high - low)

    def calibrated_style(self, raw_value: np.ndarray) -> np.ndarray:
        """The inverse: raw V -> the user scale (the calibration percentiles map to -1 and +1)."""
        low, high = self.style_calibration["raw_low"], self.style_calibration["raw_high"]
        return 2.0 * (np.asarray(raw_value, dtype=np.float64) - low) / (high - low) - 1.0

    @staticmethod
    def style_class(style: np.ndarray) -> np.ndarray:
        """User style -> 0 conservative, 1 normal, 2 aggressive (cvae-discrete)."""
        style = np.asarray(style, dtype=np.float64)
        return np.where(style < DISCRETE_STYLE_BOUNDS[0], 0, np.where(style > DISCRETE_STYLE_BOUNDS[1], 2, 1))

    # --- acting
    def act(self, observation: Mapping[str, np.ndarray], style: float = 0.0) -> PolicyOutput:
        """One observation (each array shaped as observation_spec) and a style in [-1, 1]."""
        batch = {}
        for name, shape in self._shapes.items():
            value = self._array(observation, name, shape, batched=False)
            batch[name] = value[None]
        return self._run(batch, np.array([float(style)]))[0]

    def act_batch(self, observation: Mapping[str, np.ndarray], style: np.ndarray | float) -> PolicyBatchOutput:
        """A batch of observations ([B, *shape] each) and styles ([B], or one for all)."""
        batch = {name: self._array(observation, name, shape, batched=True) for name, shape in self._shapes.items()}
        size = next(iter(batch.values())).shape[0]
        if any(v.shape[0] != size for v in batch.values()):
            raise PolicyInputError("observation arrays have different batch sizes")
        styles = np.broadcast_to(np.asarray(style, dtype=np.float64).reshape(-1), (size,)).copy() \
            if np.ndim(style) == 0 or np.size(style) == 1 else np.asarray(style, dtype=np.float64)
        if styles.shape != (size,):
            raise PolicyInputError(f"style must be a scalar or shaped [{size}], got {np.shape(style)}")
        return self._run(batch, styles)

    @torch.inference_mode()
    def _run(self, batch: dict[str, np.ndarray], styles: np.ndarray) -> PolicyBatchOutput:
        inputs = {name: torch.from_numpy(np.ascontiguousarray(value)).to(self.device) for name, value in batch.items()}
        style_value = style_class = None
        if self.config.uses_style_value:
            style_value = torch.from_numpy(self.raw_style_value(styles).astype(np.float32)).to(self.device)
        if self.config.uses_discrete_style:
            style_class = torch.from_numpy(self.style_class(styles)).to(self.device)
        if self._fast:
            if self._graph is None:
                self._graph = InferenceGraph(self.model, self.normalizer, tuple(self._shapes))
            style = style_value if style_value is not None else style_class
            trajectory, controls = self._graph(graph_inputs(inputs, tuple(self._shapes), style))
        else:
            output = self.model(self.normalizer.normalize_observation(inputs), style_value=style_value,
                                style_class=style_class)
            trajectory = self.normalizer.denormalize_trajectory(output.trajectory)
            controls = self.normalizer.denormalize_controls(output.controls)
        trajectory = trajectory.cpu().numpy().astype(np.float32)
        controls = controls.cpu().numpy().astype(np.float32)
        controls[:, 0] = np.clip(controls[:, 0], -1.0, 1.0)  # standardised outputs are unbounded
        controls[:, 1:] = np.clip(controls[:, 1:], 0.0, 1.0)
        return PolicyBatchOutput(trajectory, controls[:, 0], controls[:, 1], controls[:, 2])

    # --- the style encoder, for evaluation
    @torch.inference_mode()
    def encode_style(self, observation: Mapping[str, np.ndarray], action: Mapping[str, np.ndarray]) -> np.ndarray:
        """Style of recorded (observation, action) samples on the user scale: [B] float64.

        `action` = {"trajectory": [B, T, 2] ego-frame metres (target_traj), "controls": steer,
        throttle, brake at t..t+T-1 [B, T, 3] (or [B, 3], then held over the window)}; see
        training.data.read_episode_samples. stage / bc-pref: the calibrated style value
        (the calibration percentiles map to -1 / +1, not clipped). cvae-discrete: its discrete
        style encoder's class as -1 / 0 / +1. bc and cvae have no style encoder (an error).
        """
        if not (self.config.uses_style_value or self.config.uses_discrete_style):
            raise PolicyInputError(f"variant {self.variant!r} has no style encoder")
        batch = {name: self._array(observation, name, shape, batched=True) for name, shape in self._shapes.items()}
        size = next(iter(batch.values())).shape[0]
        trajectory = np.asarray(action["trajectory"], dtype=np.float32)
        controls = np.asarray(action["controls"], dtype=np.float32)
        if controls.ndim == 2:
            controls = np.repeat(controls[:, None, :], self.chunk_size, axis=1)
        if trajectory.shape != (size, self.chunk_size, 2) or controls.shape != (size, self.chunk_size, 3):
            raise PolicyInputError(f"action needs trajectory [{size}, {self.chunk_size}, 2] and controls "
                                   f"[{size}, {self.chunk_size}, 3], got {trajectory.shape} and {controls.shape}")
        observation_t = self.normalizer.normalize_observation(
            {name: torch.from_numpy(np.ascontiguousarray(v)).to(self.device) for name, v in batch.items()})
        action_t = {"trajectory": self.normalizer.normalize_trajectory(torch.from_numpy(trajectory).to(self.device)),
                    "controls": self.normalizer.normalize_controls(torch.from_numpy(controls).to(self.device))}
        posterior = self.model.encode_modality(observation_t, action_t)
        if posterior.style_value is not None:
            return self.calibrated_style(posterior.style_value.double().cpu().numpy())
        return posterior.style_logits.argmax(dim=1).cpu().numpy().astype(np.float64) - 1.0

    def _array(self, observation: Mapping[str, np.ndarray], name: str, shape: tuple[int, ...],
               batched: bool) -> np.ndarray:
        if name not in observation:
            raise PolicyInputError(f"observation is missing {name!r} (the policy needs {', '.join(self._shapes)})")
        value = np.asarray(observation[name])
        expected = value.shape[1:] if batched else value.shape
        if tuple(expected) != shape or (batched and value.ndim != len(shape) + 1):
            want = f"[B, {', '.join(map(str, shape))}]" if batched else f"{list(shape)}"
            raise PolicyInputError(f"observation {name!r} has shape {list(value.shape)}, the policy needs {want}")
        dtype = self._spec[name].get("dtype", "float32")
        return value if value.dtype == dtype else value.astype(dtype)


def load_policy(path: str | Path, device: str | torch.device = "cpu", fast: bool = True) -> Policy:
    """A checkpoint (best.pt / last.pt) -> a ready Policy; needs no dataset (`fast`: see Policy)."""
    payload = load_checkpoint(path)
    try:
        config = StageConfig.from_dict(checkpoint_config_values(payload), source=f"{path} (config)")
        model = StagePolicyModel(config, payload["observation_spec"])
        model.load_state_dict(payload["model_state"])
    except (TrainingError, RuntimeError, KeyError, TypeError, ValueError) as err:
        if isinstance(err, CheckpointError):
            raise
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"{path}: incompatible checkpoint ({reason[:200]})") from None
    normalizer = Normalizer.from_state_dict(payload["normalization"])
    return Policy(model, normalizer, payload["style_calibration"], config, payload["observation_spec"], device, fast)
