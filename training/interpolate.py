"""Interpolate the weights of a warm-started checkpoint and the one it started from (WiSE-FT).

    python -m training.interpolate BASE TUNED DATA_DIR --pairs PAIRS --alpha A --out PATH

Why: a fine-tune of the bundled model on more on-policy data drives more safely but can lose what the base
did well (the eleventh session's 3,000-step warm start flattened the knob on the straight roads). Averaging
the two weight sets along the fine-tuning path, `(1 - alpha) * base + alpha * tuned`, is the robust fine-tuning
of Wortsman et al. (2022, "Robust fine-tuning of zero-shot models"): one network, one forward pass, whose
behaviour lies between the two. It is only meaningful for two checkpoints of one network where TUNED was
warm-started (`train --init-from`) from BASE, so both must share the config's network fields, the inputs and
the normalisation; anything else is refused. A warm start across a widening (TUNED's observations gained
trailing elements, `training.widening`) counts: BASE is widened first, as the warm start did, so its new
inputs enter through zero weights and the interpolation scales TUNED's weights for them by alpha.

The result is an ordinary checkpoint: TUNED's config and training split, every episode either model saw in
`inherited_episodes` (the seed guard of `eval` refuses them all), no optimiser state (it drives, it does not
resume), a style calibration recomputed for the interpolated style encoder on TUNED's training split
(`training.recalibrate`) and the validation metrics `train` reports, on TUNED's validation split (DATA_DIR and
PAIRS are TUNED's dataset and pairs). Written atomically.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from training.checkpoint import (DIGEST_KEY, checkpoint_config_values, load_checkpoint, payload_digest,
                                 save_checkpoint, seen_episode_ids)
from training.configuration import StageConfig
from training.data import load_episode_dataset
from training.errors import DatasetError, TrainingError
from training.modeling import StagePolicyModel
from training.processing import Normalizer
from training.recalibrate import calibration_for
from training.train import default_scores_path, evaluate, load_training_data, network_field_difference
from training.widening import grown_features, widened_normalizer, widened_state


def interpolated_state(base: dict[str, torch.Tensor], tuned: dict[str, torch.Tensor],
                       alpha: float) -> dict[str, torch.Tensor]:
    """`(1 - alpha) * base + alpha * tuned` for every floating tensor; any other (counters) must be equal."""
    if set(base) != set(tuned):
        extra = sorted(set(base) ^ set(tuned))[0]
        raise TrainingError(f"the two checkpoints hold different weights ({extra!r} is in one only)")
    out = {}
    for name, tuned_value in tuned.items():
        base_value = base[name]
        if base_value.shape != tuned_value.shape or base_value.dtype != tuned_value.dtype:
            raise TrainingError(f"weight {name!r}: {tuple(base_value.shape)} {base_value.dtype} in BASE, "
                                f"{tuple(tuned_value.shape)} {tuned_value.dtype} in TUNED")
        if tuned_value.is_floating_point():
            out[name] = torch.lerp(base_value, tuned_value, alpha)
        elif torch.equal(base_value, tuned_value):
            out[name] = tuned_value.clone()
        else:
            raise TrainingError(f"weight {name!r} is not floating point and differs between the checkpoints")
    return out


def widened_base(base: dict, tuned: dict) -> dict:
    """BASE on TUNED's inputs: itself when they agree; widened as `train --init-from` widened it when TUNED's
    observations gained trailing elements (weights: zero columns; normalisation: TUNED's for the new elements)."""
    if base["observation_spec"] == tuned["observation_spec"]:
        return base
    try:
        grown = grown_features(base["observation_spec"], tuned["observation_spec"])
    except DatasetError:
        grown = {}
    if not grown:
        raise TrainingError("the observation specs differ: not one network's inputs")
    config = StageConfig.from_dict(checkpoint_config_values(tuned), source="TUNED")
    model = StagePolicyModel(config, tuned["observation_spec"])
    normalizer = widened_normalizer(Normalizer.from_state_dict(base["normalization"]),
                                    Normalizer.from_state_dict(tuned["normalization"]), grown)
    return {**base, "observation_spec": tuned["observation_spec"], "normalization": normalizer.state_dict(),
            "model_state": widened_state(base["model_state"], model, grown)}


def _check_same_config(base: dict, tuned: dict) -> None:
    if base["variant"] != tuned["variant"]:
        raise TrainingError(f"variant {base['variant']!r} in BASE, {tuned['variant']!r} in TUNED")
    a, b = (StageConfig.from_dict(checkpoint_config_values(payload), source=which)
            for payload, which in ((base, "BASE"), (tuned, "TUNED")))
    name = network_field_difference(a, b)
    if name is not None:
        raise TrainingError(f"config field {name!r} is {getattr(a, name)!r} in BASE but {getattr(b, name)!r} in TUNED: "
                            "not one network")


def _check_same_inputs(base: dict, tuned: dict) -> None:
    if base["observation_spec"] != tuned["observation_spec"]:
        raise TrainingError("the observation specs differ: not one network's inputs")
    for group in sorted(set(base["normalization"]) | set(tuned["normalization"])):
        a, b = base["normalization"].get(group), tuned["normalization"].get(group)
        if a is None or b is None or payload_digest({"group": a}) != payload_digest({"group": b}):
            raise TrainingError(f"normalisation {group!r} differs: TUNED was not warm-started from BASE")


def interpolate(base_path: str | Path, tuned_path: str | Path, data_dir: str | Path, alpha: float,
                out: str | Path, pairs_path: str | Path | None = None) -> dict:
    """Write the interpolated checkpoint to `out`; returns its validation metrics (TUNED's validation split)."""
    if not 0.0 <= alpha <= 1.0:
        raise TrainingError(f"--alpha must be in [0, 1], got {alpha}")
    base, tuned = load_checkpoint(base_path), load_checkpoint(tuned_path)
    _check_same_config(base, tuned)
    base = widened_base(base, tuned)
    _check_same_inputs(base, tuned)
    config = StageConfig.from_dict(checkpoint_config_values(tuned), source=f"{tuned_path} (config)")
    state = dict(tuned["training_state"])
    own = set(map(str, state.get("train_episodes") or [])) | set(map(str, state.get("val_episodes") or []))
    seen = seen_episode_ids(base["training_state"]) | seen_episode_ids(tuned["training_state"])
    for key in ("optimizer", "scheduler", "episode_style", "best_val_loss"):
        state.pop(key, None)
    state["inherited_episodes"] = sorted(seen - own)
    state["interpolated_from"] = {"base": str(base_path), "tuned": str(tuned_path), "alpha": float(alpha),
                                  "base_sha256": base[DIGEST_KEY], "tuned_sha256": tuned[DIGEST_KEY]}
    payload = {key: value for key, value in tuned.items() if key != DIGEST_KEY}
    payload.update(model_state=interpolated_state(base["model_state"], tuned["model_state"], alpha),
                   training_state=state)

    # what train would have written for these weights: the calibration and the metrics of TUNED's split
    dataset = load_episode_dataset(data_dir)
    payload["style_calibration"] = calibration_for(payload, dataset, config, tuned_path)
    pairs = Path(pairs_path) if pairs_path else None
    data = load_training_data(Path(data_dir), pairs, default_scores_path(pairs), config, tuned, dataset)
    model = StagePolicyModel(config, payload["observation_spec"])
    model.load_state_dict(payload["model_state"])
    metrics = evaluate(model, Normalizer.from_state_dict(payload["normalization"]), dataset, data.split, config,
                       data.style_class, torch.device("cpu"))
    payload["metrics"] = {"step": state.get("step"), **metrics}
    save_checkpoint(Path(out), payload)
    return payload["metrics"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.interpolate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("base", help="the checkpoint TUNED was warm-started from")
    parser.add_argument("tuned", help="the warm-started checkpoint (its training run's, with the split)")
    parser.add_argument("data_dir", help="TUNED's dataset (the style calibration is recomputed on its training split)")
    parser.add_argument("--alpha", type=float, required=True, help="weight of TUNED: 0 is BASE, 1 is TUNED")
    parser.add_argument("--pairs", metavar="PAIRS", help="TUNED's pairs.parquet (the validation preference accuracy; "
                        "the variants with a style value need it)")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    try:
        metrics = interpolate(args.base, args.tuned, args.data_dir, args.alpha, args.out, args.pairs)
    except (TrainingError, OSError) as err:
        print(f"interpolate: error: {err}", file=sys.stderr)
        return 2
    shown = {k: round(v, 4) for k, v in metrics.items() if isinstance(v, float)}
    print(f"wrote {args.out} (alpha {args.alpha}); validation: {shown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
