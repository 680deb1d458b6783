"""Warm start on observations that gained elements: `--init-from` a checkpoint whose vector observation
(e.g. the ego vector of spec 4, [14]) is a prefix of the dataset's (spec 5, [17]).

Why not train from scratch: the bundled policy took several DAgger rounds (hours on this CPU) to drive
as well as it does; what spec 5 adds is three numbers about the junction ahead. The network is widened so
that it computes exactly the function it computed before (the new inputs enter through zero weights, and
the old inputs keep their normalisation), and training then learns what the new inputs are worth. The new
elements' statistics come from this run's training split, like any fresh normalisation.

Only trailing growth is widened, and only where the input layout is known: a 1-D vector's own projection
and the modality encoder's trunk (the vector features in spec order, then the action); an image's appended
channels (the BEV's `stop_line` of spec 3 onto a spec-2 checkpoint such as the bundled one) at the image
encoder's first convolution.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch

from training.errors import DatasetError
from training.processing import Normalizer, element_names, is_image_feature


def grown_features(old_spec: Mapping[str, Mapping], new_spec: Mapping[str, Mapping]) -> dict[str, tuple[int, int]]:
    """name -> (old size, new size) of the vectors that gained trailing elements; {} when the shapes agree.

    Raises DatasetError when the specs differ in any other way (names, other shapes, elements that are not
    appended, a description whose element list is not the old one's followed by new ones).
    """
    old_shapes = {k: list(v["shape"]) for k, v in old_spec.items()}
    new_shapes = {k: list(v["shape"]) for k, v in new_spec.items()}
    mismatch = DatasetError(f"trained on observations shaped {old_shapes}, which this dataset does not have "
                            f"({new_shapes}); only a vector that gained trailing elements can be widened")
    if set(old_shapes) != set(new_shapes):
        raise mismatch
    grown = {}
    for name, old in old_shapes.items():
        new = new_shapes[name]
        if old == new:
            continue
        vector = len(old) == len(new) == 1 and not is_image_feature(new_spec[name])
        image = is_image_feature(new_spec[name]) and is_image_feature(old_spec[name]) and old[1:] == new[1:]
        if not (vector or image) or new[0] <= old[0]:
            raise mismatch
        old_names, new_names = element_names(old_spec[name]), element_names(new_spec[name])
        if len(old_names) == old[0] and len(new_names) == new[0] and new_names[:old[0]] != old_names:
            raise DatasetError(f"observation '{name}': {new_names[old[0]:]} are not appended after "
                               f"{old_names}; the checkpoint cannot be widened onto it")
        grown[name] = (int(old[0]), int(new[0]))
    return grown


def widened_normalizer(initial: Normalizer, fitted: Normalizer, grown: Mapping[str, tuple[int, int]]) -> Normalizer:
    """The initial checkpoint's statistics, with this run's (`fitted`) for the appended elements."""
    stats = dict(initial.observation_stats)
    for name, (old, _new) in grown.items():
        if name in initial.image_features:
            continue  # images are only scaled, they have no statistics
        (m0, s0), (m1, s1) = initial.observation_stats[name], fitted.observation_stats[name]
        stats[name] = (torch.cat([m0[:old], m1[old:]]), torch.cat([s0[:old], s1[old:]]))
    controls = None if not initial.normalizes_controls else (initial.control_mean, initial.control_std)
    return Normalizer(stats, (initial.trajectory_mean, initial.trajectory_std), initial.image_features, controls)


def widened_state(initial_state: Mapping[str, torch.Tensor], model: torch.nn.Module,
                  grown: Mapping[str, tuple[int, int]]) -> dict[str, torch.Tensor]:
    """`initial_state` fitted to `model` (a StagePolicyModel built on the grown spec): the first layer of each
    input that holds a grown feature gets zero columns for its new elements, every other weight is copied."""
    layouts = _input_layouts(model, grown)
    target = model.state_dict()
    out = {}
    for key, value in initial_state.items():
        want = target.get(key)
        if want is None or tuple(want.shape) == tuple(value.shape):
            out[key] = value
            continue
        layout = layouts.get(key.removesuffix("weight")) if key.endswith(".weight") else None
        old_cols, new_cols = _column_map(layout or [])
        # A linear layer's input columns or a convolution's input channels: dimension 1 either way.
        if (layout is None or value.dim() != want.dim() or value.dim() < 2 or value.shape[0] != want.shape[0]
                or tuple(value.shape[2:]) != tuple(want.shape[2:]) or value.shape[1] != len(old_cols)
                or want.shape[1] != sum(n for _, _, n in layout)):
            raise DatasetError(f"cannot widen the checkpoint's {key} {tuple(value.shape)} to {tuple(want.shape)}")
        wide = torch.zeros(tuple(want.shape), dtype=value.dtype)
        wide[:, new_cols] = value[:, old_cols]
        out[key] = wide
    return out


def _input_layouts(model: torch.nn.Module, grown: Mapping[str, tuple[int, int]]) -> dict[str, list[tuple[str, int, int]]]:
    """Parameter prefix of a first input layer -> its input blocks (name, old size, new size), in order."""
    shapes = model.vector_shapes
    layouts = {}
    for name in grown:
        if name == model.image_feature:
            first = next(n for n, m in model.image_encoder.named_modules() if isinstance(m, torch.nn.Conv2d))
            layouts[f"image_encoder.{first}."] = [(name, *grown[name])]
            continue
        layouts[f"vector_projections.{name}.0."] = [(name, *grown[name])]
    encoder = getattr(model, "modality_encoder", None)
    if encoder is not None:
        blocks = []
        for name in encoder.vector_features:
            size = math.prod(shapes[name])
            blocks.append((name, *grown.get(name, (size, size))))
        vectors = sum(new for _, _, new in blocks)
        action = encoder.trunk[0].in_features - vectors
        layouts["modality_encoder.trunk.0."] = blocks + [("action", action, action)]
    return layouts


def _column_map(layout: list[tuple[str, int, int]]) -> tuple[list[int], list[int]]:
    """Old input columns and the new columns they move to (each block's old elements first)."""
    old_cols, new_cols, old_at, new_at = [], [], 0, 0
    for _name, old, new in layout:
        old_cols += range(old_at, old_at + old)
        new_cols += range(new_at, new_at + old)
        old_at, new_at = old_at + old, new_at + new
    return old_cols, new_cols
