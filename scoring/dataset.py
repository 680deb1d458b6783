"""Read an episode dataset (`stage-sumo-episodes` v1) and score every sample in it.

Episode files also hold the policy observations (a BEV raster per step, megabytes
per episode), so only the columns the rule needs are ever read, by Parquet
column projection. Every check fails with one line naming the file and column.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from scoring.errors import ScoringError
from scoring.rules import Rules
from scoring.score import SIGNAL_COLUMNS, TERM_NAMES, score_episode

EPISODES_FORMAT = "stage-sumo-episodes"
EPISODES_READABLE_VERSIONS = (1, 2)
"""Version 2 only added columns this reader does not need (per-step safety), so version 1 reads the same."""


@dataclass(frozen=True)
class EpisodeEntry:
    """One episode as listed in the manifest.

    Attributes:
        episode_id: `<scenario>__<driver>__s<seed:06d>`.
        path: the episode's Parquet file (resolved against DATA_DIR).
        scenario: scenario name, or None when neither the manifest nor the file says.
        driver: driver name, or None likewise.
    """

    episode_id: str
    path: Path
    scenario: str | None
    driver: str | None


def read_manifest(data_dir: str | Path) -> list[EpisodeEntry]:
    """Validate `DATA_DIR/manifest.json` (format, version, episode entries) and list its episodes."""
    data_dir = Path(data_dir)
    manifest = load_manifest(data_dir)
    return [EpisodeEntry(item["episode_id"], data_dir / item["file"], item.get("scenario"), item.get("driver"))
            for item in manifest["episodes"]]


def load_manifest(data_dir: str | Path) -> dict:
    """`DATA_DIR/manifest.json` as a dict, validated: format, version and every episode entry (id, relative
    file that exists, unique ids, string labels). The one reader of the episode manifest: `training` builds
    on it (adding the observation and target specs it needs); errors are one-line ScoringErrors."""
    data_dir = Path(data_dir)
    manifest_path = data_dir / "manifest.json"
    if not data_dir.is_dir():
        raise ScoringError(f"{data_dir}: dataset directory not found (collect one with `stage-sumo collect`)")
    if not manifest_path.is_file():
        raise ScoringError(f"{manifest_path}: manifest not found; is {data_dir} a `stage-sumo collect` output?")
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (ValueError, OSError) as err:
        raise ScoringError(f"{manifest_path}: not valid JSON ({str(err).splitlines()[0]})") from None
    if not isinstance(manifest, dict):
        raise ScoringError(f"{manifest_path}: expected a JSON object")
    if manifest.get("format") != EPISODES_FORMAT:
        raise ScoringError(f"{manifest_path}: key 'format' must be {EPISODES_FORMAT!r}, got {manifest.get('format')!r}")
    if manifest.get("format_version") not in EPISODES_READABLE_VERSIONS:
        raise ScoringError(
            f"{manifest_path}: key 'format_version' must be one of {list(EPISODES_READABLE_VERSIONS)}, "
            f"got {manifest.get('format_version')!r}"
        )
    episodes = manifest.get("episodes")
    if not isinstance(episodes, list):
        raise ScoringError(f"{manifest_path}: key 'episodes' must be a list")
    if not episodes:
        raise ScoringError(f"{manifest_path}: the dataset has no episodes; collect some with `stage-sumo collect` "
                           "(or check that DATA_DIR is the collect --out directory)")
    seen = set()
    for i, item in enumerate(episodes):
        where = f"{manifest_path}: episodes[{i}]"
        if not isinstance(item, dict):
            raise ScoringError(f"{where} must be an object")
        for key in ("episode_id", "file"):
            if not isinstance(item.get(key), str) or not item[key]:
                raise ScoringError(f"{where}: key {key!r} must be a non-empty string")
        episode_id = item["episode_id"]
        if episode_id in seen:
            raise ScoringError(f"{where}: duplicate episode_id {episode_id!r}")
        seen.add(episode_id)
        if Path(item["file"]).is_absolute():
            raise ScoringError(f"{where}: key 'file' must be relative to the dataset directory")
        path = data_dir / item["file"]
        if not path.is_file():
            raise ScoringError(f"{path}: episode file listed in the manifest is missing")
        for key in ("scenario", "driver"):
            value = item.get(key)
            if value is not None and not isinstance(value, str):
                raise ScoringError(f"{where}: key {key!r} must be a string")
    return manifest


def read_episode_signals(entry: EpisodeEntry) -> tuple[pd.DataFrame, str | None, str | None]:
    """The rule's columns of one episode file (projection: nothing else is read).

    Returns `(frame with episode_id, step and SIGNAL_COLUMNS, scenario, driver)`;
    scenario/driver come from the manifest, else from the file's columns.
    """
    path = entry.path
    try:
        parquet = pq.ParquetFile(path)
        schema = parquet.schema_arrow
    except (pa.ArrowException, OSError) as err:
        raise ScoringError(f"{path}: not a readable Parquet file ({_first_line(err)})") from None
    if parquet.metadata.num_rows == 0:
        raise ScoringError(f"{path}: episode file has no rows")
    names = set(schema.names)
    for col in ("episode_id", "step", *SIGNAL_COLUMNS):
        if col not in names:
            raise ScoringError(f"{path}: missing column {col!r}")
    _check_type(path, "episode_id", schema.field("episode_id").type, _is_string, "string")
    _check_type(path, "step", schema.field("step").type, pa.types.is_integer, "integer")
    for col in SIGNAL_COLUMNS:
        _check_type(path, col, schema.field(col).type, _is_number, "float")
    wanted = ["episode_id", "step", *SIGNAL_COLUMNS]
    label_cols = [k for k in ("scenario", "driver") if getattr(entry, k) is None and k in names]
    for col in label_cols:
        _check_type(path, col, schema.field(col).type, _is_string, "string")
    try:
        table = parquet.read(columns=wanted + label_cols)
    except (pa.ArrowException, OSError) as err:
        raise ScoringError(f"{path}: cannot read columns {wanted} ({_first_line(err)})") from None

    ids = pc.unique(table.column("episode_id")).to_pylist()
    if ids != [entry.episode_id]:
        other = next((i for i in ids if i != entry.episode_id), None)
        raise ScoringError(
            f"{path}: column 'episode_id' has {other!r}, but the manifest lists this file as {entry.episode_id!r}"
        )
    labels = {"scenario": entry.scenario, "driver": entry.driver}
    for col in label_cols:
        labels[col] = table.column(col)[0].as_py()
    frame = pd.DataFrame(
        {
            "step": table.column("step").to_numpy(zero_copy_only=False),
            **{
                col: table.column(col).cast(pa.float64()).to_numpy(zero_copy_only=False)
                for col in SIGNAL_COLUMNS
            },
        }
    )
    return frame, labels["scenario"], labels["driver"]


def score_dataset(data_dir: str | Path, rules: Rules | None = None) -> tuple[pd.DataFrame, dict[str, int]]:
    """Score every sample of every episode in a dataset.

    Returns `(scores, counts)`: scores has `episode_id, step, score, *TERM_NAMES,
    scenario, driver`, episodes in manifest order; counts has `episodes`,
    `episodes_too_short` (fewer steps than one window) and `samples`.
    """
    rules = Rules.default() if rules is None else rules
    parts = []
    too_short = 0
    entries = read_manifest(data_dir)
    for entry in entries:
        frame, scenario, driver = read_episode_signals(entry)
        scored = score_episode(frame, rules, source=str(entry.path))
        if scored.empty:
            too_short += 1
            continue
        n = len(scored)
        scored.insert(0, "episode_id", np.full(n, entry.episode_id, dtype=object))
        scored["scenario"] = np.full(n, scenario, dtype=object)
        scored["driver"] = np.full(n, driver, dtype=object)
        parts.append(scored)
    columns = ["episode_id", "step", "score", *TERM_NAMES, "scenario", "driver"]
    if parts:
        scores = pd.concat(parts, ignore_index=True)[columns]
    else:
        text = ("episode_id", "scenario", "driver")
        scores = pd.DataFrame({c: pd.Series(dtype=object if c in text else float) for c in columns})
    for col in ("episode_id", "scenario", "driver"):
        scores[col] = scores[col].astype("string")
    scores["step"] = scores["step"].astype(np.int64)
    counts = {"episodes": len(entries), "episodes_too_short": too_short, "samples": len(scores)}
    return scores, counts


def _check_type(path: Path, col: str, dtype: pa.DataType, ok, expected: str) -> None:
    if not ok(dtype):
        raise ScoringError(f"{path}: column {col!r} has type {dtype}, expected {expected}")


def _is_string(dtype: pa.DataType) -> bool:
    if pa.types.is_dictionary(dtype):
        dtype = dtype.value_type
    is_view = getattr(pa.types, "is_string_view", lambda _: False)  # pyarrow >= 16
    return pa.types.is_string(dtype) or pa.types.is_large_string(dtype) or is_view(dtype)


def _is_number(dtype: pa.DataType) -> bool:
    # Integers are accepted (a hand-made file may store whole m/s); bools are not numbers here.
    return pa.types.is_floating(dtype) or pa.types.is_integer(dtype)


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__
