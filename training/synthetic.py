"""A small synthetic dataset in the exact episode format, for tests and the benchmark.

Not a simulator: a point-mass ego drives along a gently curving road with one lead vehicle.
Each episode has an aggressiveness a in [0, 1] that sets its target speed, throttle use
and following gap, so a style signal exists: the rule-like score (speed, throttle, closeness
of the lead vehicle over the window t..t+9) rises with a, and so do the pair labels.
Writes DATA_DIR (manifest.json + episodes/*.parquet with every column of
docs/dataset-format.md) and PAIRS_DIR/{pairs,scores}.parquet.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

STEP_LENGTH_S = 0.1
BEV_METRES_PER_PX = 0.5
SCENARIOS = ("left_turn", "right_turn", "straight")


@dataclass
class SyntheticData:
    data_dir: Path
    pairs_path: Path
    scores_path: Path


def observation_spec(bev_shape=(4, 64, 64), future_steps: int = 10) -> dict:
    return {
        "bev": {"column": "obs_bev", "shape": list(bev_shape), "dtype": "uint8", "description": "bird's-eye raster"},
        "lidar": {"column": "obs_lidar", "shape": [72], "dtype": "float32", "description": "lidar ranges, m"},
        "ego": {"column": "obs_ego", "shape": [9], "dtype": "float32", "description": "ego state"},
        "route": {"column": "obs_route", "shape": [10, 2], "dtype": "float32", "description": "route points, m"},
        "history": {"column": "obs_history", "shape": [5, 10, 4], "dtype": "float32",
                    "description": "ego + 4 vehicles x 10 steps x (x, y, heading, speed)"},
    }


def _to_ego_frame(points: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """points [N, K, 2] world -> ego frame at each of N origins (x forward, y left)."""
    delta = points - origin[:, None, :]
    cos, sin = np.cos(heading)[:, None], np.sin(heading)[:, None]
    return np.stack([cos * delta[..., 0] + sin * delta[..., 1], -sin * delta[..., 0] + cos * delta[..., 1]], axis=-1)


def _fixed_list(values: np.ndarray, arrow_type: pa.DataType) -> pa.FixedSizeListArray:
    rows = values.shape[0]
    flat = values.reshape(rows, -1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1), type=arrow_type), flat.shape[1])


def _episode(rng: np.random.Generator, aggressiveness: float, steps: int, bev_shape, future_steps: int,
             turn_rate: float) -> dict[str, np.ndarray]:
    target_speed = 4.0 + 10.0 * aggressiveness
    speed = np.empty(steps)
    accel = np.empty(steps)
    speed_now = rng.uniform(2.0, 6.0)
    for t in range(steps):
        accel[t] = np.clip(0.8 * (target_speed - speed_now) + 0.4 * rng.normal(), -4.0, 3.0)
        speed[t] = speed_now
        speed_now = max(0.0, speed_now + STEP_LENGTH_S * accel[t])
    phase = rng.uniform(0, 2 * np.pi)
    yaw_rate = turn_rate + 0.05 * np.sin(np.arange(steps) * 0.1 + phase)
    heading = np.cumsum(yaw_rate) * STEP_LENGTH_S
    position = np.cumsum(np.stack([speed * np.cos(heading), speed * np.sin(heading)], axis=1), axis=0) * STEP_LENGTH_S
    throttle = np.clip(accel / 3.0 + 0.1 + 0.3 * aggressiveness, 0.0, 1.0)
    brake = np.clip(-accel / 4.0, 0.0, 1.0)
    steer = np.clip(yaw_rate * 2.0, -1.0, 1.0)
    lane_offset = 0.2 * np.sin(np.arange(steps) * 0.05 + phase) * (0.5 + aggressiveness)
    heading_error = 0.02 * np.sin(np.arange(steps) * 0.07 + phase)
    gap = np.clip(8.0 + 25.0 * (1.0 - aggressiveness) + rng.normal(0, 1.5, steps), 3.0, 60.0)
    gap = np.where(gap > 50.0, np.inf, gap)
    lead_speed = np.maximum(speed + rng.normal(0, 0.5, steps), 0.0)

    index = np.arange(steps)
    future = np.minimum(index[:, None] + 1 + np.arange(future_steps)[None, :], steps - 1)
    target = _to_ego_frame(position[future], position, heading).astype(np.float32)
    target_valid = np.clip(steps - 1 - index, 0, future_steps).astype(np.int8)
    past = np.maximum(index[:, None] - 9 + np.arange(10)[None, :], 0)
    ego_past = _to_ego_frame(position[past], position, heading)
    history = np.zeros((steps, 5, 10, 4), dtype=np.float32)
    history[:, 0, :, :2] = ego_past
    history[:, 0, :, 2] = heading[past] - heading[:, None]
    history[:, 0, :, 3] = speed[past]
    finite_gap = np.where(np.isfinite(gap), gap, 0.0)
    present = np.isfinite(gap)[:, None]
    history[:, 1, :, 0] = np.where(present, finite_gap[:, None] - (9 - np.arange(10)) * 0.1 * lead_speed[:, None], 0)
    history[:, 1, :, 3] = np.where(present, lead_speed[:, None], 0)

    lidar = np.full((steps, 72), 50.0, dtype=np.float32)
    lidar[:, 18] = lidar[:, 54] = 5.0  # road edges left / right
    for beam in (71, 0, 1):
        lidar[:, beam] = np.where(np.isfinite(gap), np.minimum(gap, 50.0), 50.0)
    route = np.zeros((steps, 10, 2), dtype=np.float32)
    ahead = 5.0 * np.arange(1, 11)
    route[:, :, 0] = ahead[None, :] * np.cos(-heading_error)[:, None]
    route[:, :, 1] = ahead[None, :] * np.sin(-heading_error)[:, None] - lane_offset[:, None]
    progress = np.concatenate([[0.0], np.cumsum(speed[:-1] * STEP_LENGTH_S)])
    progress_fraction = progress / max(progress[-1], 1e-6)
    ego = np.stack([speed, accel, yaw_rate, lane_offset, heading_error, 1.75 - lane_offset, 1.75 + lane_offset,
                    np.full(steps, 13.9), progress_fraction], axis=1).astype(np.float32)

    channels, height, width = bev_shape
    bev = np.zeros((steps, channels, height, width), dtype=np.uint8)
    centre = width // 2
    half_road = max(1, int(3.5 / BEV_METRES_PER_PX))
    bev[:, 0, :, max(0, centre - half_road): centre + half_road] = 255
    if channels > 1:
        bev[:, 1, :, [max(0, centre - half_road), min(width - 1, centre + half_road)]] = 255
    if channels > 2:
        bev[:, 2, : 3 * height // 4, centre] = 255
    if channels > 3:
        ego_row = 3 * height // 4
        for t in np.flatnonzero(np.isfinite(gap)):
            row = ego_row - int(gap[t] / BEV_METRES_PER_PX)
            if 0 <= row - 4 and row + 4 < height:
                bev[t, 3, row - 4: row + 4, centre - 2: centre + 2] = 255
    return dict(speed=speed, accel=accel, yaw_rate=yaw_rate, heading=heading, position=position, throttle=throttle,
                brake=brake, steer=steer, lane_offset=lane_offset, heading_error=heading_error, gap=gap,
                progress=progress, progress_fraction=progress_fraction, target=target, target_valid=target_valid,
                history=history, lidar=lidar, route=route, ego=ego, bev=bev)


def rule_score(speed: np.ndarray, throttle: np.ndarray, gap: np.ndarray, lane_offset: np.ndarray,
               window: int = 10) -> pd.DataFrame:
    """A rule-like aggressiveness score over t..t+window-1 (speed, throttle; gap and lane when close)."""
    steps = len(speed)
    rows = np.minimum(np.arange(steps)[:, None] + np.arange(window)[None, :], steps - 1)
    speed_term = speed[rows].mean(axis=1) / 15.0
    throttle_term = throttle[rows].mean(axis=1)
    close = gap[rows] < 20.0
    gap_term = np.where(close, 5.0 / np.maximum(gap[rows], 1.0), 0.0).mean(axis=1)
    lane_term = np.where(close, np.abs(lane_offset[rows]), 0.0).mean(axis=1)
    return pd.DataFrame({"score": speed_term + throttle_term + gap_term + lane_term, "speed_term": speed_term,
                         "throttle_term": throttle_term, "gap_term": gap_term, "lane_term": lane_term})


def write_synthetic_data(root: str | Path, *, episodes: int = 6, steps: int = 40, bev_shape=(4, 64, 64),
                         future_steps: int = 10, pairs: int = 400, tie_margin: float = 0.02,
                         seed: int = 0) -> SyntheticData:
    """root/data (the episode dataset) and root/pairs/{pairs,scores}.parquet."""
    root = Path(root)
    data_dir, pairs_dir = root / "data", root / "pairs"
    (data_dir / "episodes").mkdir(parents=True, exist_ok=True)
    pairs_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    aggressiveness = rng.permutation(np.linspace(0.0, 1.0, episodes))
    spec = observation_spec(bev_shape, future_steps)
    entries, score_frames, total_steps = [], [], 0
    for number in range(episodes):
        scenario = SCENARIOS[number % len(SCENARIOS)]
        turn_rate = {"left_turn": 0.15, "right_turn": -0.15, "straight": 0.0}[scenario]
        length = int(steps + rng.integers(0, max(1, steps // 4)))
        a = float(aggressiveness[number])
        ep = _episode(rng, a, length, bev_shape, future_steps, turn_rate)
        episode_id = f"{scenario}__mixed__s{number:06d}"
        table = pa.table({
            "episode_id": pa.array([episode_id] * length, pa.string()),
            "step": pa.array(np.arange(length, dtype=np.int32)),
            "t": pa.array(np.arange(length) * STEP_LENGTH_S),
            "scenario": pa.array([scenario] * length, pa.string()),
            "driver": pa.array(["mixed"] * length, pa.string()),
            "aggressiveness": pa.array(np.full(length, a)),
            "seed": pa.array(np.full(length, number, dtype=np.int64)),
            "x": pa.array(ep["position"][:, 0]), "y": pa.array(ep["position"][:, 1]),
            "heading": pa.array(ep["heading"]), "speed": pa.array(ep["speed"]), "accel": pa.array(ep["accel"]),
            "yaw_rate": pa.array(ep["yaw_rate"]),
            "steer": pa.array(ep["steer"].astype(np.float32)), "throttle": pa.array(ep["throttle"].astype(np.float32)),
            "brake": pa.array(ep["brake"].astype(np.float32)),
            "lane_id": pa.array(["E0_0"] * length, pa.string()),
            "lane_offset": pa.array(ep["lane_offset"]), "heading_error": pa.array(ep["heading_error"]),
            "gap": pa.array(ep["gap"]), "progress": pa.array(ep["progress"]),
            "progress_fraction": pa.array(ep["progress_fraction"]),
            "outcome": pa.array(["completed"] * length, pa.string()),
            "obs_bev": _fixed_list(ep["bev"], pa.uint8()),
            "obs_lidar": _fixed_list(ep["lidar"], pa.float32()),
            "obs_ego": _fixed_list(ep["ego"], pa.float32()),
            "obs_route": _fixed_list(ep["route"], pa.float32()),
            "obs_history": _fixed_list(ep["history"], pa.float32()),
            "target_traj": _fixed_list(ep["target"], pa.float32()),
            "target_valid": pa.array(ep["target_valid"]),
        })
        file = f"episodes/{episode_id}.parquet"
        pq.write_table(table, data_dir / file)
        entries.append({"episode_id": episode_id, "file": file, "scenario": scenario, "driver": "mixed",
                        "aggressiveness": a, "seed": number, "steps": length, "outcome": "completed",
                        "human": False})
        score = rule_score(ep["speed"], ep["throttle"], ep["gap"], ep["lane_offset"], future_steps)
        score.insert(0, "step", np.arange(length, dtype=np.int32))
        score.insert(0, "episode_id", episode_id)
        score_frames.append(score)
        total_steps += length
    manifest = {
        "format": "stage-sumo-episodes", "format_version": 1, "project_version": "0.1.0",
        "step_length_s": STEP_LENGTH_S, "future_steps": future_steps, "observation_spec": spec,
        "target_spec": {"column": "target_traj", "shape": [future_steps, 2], "dtype": "float32"},
        "scenarios": sorted({e["scenario"] for e in entries}), "drivers": ["mixed"],
        "seeds": list(range(episodes)),
        "counts": {"episodes": episodes, "steps": total_steps, "outcomes": {"completed": episodes}},
        "episodes": entries,
    }
    (data_dir / "manifest.json").write_text(json.dumps(manifest, indent=2))
    scores = pd.concat(score_frames, ignore_index=True)
    scores_path = pairs_dir / "scores.parquet"
    scores.to_parquet(scores_path, index=False)
    a_rows = rng.integers(0, len(scores), pairs)
    b_rows = rng.integers(0, len(scores), pairs)
    b_rows = np.where(b_rows == a_rows, (b_rows + 1) % len(scores), b_rows)  # the pairs format forbids self-pairs
    score_a, score_b = scores["score"].to_numpy()[a_rows], scores["score"].to_numpy()[b_rows]
    label = np.where(score_a > score_b + tie_margin, 1.0, np.where(score_b > score_a + tie_margin, 0.0, 0.5))
    pairs_frame = pd.DataFrame({
        "a_episode_id": scores["episode_id"].to_numpy()[a_rows], "a_step": scores["step"].to_numpy()[a_rows],
        "b_episode_id": scores["episode_id"].to_numpy()[b_rows], "b_step": scores["step"].to_numpy()[b_rows],
        "score_a": score_a, "score_b": score_b, "label": label,
    })
    pairs_path = pairs_dir / "pairs.parquet"
    pairs_frame.to_parquet(pairs_path, index=False)
    return SyntheticData(data_dir, pairs_path, scores_path)
