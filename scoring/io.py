"""Files the scorer writes and reads back: atomic writes, the pairs file, the scores file.

Writes go to a temporary file in the destination directory and are moved into
place with `os.replace`, so a reader (or a crashed run) never sees half a file,
and an existing output is only replaced when the caller says so.
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from scoring.errors import ScoringError
from scoring.score import LABEL_A, LABEL_B, LABEL_TIE, TERM_NAMES

PAIRS_FORMAT = "stage-sumo-pairs"
PAIRS_FORMAT_VERSION = 1
SCORES_FORMAT = "stage-sumo-scores"
SCORES_FORMAT_VERSION = 1
#: Key of the JSON blob in a Parquet file's schema metadata that names its format.
METADATA_KEY = b"stage-sumo"

PAIR_KEY_COLUMNS = ("a_episode_id", "a_step", "b_episode_id", "b_step")
PAIR_COLUMNS = (*PAIR_KEY_COLUMNS, "score_a", "score_b", "label")
SCORE_COLUMNS = ("episode_id", "step", "score", *TERM_NAMES)
VALID_LABELS = (LABEL_B, LABEL_TIE, LABEL_A)


# -- atomic writes ---------------------------------------------------------------


def refuse_existing(paths: Sequence[Path], overwrite: bool) -> None:
    """Fail before any work if an output exists and `--overwrite` was not given."""
    if overwrite:
        return
    for path in paths:
        if Path(path).exists():
            raise ScoringError(f"{path}: already exists; pass --overwrite to replace it")


def write_atomically(outputs: Sequence[tuple[Path, Callable[[Path], None]]], overwrite: bool = False) -> None:
    """Write several files so that none appears unless all were written.

    Each writer is called with a temporary path next to its destination; only when
    every writer has succeeded are the files moved into place (each move atomic).
    """
    outputs = [(Path(p), writer) for p, writer in outputs]
    refuse_existing([p for p, _ in outputs], overwrite)
    staged: list[tuple[Path, Path]] = []
    path = outputs[0][0] if outputs else Path(".")
    replaced = 0
    try:
        for path, writer in outputs:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.parent / f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
            staged.append((tmp, path))
            writer(tmp)
        for tmp, path in staged:
            os.replace(tmp, path)
            replaced += 1
    except OSError as err:
        reason = err.strerror or str(err)
        done = f"{replaced} earlier output(s) already replaced" if replaced else "nothing was written"
        raise ScoringError(f"{path}: cannot write ({reason}); {done}") from None
    finally:
        for tmp, _ in staged:
            if tmp.exists():
                tmp.unlink()


def _table_with_metadata(df: pd.DataFrame, metadata: dict[str, Any]) -> pa.Table:
    table = pa.Table.from_pandas(df, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta.pop(b"pandas", None)  # readers should not depend on pandas' index bookkeeping
    meta[METADATA_KEY] = json.dumps(metadata, sort_keys=True).encode()
    return table.replace_schema_metadata(meta)


def parquet_writer(df: pd.DataFrame, metadata: dict[str, Any]) -> Callable[[Path], None]:
    """A writer for `write_atomically` that stores `df` with our format metadata."""
    table = _table_with_metadata(df, metadata)
    return lambda path: pq.write_table(table, path)


def text_writer(text: str) -> Callable[[Path], None]:
    return lambda path: Path(path).write_text(text, encoding="utf-8")


def pairs_metadata(**extra: Any) -> dict[str, Any]:
    return {"format": PAIRS_FORMAT, "format_version": PAIRS_FORMAT_VERSION, **extra}


def scores_metadata(**extra: Any) -> dict[str, Any]:
    return {"format": SCORES_FORMAT, "format_version": SCORES_FORMAT_VERSION, **extra}


def write_pairs(pairs: pd.DataFrame, path: str | Path, overwrite: bool = False, **metadata: Any) -> None:
    """Write a pairs file (validated first, so we never write one `read_pairs` would refuse)."""
    path = Path(path)
    pairs = validate_pairs(pairs, str(path))
    write_atomically([(path, parquet_writer(pairs, pairs_metadata(**metadata)))], overwrite)


# -- reading pairs -----------------------------------------------------------------


def read_pairs(path: str | Path) -> pd.DataFrame:
    """Read and validate a pairs file: rule-labelled (`stage-sumo score`) or written by people.

    Accepts Parquet, or CSV for hand-made files (`.csv`). Required columns are
    `a_episode_id, a_step, b_episode_id, b_step, label`; `score_a, score_b` may be
    missing or null (people give labels, not scores). Extra columns (e.g.
    `annotator`, `source`) are kept. A Parquet file that declares a format must
    declare `stage-sumo-pairs` version 1.

    Returns a frame with `PAIR_COLUMNS` first (ids as strings, steps int64,
    scores and label float64), then any extra columns, in file order.
    """
    path = Path(path)
    if not path.is_file():
        raise ScoringError(f"{path}: pairs file not found")
    if path.suffix.lower() == ".csv":
        try:
            df = pd.read_csv(path, dtype={"a_episode_id": str, "b_episode_id": str})
        except (ValueError, OSError, pd.errors.ParserError) as err:
            raise ScoringError(f"{path}: not a readable CSV pairs file ({_first_line(err)})") from None
    else:
        try:
            table = pq.read_table(path)
        except (pa.ArrowException, OSError) as err:
            raise ScoringError(f"{path}: not a readable Parquet file ({_first_line(err)})") from None
        meta = (table.schema.metadata or {}).get(METADATA_KEY)
        if meta is not None:
            try:
                info = json.loads(meta)
            except ValueError:
                raise ScoringError(f"{path}: unreadable '{METADATA_KEY.decode()}' metadata") from None
            if info.get("format") != PAIRS_FORMAT or info.get("format_version") != PAIRS_FORMAT_VERSION:
                raise ScoringError(
                    f"{path}: format is {info.get('format')!r} version {info.get('format_version')!r}, "
                    f"expected {PAIRS_FORMAT!r} version {PAIRS_FORMAT_VERSION}"
                )
        df = table.to_pandas()
    return validate_pairs(df, str(path))


def validate_pairs(df: pd.DataFrame, source: str) -> pd.DataFrame:
    """Check a pairs table column by column; return it normalised (see `read_pairs`)."""
    missing = [c for c in (*PAIR_KEY_COLUMNS, "label") if c not in df.columns]
    if missing:
        raise ScoringError(f"{source}: missing column {missing[0]!r} (a pairs file needs {', '.join(PAIR_COLUMNS)})")
    out = {}
    for side in ("a", "b"):
        col = f"{side}_episode_id"
        values = df[col]
        if len(values) and pd.api.types.infer_dtype(values, skipna=True) not in ("string", "empty"):
            raise ScoringError(f"{source}: column {col!r} must be strings, got {values.dtype}")
        bad = values.isna().to_numpy() | (values.fillna("").astype(str).str.len() == 0).to_numpy()
        if bad.any():
            row = int(np.argmax(bad))
            raise ScoringError(f"{source}: column {col!r} has a missing or empty episode id (row {row})")
        out[col] = values.astype(str)
        col = f"{side}_step"
        out[col] = _integral_column(df[col], col, source)
    for col in ("score_a", "score_b"):
        if col in df.columns:
            values = df[col]
            if values.isna().all():
                out[col] = np.full(len(df), np.nan)
            elif not pd.api.types.is_numeric_dtype(values) or pd.api.types.is_bool_dtype(values):
                raise ScoringError(f"{source}: column {col!r} must be numbers or null, got {values.dtype}")
            else:
                out[col] = values.to_numpy(dtype=np.float64, na_value=np.nan)
        else:
            out[col] = np.full(len(df), np.nan)
    labels = df["label"]
    if not pd.api.types.is_numeric_dtype(labels) or pd.api.types.is_bool_dtype(labels):
        raise ScoringError(f"{source}: column 'label' must be 1, 0 or 0.5, got dtype {labels.dtype}")
    labels = labels.to_numpy(dtype=np.float64, na_value=np.nan)
    bad = ~np.isin(labels, VALID_LABELS)
    if bad.any():
        row = int(np.argmax(bad))
        raise ScoringError(
            f"{source}: column 'label' has {labels[row].item()!r} at row {row}; use 1 (a more aggressive), "
            f"0 (b more aggressive) or 0.5 (tie)"
        )
    out["label"] = labels
    same = (out["a_episode_id"].to_numpy() == out["b_episode_id"].to_numpy()) & (out["a_step"] == out["b_step"])
    if same.any():
        raise ScoringError(f"{source}: row {int(np.argmax(same))} compares a sample with itself")
    result = pd.DataFrame({c: out[c] for c in PAIR_COLUMNS}, index=pd.RangeIndex(len(df)))
    for col in df.columns:
        if col not in result.columns:
            result[col] = df[col].to_numpy()
    return result


def _integral_column(values: pd.Series, col: str, source: str) -> np.ndarray:
    if pd.api.types.is_bool_dtype(values) or not pd.api.types.is_numeric_dtype(values):
        raise ScoringError(f"{source}: column {col!r} must be integer steps, got {values.dtype}")
    arr = values.to_numpy(dtype=np.float64, na_value=np.nan)
    bad = ~np.isfinite(arr) | (arr < 0) | (arr != np.round(arr))
    if bad.any():
        row = int(np.argmax(bad))
        raise ScoringError(f"{source}: column {col!r} has {arr[row].item()!r} at row {row}; steps are integers >= 0")
    return arr.astype(np.int64)


# -- reading scores ----------------------------------------------------------------


def read_scores(path: str | Path) -> pd.DataFrame:
    """Read a `scores.parquet` written by `stage-sumo score` (for analysis or re-pairing)."""
    path = Path(path)
    if not path.is_file():
        raise ScoringError(f"{path}: scores file not found")
    try:
        df = pq.read_table(path).to_pandas()
    except (pa.ArrowException, OSError) as err:
        raise ScoringError(f"{path}: not a readable Parquet file ({_first_line(err)})") from None
    missing = [c for c in SCORE_COLUMNS if c not in df.columns]
    if missing:
        raise ScoringError(f"{path}: missing column {missing[0]!r}")
    return df


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__
