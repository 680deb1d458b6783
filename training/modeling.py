"""The STAGE policy network: a DETR-style transformer with an action-modality token.

```
 BEV [C,H,W] ──► image encoder (small CNN | ResNet-18, GroupNorm) ──► G×G feature map ──► G² tokens ─┐
 lidar  [72]        ──► MLP ──► 1 token ─────────────────────────────────────────────────────────────┤
 ego    [9]         ──► MLP ──► 1 token ─────────────────────────────────────────────────────────────┤
 route  [10,2]      ──► MLP ──► 1 token ─────────────────────────────────────────────────────────────┤
 history [5,10,4]   ──► MLP per entity (+ entity embedding) ──► 5 tokens ────────────────────────────┤
                                                                                                     │
 training only:                                                                                      │
 (vector obs, action = trajectory t+1..t+10 + controls t..t+9)                                       │
      ──► action-modality encoder (MLP) ──► style value V (scalar)   ─┐                              │
                                        └─► VAE (mu, logvar) ──► z  ──┼─► Linear ──► modality token ─┤
 inference: V = calibrated user style, z = 0 (encoder not run) ───────┘                              │
                                                                                                     ▼
                                    + learned token-position embeddings ──► transformer encoder ──► memory
                                                                                                     │
 learned queries (10 trajectory + 1 control) ──► transformer decoder (cross-attends memory) ◄────────┘
      ├─ 10 trajectory queries ──► Linear ──► (x, y) per future step (normalised; metres after processing)
      └─ control query ──► Linear ──► steer, throttle, brake standardised per channel (normalize_controls;
                                      the Normalizer maps them back), or tanh / sigmoid (older checkpoints)
```

Variants change only the modality token: `stage` = [V, z]; `bc-pref` = [V]; `cvae` = [z];
`cvae-discrete` = [one-hot(conservative / normal / aggressive), z] with a classifier head as its
(discrete) style encoder; `bc` has no modality module and no token.
Shapes come from the dataset's observation spec; nothing here hard-codes them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import torch
from torch import nn
from torch.nn import functional as F

from training.configuration import StageConfig
from training.processing import element_names, is_image_feature

NUM_STYLE_CLASSES = 3  # conservative, normal, aggressive
NUM_CONTROLS = 3  # steer, throttle, brake


@dataclass
class ModelOutput:
    """What one forward pass returns; the modality fields are None where the variant or mode has none."""

    trajectory: torch.Tensor  # [B, T, 2] normalised trajectory
    controls: torch.Tensor  # [B, 3] standardised (normalize_controls) or steer in [-1, 1], throttle/brake in [0, 1]
    style_value: torch.Tensor | None = None  # [B] raw V(x, a) (training mode)
    style_logits: torch.Tensor | None = None  # [B, 3] discrete style encoder (cvae-discrete, training mode)
    latent_mean: torch.Tensor | None = None  # [B, latent]
    latent_logvar: torch.Tensor | None = None  # [B, latent]


@dataclass
class ModalityPosterior:
    style_value: torch.Tensor | None
    style_logits: torch.Tensor | None
    latent_mean: torch.Tensor | None
    latent_logvar: torch.Tensor | None


def squash_controls(raw: torch.Tensor) -> torch.Tensor:
    """Raw control-head outputs [..., 3] -> steer (tanh, [-1, 1]), throttle and brake (sigmoid, [0, 1])."""
    return torch.cat([torch.tanh(raw[..., :1]), torch.sigmoid(raw[..., 1:])], dim=-1)


def _group_norm(channels: int) -> nn.GroupNorm:
    # GroupNorm, not BatchNorm: statistics per sample, so results do not depend on how the
    # global batch is split across DDP processes, and batch-1 inference behaves like training.
    groups = math.gcd(channels, 32)
    return nn.GroupNorm(groups, channels)


class SmallCNN(nn.Module):
    """A few stride-2 3x3 convolutions: cheap enough for a 2-core CPU at 64x64."""

    def __init__(self, in_channels: int, widths: tuple[int, ...]):
        super().__init__()
        layers: list[nn.Module] = []
        channels = in_channels
        for width in widths:
            # no bias: the GroupNorm right after removes it (its gradient would be pure rounding noise)
            layers += [nn.Conv2d(channels, width, 3, stride=2, padding=1, bias=False), _group_norm(width),
                       nn.ReLU(inplace=True)]
            channels = width
        self.body = nn.Sequential(*layers)
        self.out_channels = channels

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.body(image)


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convolutions and a (projected when the shape changes) shortcut."""

    def __init__(self, in_channels: int, out_channels: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
        self.norm1 = _group_norm(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False)
        self.norm2 = _group_norm(out_channels)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False),
                                          _group_norm(out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        return F.relu(out + self.shortcut(x))


class ResNet18(nn.Module):
    """ResNet-18 layout (7x7 stem, max-pool, 4 stages of 2 basic blocks, 64..512 channels), any input channels."""

    def __init__(self, in_channels: int):
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(in_channels, 64, 7, stride=2, padding=3, bias=False), _group_norm(64),
                                  nn.ReLU(inplace=True), nn.MaxPool2d(3, stride=2, padding=1))
        stages = []
        channels = 64
        for index, width in enumerate((64, 128, 256, 512)):
            stride = 1 if index == 0 else 2
            stages.append(nn.Sequential(BasicBlock(channels, width, stride), BasicBlock(width, width, 1)))
            channels = width
        self.stages = nn.Sequential(*stages)
        self.out_channels = channels

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(image))


