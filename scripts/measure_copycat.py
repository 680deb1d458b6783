"""Does a policy brake because the situation asks for it, or because it is already braking?

The copycat / inertia test of imitation from observation histories (Codevilla et al. 2019, Wen et
al. 2020): on recorded DAgger rows where the shadow expert's label brakes, compare the policy's
controls with its full inputs and with the ego's own motion (accel, yaw rate, the ego's past in the
history) set to the training mean, which is what `StageConfig.hide_ego_motion` feeds it. Rows split
into *onsets* (the label brakes now but did not 0.5 s ago: the moment a reacting driver starts to
brake) and *continuations* (already braking). A copycat policy brakes on continuations, misses
onsets, and stops braking on continuations once its own motion is hidden.

Usage: python scripts/measure_copycat.py CHECKPOINT DATA_DIR [--scenario right_turn] [--episodes 40]
           [--out report.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from stage_sumo.drivers.recovery import style_for_aggressiveness
from training.data import read_episode_samples, read_manifest
from training.inference import load_policy, set_inference_threads
from training.modeling import ego_motion_masks

BRAKE_LABEL = 0.05  # label brake above this: the expert brakes
ONSET_LOOKBACK = 5  # steps (0.5 s): an onset's label did not brake this long ago


def motion_at_mean(observation: dict[str, np.ndarray], policy) -> dict[str, np.ndarray]:
    """The observation with the ego-motion elements at the training mean (normalised 0)."""
    out = dict(observation)
    for name, mask in ego_motion_masks(policy.observation_spec).items():
        mean = policy.normalizer.observation_stats[name][0].cpu().numpy().astype(out[name].dtype)
        keep = ~mask.numpy()
        out[name] = np.where(keep[None], out[name], mean[None])
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("data_dir")
    parser.add_argument("--scenario", default="right_turn", help="episode files <scenario>__policy__*.parquet")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    set_inference_threads(1)
    policy = load_policy(args.checkpoint, fast=False)
    manifest = read_manifest(Path(args.data_dir))
    spec = manifest["observation_spec"]  # read_manifest checked it is a mapping
    files = sorted(Path(args.data_dir, "episodes").glob(f"{args.scenario}__policy__*.parquet"))[: args.episodes]
    if not files:
        print(f"measure_copycat: no {args.scenario}__policy__*.parquet in {args.data_dir}/episodes", file=sys.stderr)
        return 2
    counts = {kind: {"rows": 0, "brakes_full": 0, "brakes_motion_hidden": 0} for kind in ("onset", "continuation")}
    for path in files:
        observation, action = read_episode_samples(path, spec)
        meta = pq.read_table(path, columns=["aggressiveness", "speed"]).to_pandas()
        label_brake = action["controls"][:, 0, 2]
        rows = np.flatnonzero((label_brake > BRAKE_LABEL) & (meta["speed"].to_numpy() > 3.0))
        if len(rows) == 0:
            continue
        style = style_for_aggressiveness(float(meta["aggressiveness"].iloc[0]))  # the commanded style
        batch = {name: values[rows] for name, values in observation.items()}
        full = policy.act_batch(batch, style)
        hidden = policy.act_batch(motion_at_mean(batch, policy), style)
        earlier = label_brake[np.maximum(rows - ONSET_LOOKBACK, 0)]
        for kind, select in (("onset", earlier <= 0.01), ("continuation", earlier > 0.01)):
            counts[kind]["rows"] += int(select.sum())
            counts[kind]["brakes_full"] += int(((full.brake > full.throttle) & select).sum())
            counts[kind]["brakes_motion_hidden"] += int(((hidden.brake > hidden.throttle) & select).sum())
    report = {"checkpoint": str(args.checkpoint), "scenario": args.scenario, "episodes": len(files),
              "rows": counts,
              "share_braking": {kind: {k: round(c[k] / max(c["rows"], 1), 3) for k in ("brakes_full", "brakes_motion_hidden")}
                                for kind, c in counts.items()}}
    text = json.dumps(report, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(args.out.suffix + ".tmp")
        tmp.write_text(text + "\n")
        tmp.replace(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
