"""The policy's inference forward pass as one traced graph: the same operations, less Python.

At batch 1 the network is small (~1 M parameters, 30 tokens), and about 40 % of an eager
`Policy.act` was Python: module calls, the attention modules' fast-path checks, the
normaliser's per-feature loop. `InferenceGraph` runs the exact computation of
`Normalizer.normalize_observation` -> `StagePolicyModel.forward` (inference mode: z = 0, no
modality encoder) -> denormalisation, traced once with `torch.jit.trace`, so the
same ATen kernels run on the same shapes in the same order: the outputs are bit-equal to the
eager path at batch 1 (tested on recorded observations, tests/test_inference_graph.py).

One piece of work is also done once instead of every step: the first decoder layer's
self-attention block reads only the learned queries, so its output is a constant of the
checkpoint. It is computed once at batch 1 with the layer's own code and broadcast over the batch.

Nothing here changes what a checkpoint means; `Policy(..., fast=False)` keeps the eager path
(the reference the tests compare with).
"""

from __future__ import annotations

import warnings
from typing import Mapping

import torch
from torch import nn

from training.modeling import StagePolicyModel
from training.processing import Normalizer

class _InferenceForward(nn.Module):
    """normalise -> tokens -> (modality token) -> encoder -> decoder (cached first self-attention) -> heads -> denormalise.

    The inputs are positional (the traced graph's signature): the raw observation tensors in the
    spec's order, then the style tensor the variant needs (raw style value [B] float32, or style
    class [B] int64), or nothing.
    """

    def __init__(self, model: StagePolicyModel, normalizer: Normalizer, names: tuple[str, ...]):
        super().__init__()
        self.model = model
        self.normalizer = normalizer
        self.names = names
        first = model.decoder.layers[0]
        with torch.inference_mode(False), torch.no_grad():
            queries = model.queries.detach().unsqueeze(0)  # [1, Q, H], as decode() expands it at batch 1
            if first.norm_first:
                after_self_attention = queries + first._sa_block(first.norm1(queries), None, None)
            else:
                after_self_attention = first.norm1(queries + first._sa_block(queries, None, None))
        self.register_buffer("after_self_attention", after_self_attention)

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        model, config = self.model, self.model.config
        observation = self.normalizer.normalize_observation(dict(zip(self.names, inputs)))
        style = inputs[len(self.names)] if len(inputs) > len(self.names) else None
        image = observation[model.image_feature]
        batch = image.shape[0]
        tokens = model.observation_tokens(observation)
        if model.modality_projection is not None:  # as StagePolicyModel.forward with action=None: z = 0
            z = image.new_zeros(batch, config.latent_dim) if config.uses_latent else None
            tokens.append(model.modality_token(batch, image.dtype, style if config.uses_style_value else None,
                                               style if config.uses_discrete_style else None, z))
        sequence = torch.cat(tokens, dim=1) + model.token_position
        trajectory, controls = model.heads(self._decode(model.encoder(sequence), batch))
        return self.normalizer.denormalize_trajectory(trajectory), self.normalizer.denormalize_controls(controls)

    def _decode(self, memory: torch.Tensor, batch: int) -> torch.Tensor:
        """nn.TransformerDecoder.forward (no masks) with the first layer's self-attention block cached."""
        decoder = self.model.decoder
        x = self.after_self_attention.expand(batch, -1, -1)
        for index, layer in enumerate(decoder.layers):
            if index > 0:
                x = layer(x, memory)
            elif layer.norm_first:
                x = x + layer._mha_block(layer.norm2(x), memory, None, None)
                x = x + layer._ff_block(layer.norm3(x))
            else:
                x = layer.norm2(x + layer._mha_block(x, memory, None, None))
                x = layer.norm3(x + layer._ff_block(x))
        return decoder.norm(x) if decoder.norm is not None else x


class InferenceGraph:
    """Callable: raw observation tensors (+ style tensor) -> (trajectory, controls), denormalised.

    Traced on the first call. The trace keeps the batch dimension symbolic (sizes are read from
    the input, tested at several batch sizes against the eager path), so one graph serves
    `act` and `act_batch`. The graph is frozen: the weights, and the cached first self-attention
    block, are a snapshot of the model's at the first call; build a new Policy after changing them.
    """

    def __init__(self, model: StagePolicyModel, normalizer: Normalizer, names: tuple[str, ...]):
        self._forward = _InferenceForward(model, normalizer, tuple(names)).eval()
        self._graph: torch.jit.ScriptModule | None = None

    def __call__(self, inputs: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        if self._graph is None:
            self._graph = self._trace(inputs)
        return self._graph(*inputs)

    def _trace(self, inputs: tuple[torch.Tensor, ...]) -> torch.jit.ScriptModule:
        # Traced with grad off, outside inference mode (a graph may not keep inference tensors):
        # the attention modules take the same fused path they take in eager inference.
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # TracerWarnings: none concern the batch size (see the class docstring)
            example = tuple(t.clone() for t in inputs)
            # Frozen: the weights inlined as constants and the attribute look-ups gone (half the graph's nodes),
            # the same kernels on the same tensors: bit-equal, ~3 % faster at batch 1 (measured interleaved).
            return torch.jit.freeze(torch.jit.trace(self._forward, example, check_trace=False).eval())


def graph_inputs(batch: Mapping[str, torch.Tensor], names: tuple[str, ...],
                 style: torch.Tensor | None) -> tuple[torch.Tensor, ...]:
    """The positional inputs of InferenceGraph in its order."""
    inputs = tuple(batch[name] for name in names)
    return inputs if style is None else inputs + (style,)