def _mlp(in_dim: int, hidden_dim: int, out_dim: int, layers: int = 2) -> nn.Sequential:
    dims = [in_dim] + [hidden_dim] * (layers - 1) + [out_dim]
    modules: list[nn.Module] = []
    for index in range(len(dims) - 1):
        modules.append(nn.Linear(dims[index], dims[index + 1]))
        if index < len(dims) - 2:
            modules.append(nn.ReLU(inplace=True))
    return nn.Sequential(*modules)


def _numel(shape) -> int:
    return int(math.prod(shape))


class ModalityEncoder(nn.Module):
    """q(style, z | x, a): an MLP over the vector observations and the recorded action.

    The BEV is left out on purpose: everything the aggressiveness rule looks at (speed,
    throttle, gap to the nearest vehicle, lane offset) is in the ego state, lidar, history and
    the action itself, and skipping the image keeps the style encoder cheap to run over a
    whole dataset (calibration, evaluation).
    """

    def __init__(self, config: StageConfig, vector_features: Mapping[str, tuple[int, ...]]):
        super().__init__()
        self.vector_features = tuple(vector_features)
        action_dim = config.chunk_size * (2 + NUM_CONTROLS)
        in_dim = sum(_numel(shape) for shape in vector_features.values()) + action_dim
        self.trunk = _mlp(in_dim, config.modality_hidden_dim, config.modality_hidden_dim, config.modality_layers)
        self.style_head = nn.Linear(config.modality_hidden_dim, 1) if config.uses_style_value else None
        self.class_head = (nn.Linear(config.modality_hidden_dim, NUM_STYLE_CLASSES)
                           if config.uses_discrete_style else None)
        self.latent_dim = config.latent_dim
        self.latent_head = (nn.Linear(config.modality_hidden_dim, 2 * config.latent_dim)
                            if config.uses_latent else None)

    def forward(self, observation: Mapping[str, torch.Tensor], action: Mapping[str, torch.Tensor]) -> ModalityPosterior:
        batch = action["trajectory"].shape[0]
        parts = [observation[name].reshape(batch, -1) for name in self.vector_features]
        parts += [action["trajectory"].reshape(batch, -1), action["controls"].reshape(batch, -1)]
        hidden = F.relu(self.trunk(torch.cat(parts, dim=1)))
        style_value = self.style_head(hidden).squeeze(1) if self.style_head is not None else None
        style_logits = self.class_head(hidden) if self.class_head is not None else None
        mean = logvar = None
        if self.latent_head is not None:
            mean, logvar = self.latent_head(hidden).split(self.latent_dim, dim=1)
            logvar = logvar.clamp(-10.0, 10.0)  # keeps exp() finite early in training
        return ModalityPosterior(style_value, style_logits, mean, logvar)


