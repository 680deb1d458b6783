"""Does the policy learn the DAgger corrections it was trained on before a junction? (open loop)

    python scripts/measure_junction_corrections.py DATA --checkpoint CKPT --json out.json

Reads the DAgger episodes (`driver == policy`) of DATA at the turns, takes the rows in the last `--window-s`
(6 s) before the ego first enters a junction's internal lane where the policy drove (`executed_action ==
policy`) without braking (executed brake < 0.1) while the shadow expert's label braked (brake > 0.3): the
states where stopping for priority traffic was still a choice and the policy did not make it. It gives the
checkpoint those recorded observations, at the style that corresponds to the expert's aggressiveness
(`style_for_aggressiveness`), and prints what it predicts there against the label and the executed action.
A model that fits its labels brakes on these rows; one that predicts the executed action is copying the
motion in its own history, and closed loop it carries its approach speed into the junction.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from stage_sumo.checkpoints import load_policy_or_fail
from stage_sumo.drivers.recovery import style_for_aggressiveness
from stage_sumo.errors import UserError
from stage_sumo.files import write_json_atomic
from training.data import read_episode_samples, read_manifest
from training.errors import DatasetError

LABEL_BRAKE_MIN = 0.3
EXECUTED_BRAKE_MAX = 0.1


def _junction_corrections(path: Path, spec: dict, window_steps: int) -> tuple[dict, np.ndarray, dict] | None:
    """The observations, styles and recorded controls of one episode's pre-junction brake corrections.

    The light columns pick the rows; the observations (the BEV is most of a file) are read only for an
    episode that has some, by the trainer's own reader."""
    table = pq.read_table(path, columns=["lane_id", "aggressiveness", "brake", "executed_brake", "executed_throttle",
                                         "executed_action"]).to_pandas()
    inside = np.flatnonzero(table.lane_id.str.startswith(":").to_numpy())
    if len(inside) == 0:
        return None
    before = table.iloc[max(0, inside[0] - window_steps):inside[0]]
    rows = before[(before.executed_action == "policy") & (before.brake > LABEL_BRAKE_MIN)
                  & (before.executed_brake < EXECUTED_BRAKE_MAX)]
    if rows.empty:
        return None
    observation, _ = read_episode_samples(path, spec)
    observation = {name: values[rows.index.to_numpy()] for name, values in observation.items()}
    styles = np.array([style_for_aggressiveness(a) for a in rows.aggressiveness])
    recorded = {"label_brake": rows.brake.to_numpy(), "executed_brake": rows.executed_brake.to_numpy(),
                "executed_throttle": rows.executed_throttle.to_numpy()}
    return observation, styles, recorded


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("data", help="a dataset folder (stage-sumo collect) with DAgger episodes")
    parser.add_argument("--checkpoint", help="default: the bundled model")
    parser.add_argument("--scenarios", default="left_turn,left_turn_random,right_turn,right_turn_random",
                        help="scenario names as in the episode files (default: both turns, fixed and generated)")
    parser.add_argument("--window-s", type=float, default=6.0)
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    try:
        data = Path(args.data)
        manifest = read_manifest(data)
        spec = manifest["observation_spec"]
        policy = load_policy_or_fail(args.checkpoint)
    except (UserError, DatasetError) as error:
        print(f"measure_junction_corrections.py: {error}", file=sys.stderr)
        return 2
    window_steps = int(round(args.window_s / float(manifest["step_length_s"])))
    summary: dict = {"checkpoint": args.checkpoint or "bundled", "data": str(data), "window_s": args.window_s,
                     "by_scenario": {}}
    for scenario in args.scenarios.split(","):
        files = sorted((data / "episodes").glob(f"{scenario}__policy__*.parquet"))
        predicted_brake, predicted_throttle, label, executed_brake, executed_throttle = [], [], [], [], []
        episodes = 0
        for path in files:
            found = _junction_corrections(path, spec, window_steps)
            if found is None:
                continue
            observation, styles, recorded = found
            out = policy.act_batch(observation, styles)
            episodes += 1
            predicted_brake.append(out.brake)
            predicted_throttle.append(out.throttle)
            label.append(recorded["label_brake"])
            executed_brake.append(recorded["executed_brake"])
            executed_throttle.append(recorded["executed_throttle"])
        if not episodes:
            summary["by_scenario"][scenario] = {"dagger_episodes": len(files), "episodes_with_rows": 0, "rows": 0}
            print(f"{scenario:18s} {len(files):3d} DAgger episodes, no pre-junction brake corrections")
            continue
        brake, throttle = np.concatenate(predicted_brake), np.concatenate(predicted_throttle)
        s = {"dagger_episodes": len(files), "episodes_with_rows": episodes, "rows": int(len(brake)),
             "label_brake_mean": float(np.concatenate(label).mean()),
             "executed_brake_mean": float(np.concatenate(executed_brake).mean()),
             "executed_throttle_mean": float(np.concatenate(executed_throttle).mean()),
             "predicted_brake_mean": float(brake.mean()), "predicted_throttle_mean": float(throttle.mean()),
             "predicted_brake_over_0_3_share": float(np.mean(brake > LABEL_BRAKE_MIN))}
        summary["by_scenario"][scenario] = s
        print(f"{scenario:18s} {episodes:3d} of {len(files):3d} episodes, {s['rows']:4d} rows: label brake "
              f"{s['label_brake_mean']:.3f}, executed brake {s['executed_brake_mean']:.3f} / throttle "
              f"{s['executed_throttle_mean']:.3f}; predicted brake {s['predicted_brake_mean']:.3f} / throttle "
              f"{s['predicted_throttle_mean']:.3f}; predicted brake > {LABEL_BRAKE_MIN} on "
              f"{100 * s['predicted_brake_over_0_3_share']:.1f} % of the rows")
    if args.json:
        write_json_atomic(args.json, summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
