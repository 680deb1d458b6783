"""Does the policy decide to brake for priority traffic from the scene, or from the style value it is given?

    python scripts/measure_style_leak.py DATA --checkpoint CKPT --json out.json

Takes the recorded rows of DATA's turn episodes where the ego is within `--junction-m` (30) of its next
conflict area, a vehicle it must give way to is under `--arrival-s` (4 s) away and that area is a give-way
(the junction features of observation spec 5, read by name from the spec), and asks the checkpoint for the
brake there with four modality inputs: the style of the episode's driver (`style_for_aggressiveness`,
through the checkpoint's calibration) and z = 0, which is what it gets at inference; the style encoder's own
V(x, a) and z of the row (teacher forcing); and each of the two swapped. A policy that reads the oncoming
car brakes on the label's braking rows at inference; one whose braking follows only the row's own V learnt
"stop when told this row stops" (training/README.md, `style_condition`). Prints the Pearson correlation of
prediction and label, and the mean prediction on rows where the label brakes (> 0.3) and where it does not.
A checkpoint of an older spec reads the leading elements of each observation (spec 5 only appended).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

from stage_sumo.checkpoints import load_policy_or_fail
from stage_sumo.drivers.recovery import style_for_aggressiveness
from stage_sumo.errors import UserError
from stage_sumo.files import write_json_atomic
from stage_sumo.observations.spec import JUNCTION_FEATURES, observation_config_for
from training.data import read_episode_samples, read_manifest
from training.errors import DatasetError

BRAKE_LABEL = 0.3


def _ego_index(spec: dict, data: Path) -> dict[str, int]:
    """Where the junction features sit in the dataset's ego vector (its `ObservationConfig`, rebuilt from the shapes)."""
    names = observation_config_for(spec, owner=str(data)).ego_features
    if not set(JUNCTION_FEATURES) <= set(names):
        raise DatasetError(f"{data}: the ego vector has no {', '.join(JUNCTION_FEATURES)} (collect with observation spec 5)")
    return {f: names.index(f) for f in JUNCTION_FEATURES}


def _rows(files: list[Path], spec: dict, index: dict[str, int], shapes: dict, junction_m: float, arrival_s: float):
    observations, actions, styles, labels = [], [], [], []
    for path in files:
        table = pq.read_table(path, columns=["aggressiveness", "brake"]).to_pandas()
        observation, action = read_episode_samples(path, spec)
        ego = observation["ego"]
        chosen = np.flatnonzero((ego[:, index["junction_m"]] < junction_m)
                                & (ego[:, index["priority_arrival_s"]] < arrival_s)
                                & (ego[:, index["junction_give_way"]] > 0.5))
        if not len(chosen):
            continue
        # an older spec's policy reads the leading elements (channels) of each observation
        observations.append({k: observation[k][chosen][(slice(None),) + tuple(slice(0, s) for s in shape)]
                             for k, shape in shapes.items()})
        actions.append({k: v[chosen] for k, v in action.items()})
        styles.append([style_for_aggressiveness(a) for a in table.aggressiveness.to_numpy()[chosen]])
        labels.append(table.brake.to_numpy()[chosen])
    if not labels:
        return None
    return ({k: np.concatenate([o[k] for o in observations]) for k in shapes},
            {k: np.concatenate([a[k] for a in actions]) for k in actions[0]},
            np.concatenate(styles), np.concatenate(labels))


@torch.inference_mode()
def _predicted_brake(policy, observation, action, style) -> dict[str, np.ndarray]:
    model, normalizer = policy.model, policy.normalizer
    o = normalizer.normalize_observation({k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in observation.items()})
    a = {"trajectory": normalizer.normalize_trajectory(torch.from_numpy(action["trajectory"])),
         "controls": normalizer.normalize_controls(torch.from_numpy(action["controls"]))}
    user_v = torch.from_numpy(policy.raw_style_value(style).astype(np.float32))
    row_v = model.encode_modality(o, a).style_value

    def brake(**inputs):  # the model's own forward: with `action`, z is the row's posterior mean, else 0
        return normalizer.denormalize_controls(model(o, **inputs).controls)[:, 2].clamp(0.0, 1.0).numpy()

    return {"inference: driver style, z = 0": brake(style_value=user_v),
            "row's own V and z": brake(action=a),
            "row's own V, z = 0": brake(style_value=row_v),
            "driver style, row's own z": brake(action=a, style_value=user_v)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("data", help="a dataset folder of observation spec 5 (stage-sumo collect)")
    parser.add_argument("--checkpoint", help="default: the bundled model")
    parser.add_argument("--episodes", default="left_turn__*,left_turn_random__*",
                        help="episode file patterns, comma-separated (default: both left turns, every driver)")
    parser.add_argument("--max-files", type=int, default=200, help="per pattern, in name order")
    parser.add_argument("--junction-m", type=float, default=30.0)
    parser.add_argument("--arrival-s", type=float, default=4.0)
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    try:
        data = Path(args.data)
        spec = read_manifest(data)["observation_spec"]
        policy = load_policy_or_fail(args.checkpoint)
        if not policy.config.uses_style_value:
            raise UserError(f"{args.checkpoint}: variant {policy.variant!r} has no style value")
        files = [f for pattern in args.episodes.split(",")
                 for f in sorted((data / "episodes").glob(f"{pattern}.parquet"))[: args.max_files]]
        shapes = {k: tuple(v["shape"]) for k, v in policy.observation_spec.items()}
        found = _rows(files, spec, _ego_index(spec, data), shapes, args.junction_m, args.arrival_s)
    except (UserError, DatasetError) as error:
        print(f"measure_style_leak.py: {error}", file=sys.stderr)
        return 2
    if found is None:
        print(f"measure_style_leak.py: no row of {len(files)} episodes has a priority car that near", file=sys.stderr)
        return 2
    observation, action, style, label = found
    braking = label > BRAKE_LABEL
    summary = {"checkpoint": args.checkpoint or "bundled", "data": str(data), "episodes": len(files),
               "rows": int(len(label)), "label_brake_mean": float(label.mean()),
               "label_brake_share": float(braking.mean()), "modes": {}}
    print(f"{len(files)} episodes, {len(label)} rows: label brake mean {label.mean():.3f}, "
          f"> {BRAKE_LABEL} on {100 * braking.mean():.1f} %")
    for mode, predicted in _predicted_brake(policy, observation, action, style).items():
        entry = {"correlation": float(np.corrcoef(predicted, label)[0, 1]) if predicted.std() > 0 else None,
                 "mean_on_braking_rows": float(predicted[braking].mean()) if braking.any() else None,
                 "mean_on_other_rows": float(predicted[~braking].mean()) if (~braking).any() else None}
        summary["modes"][mode] = entry
        corr = "n/a" if entry["correlation"] is None else f"{entry['correlation']:.2f}"
        print(f"{mode:32s} corr {corr:>5s}; brake where the label brakes {entry['mean_on_braking_rows'] or 0:.3f}, "
              f"elsewhere {entry['mean_on_other_rows'] or 0:.3f}")
    if args.json:
        write_json_atomic(args.json, summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