EGO_MOTION_FEATURES = ("accel_mps2", "yaw_rate_radps")
"""Elements of the ego vector that `StageConfig.hide_ego_motion` hides (named in its spec description)."""


def ego_motion_masks(observation_spec: Mapping[str, Mapping]) -> dict[str, torch.Tensor]:
    """feature -> bool mask (its shape) of the elements that carry the ego's own motion: the ego vector's
    `EGO_MOTION_FEATURES` and, in the history [entities, time, fields], entity 0 (the ego) at every
    time but the last. Read from the spec's descriptions, so a spec that orders them otherwise is
    masked right, and one that lacks them is an error rather than a silent no-op."""
    masks = {}
    ego = observation_spec.get("ego")
    names = [] if ego is None else element_names(ego)
    missing = [f for f in EGO_MOTION_FEATURES if f not in names]
    if missing or len(names) != _numel(ego["shape"]):
        raise ValueError(f"hide_ego_motion: the observation spec's ego vector does not list {', '.join(missing or EGO_MOTION_FEATURES)}"
                         f" in its description ({ego and ego.get('description')!r})")
    mask = torch.zeros(_numel(ego["shape"]), dtype=torch.bool)
    mask[[names.index(f) for f in EGO_MOTION_FEATURES]] = True
    masks["ego"] = mask.reshape(tuple(ego["shape"]))
    history = observation_spec.get("history")
    if history is not None:
        shape = tuple(int(s) for s in history["shape"])
        if len(shape) != 3 or "0 ego" not in str(history.get("description", "")):
            raise ValueError(f"hide_ego_motion: the history is not [entities (0 = ego), time, fields]: {history!r}")
        mask = torch.zeros(shape, dtype=torch.bool)
        mask[0, :-1, :] = True
        masks["history"] = mask
    return masks


