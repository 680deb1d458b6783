"""The episode dataset contract (format `stage-sumo-episodes`, version 2): ids, seeds, schema, manifest.

The single writer-side definition of docs/dataset-format.md; readers
(`scoring`, `training`) validate against the same document.
"""

from __future__ import annotations

import hashlib
import math
import re

import pyarrow as pa

from stage_sumo.observations import ObservationConfig, observation_spec

FORMAT = "stage-sumo-episodes"
FORMAT_VERSION = 2
"""2 added the per-step safety columns `min_ttc_s`, `max_decel_caused`, `conflict`; the readers
(`scoring.load_manifest`, `EPISODES_READABLE_VERSIONS`) accept 1 and 2."""
FUTURE_STEPS = 10
"""Length of the trajectory target: the ego's next 10 positions, i.e. 1 s at 10 Hz (as the paper)."""
EPISODE_METADATA_KEY = b"stage_sumo.episode"
"""Parquet key-value metadata holding the episode's manifest entry, so a file alone can rebuild its entry."""
SEED_RANGE = 1_000_000
"""Episode seeds are six-digit numbers, so episode ids read `..._s000123`."""
EPISODE_ID_RE = re.compile(r"^(?P<scenario>.+)__(?P<driver>[A-Za-z0-9_-]+?)__s(?P<seed>\d{6,})$")

SCALAR_COLUMNS: tuple[tuple[str, pa.DataType], ...] = (
    ("episode_id", pa.string()),
    ("step", pa.int32()),
    ("t", pa.float64()),
    ("scenario", pa.string()),
    ("driver", pa.string()),
    ("aggressiveness", pa.float64()),
    ("seed", pa.int64()),
    ("x", pa.float64()),
    ("y", pa.float64()),
    ("heading", pa.float64()),
    ("speed", pa.float64()),
    ("accel", pa.float64()),
    ("yaw_rate", pa.float64()),
    ("steer", pa.float32()),
    ("throttle", pa.float32()),
    ("brake", pa.float32()),
    ("executed_steer", pa.float32()),
    ("executed_throttle", pa.float32()),
    ("executed_brake", pa.float32()),
    ("executed_action", pa.string()),
    ("lane_id", pa.string()),
    ("lane_offset", pa.float64()),
    ("heading_error", pa.float64()),
    ("gap", pa.float64()),
    ("progress", pa.float64()),
    ("progress_fraction", pa.float64()),
    ("outcome", pa.string()),
    ("min_ttc_s", pa.float64()),
    ("max_decel_caused", pa.float64()),
    ("conflict", pa.bool_()),
)
SAFETY_COLUMNS = ("min_ttc_s", "max_decel_caused", "conflict")
"""Added in version 2 (docs/safety.md); `min_ttc_s` is null where no vehicle is on a collision course."""
TARGET_COLUMN = "target_traj"
TARGET_VALID_COLUMN = "target_valid"


def episode_id(scenario: str, driver: str, seed: int) -> str:
    return f"{scenario}__{driver}__s{int(seed):06d}"


def episode_seed(base_seed: int, scenario: str, index: int, taken: set[int]) -> int:
    """The seed of episode `index` of a scenario, derived from (--seed, scenario, index).

    A hash (not base_seed + index) so that neighbouring --seed values do not
    share episodes and different scenarios get unrelated streams; every driver
    gets the same seeds, i.e. the same traffic, which pairs episodes of different
    styles. `taken` holds the seeds of indices < index: on a (rare) six-digit
    collision the hash is rehashed, deterministically.
    """
    attempt = 0
    while True:
        key = f"{int(base_seed)}:{scenario}:{int(index)}:{attempt}".encode()
        seed = int.from_bytes(hashlib.sha256(key).digest()[:8], "big") % SEED_RANGE
        if seed not in taken:
            return seed
        attempt += 1


def target_spec() -> dict:
    return {"column": TARGET_COLUMN, "shape": [FUTURE_STEPS, 2], "dtype": "float32",
            "description": (f"ego centre at t+1 ... t+{FUTURE_STEPS} in the ego frame at t (x forward, y left), m; "
                            "past the episode end the last position is repeated (see target_valid)")}


def arrow_schema(obs_config: ObservationConfig | None = None) -> pa.Schema:
    """The episode file schema: scalar columns, one fixed-size list per observation, the target."""
    spec = observation_spec(obs_config)
    fields = [pa.field(name, dtype) for name, dtype in SCALAR_COLUMNS]
    for entry in spec.values():
        fields.append(pa.field(entry["column"], pa.list_(_arrow_dtype(entry["dtype"]), math.prod(entry["shape"]))))
    fields.append(pa.field(TARGET_COLUMN, pa.list_(pa.float32(), FUTURE_STEPS * 2)))
    fields.append(pa.field(TARGET_VALID_COLUMN, pa.int8()))
    return pa.schema(fields)


def _arrow_dtype(name: str) -> pa.DataType:
    return {"uint8": pa.uint8(), "float32": pa.float32(), "float64": pa.float64()}[name]