class StagePolicyModel(nn.Module):
    """The policy: observation (+ style, z) -> future trajectory and current controls."""

    def __init__(self, config: StageConfig, observation_spec: Mapping[str, Mapping]):
        super().__init__()
        self.config = config
        self.variant = config.variant
        self.chunk_size = config.chunk_size
        hidden = config.hidden_dim
        images = [name for name, entry in observation_spec.items() if is_image_feature(entry)]
        if len(images) != 1:
            raise ValueError(f"observation_spec needs exactly one image (uint8 [C,H,W]) feature, found {images}")
        self.image_feature = images[0]
        image_channels = int(observation_spec[self.image_feature]["shape"][0])
        if config.image_encoder == "resnet18":
            self.image_encoder: nn.Module = ResNet18(image_channels)
        else:
            self.image_encoder = SmallCNN(image_channels, config.image_channels)
        self.image_projection = nn.Conv2d(self.image_encoder.out_channels, hidden, 1)
        self.image_pool = nn.AdaptiveAvgPool2d(config.bev_token_grid)
        num_tokens = config.bev_token_grid ** 2

        # Vector observations: one token each, except the multi-entity history (one token per entity).
        self.vector_shapes = {name: tuple(int(s) for s in entry["shape"])
                              for name, entry in observation_spec.items() if name != self.image_feature}
        self.vector_projections = nn.ModuleDict()
        self.entity_features = [name for name, shape in self.vector_shapes.items() if name == "history" and len(shape) == 3]
        self.entity_embeddings = nn.ParameterDict()
        for name, shape in self.vector_shapes.items():
            if name in self.entity_features:
                self.vector_projections[name] = _mlp(_numel(shape[1:]), hidden, hidden)
                self.entity_embeddings[name] = nn.Parameter(torch.zeros(shape[0], hidden))
                num_tokens += shape[0]
            else:
                self.vector_projections[name] = _mlp(_numel(shape), hidden, hidden)
                num_tokens += 1

        self.modality_encoder: ModalityEncoder | None = None
        self.modality_projection: nn.Linear | None = None
        if config.uses_modality:
            self.modality_encoder = ModalityEncoder(config, self.vector_shapes)
            token_in = 0
            if config.uses_style_value:
                token_in += 1
            if config.uses_discrete_style:
                token_in += NUM_STYLE_CLASSES
            if config.uses_latent:
                token_in += config.latent_dim
            self.modality_projection = nn.Linear(token_in, hidden)
            num_tokens += 1
        self.num_tokens = num_tokens
        # hide_ego_motion: elements of the normalised inputs set to 0 (the training mean) before the
        # encoders; buffers so they follow .to(device), not persistent so checkpoints are unchanged.
        masks = ego_motion_masks(observation_spec) if config.hide_ego_motion else {}
        self.motion_masked = tuple(masks)
        for name, mask in masks.items():
            self.register_buffer(f"motion_mask_{name}", mask, persistent=False)
        self.token_position = nn.Parameter(torch.randn(num_tokens, hidden) * 0.02)

        encoder_layer = nn.TransformerEncoderLayer(hidden, config.num_heads, config.feedforward_dim, config.dropout,
                                                   activation="gelu", batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(encoder_layer, config.num_encoder_layers, norm=nn.LayerNorm(hidden),
                                             enable_nested_tensor=False)
        decoder_layer = nn.TransformerDecoderLayer(hidden, config.num_heads, config.feedforward_dim, config.dropout,
                                                   activation="gelu", batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(decoder_layer, config.num_decoder_layers, norm=nn.LayerNorm(hidden))
        self.queries = nn.Parameter(torch.randn(config.chunk_size + 1, hidden) * 0.02)
        self.trajectory_head = nn.Linear(hidden, 2)
        self.control_head = nn.Linear(hidden, NUM_CONTROLS)

    def observation_tokens(self, observation: Mapping[str, torch.Tensor]) -> list[torch.Tensor]:
        """The observation encoders: BEV grid tokens, one token per vector feature, one per history entity."""
        image = observation[self.image_feature]
        batch = image.shape[0]
        feature_map = self.image_pool(self.image_projection(self.image_encoder(image)))
        tokens = [feature_map.flatten(2).transpose(1, 2)]
        for name, projection in self.vector_projections.items():
            values = observation[name]
            if name in self.motion_masked:
                values = values.masked_fill(getattr(self, f"motion_mask_{name}"), 0.0)
            if name in self.entity_features:
                entities = projection(values.reshape(batch, values.shape[1], -1))
                tokens.append(entities + self.entity_embeddings[name])
            else:
                tokens.append(projection(values.reshape(batch, -1)).unsqueeze(1))
        return tokens

    def encode_modality(self, observation: Mapping[str, torch.Tensor],
                        action: Mapping[str, torch.Tensor]) -> ModalityPosterior:
        """The action-modality encoder alone (style value / class logits, VAE posterior)."""
        if self.modality_encoder is None:
            raise RuntimeError(f"variant {self.variant!r} has no action-modality encoder")
        return self.modality_encoder(observation, action)

    def forward(self, observation: Mapping[str, torch.Tensor], action: Mapping[str, torch.Tensor] | None = None,
                latent_noise: torch.Tensor | None = None, style_class: torch.Tensor | None = None,
                style_value: torch.Tensor | None = None) -> ModelOutput:
        """Training mode when `action` is given: the modality encoder reads (x, a); the token gets
        V(x, a) and z = mu + sigma * latent_noise (mu when no noise is given).
        Inference mode when `action` is None: the encoder is not run; z = 0 and the token gets the
        caller's raw `style_value` [B] (stage, bc-pref) or `style_class` [B] in {0, 1, 2} (cvae-discrete).
        `style_class` is also required in training mode for cvae-discrete (the score tercile).
        A `style_value` given in training mode replaces V(x, a) in the token (the episode's style,
        `StageConfig.style_condition`); the output still carries V(x, a) for the preference loss.
        """
        image = observation[self.image_feature]
        batch = image.shape[0]
        tokens = self.observation_tokens(observation)

        posterior = ModalityPosterior(None, None, None, None)
        if self.modality_projection is not None:
            if action is not None:
                posterior = self.modality_encoder(observation, action)
            value = style_value if style_value is not None else posterior.style_value
            z = None
            if self.config.uses_latent:
                if action is None:
                    z = image.new_zeros(batch, self.config.latent_dim)  # the prior's mean: the most trained mode
                elif latent_noise is None:
                    z = posterior.latent_mean
                else:
                    z = posterior.latent_mean + torch.exp(0.5 * posterior.latent_logvar) * latent_noise
            tokens.append(self.modality_token(batch, image.dtype, value, style_class, z))

        trajectory, controls = self.heads(self.decode(tokens))
        return ModelOutput(trajectory, controls, posterior.style_value, posterior.style_logits,
                           posterior.latent_mean, posterior.latent_logvar)

    def modality_token(self, batch: int, dtype: torch.dtype, style_value: torch.Tensor | None,
                       style_class: torch.Tensor | None, z: torch.Tensor | None) -> torch.Tensor:
        """The modality token [B, 1, hidden] from the parts the variant uses (style value, class, z)."""
        token_parts = []
        if self.config.uses_style_value:
            if style_value is None:
                raise ValueError("inference needs style_value for this variant")
            token_parts.append(style_value.reshape(batch, 1).to(dtype))
        if self.config.uses_discrete_style:
            if style_class is None:
                raise ValueError("cvae-discrete needs style_class (0 conservative, 1 normal, 2 aggressive)")
            token_parts.append(F.one_hot(style_class.long(), NUM_STYLE_CLASSES).to(dtype))
        if self.config.uses_latent:
            token_parts.append(z)
        return self.modality_projection(torch.cat(token_parts, dim=1)).unsqueeze(1)

    def heads(self, decoded: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Decoder output -> (trajectory [B, T, 2] normalised, controls [B, 3] as ModelOutput.controls)."""
        trajectory = self.trajectory_head(decoded[:, : self.chunk_size])
        raw_controls = self.control_head(decoded[:, self.chunk_size])
        if self.config.standardises_controls:  # standardised units; the Normalizer maps them back
            return trajectory, raw_controls
        return trajectory, squash_controls(raw_controls)

    def decode(self, tokens: list[torch.Tensor]) -> torch.Tensor:
        """Token list -> the decoder output [B, chunk_size + 1, hidden] (trajectory queries, then the control query)."""
        sequence = torch.cat(tokens, dim=1) + self.token_position
        memory = self.encoder(sequence)
        queries = self.queries.unsqueeze(0).expand(sequence.shape[0], -1, -1)
        return self.decoder(queries, memory)

    def control_features(self, observation: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The control query's decoder output [B, hidden] for a normalised observation (no modality token).

        `control_head` maps it to the raw controls; GAIL's PPO actor is this trunk with its own
        copy of that head (see training/adversarial.py), so a BC checkpoint warm-starts it exactly.
        """
        if self.modality_projection is not None:
            raise RuntimeError(f"variant {self.variant!r} needs its modality token; control_features is for "
                               "variants without one (bc, gail)")
        return self.decode(self.observation_tokens(observation))[:, self.chunk_size]
