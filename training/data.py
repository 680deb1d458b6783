"""The episode dataset in memory, the preference pairs, the split and the batch sampler.

Reads the contract in docs/dataset-format.md (format `stage-sumo-episodes`, version 1; the manifest,
pairs and scores through `scoring`'s readers, which own those formats) with
pyarrow column projection; the whole dataset is held in memory (the BEV as uint8).

Per sample (one episode row, step t) the trainer uses:
  observation  every feature of the manifest's `observation_spec`, shaped from it;
  trajectory   `target_traj` [T, 2] (ego frame at t, metres) and `target_valid`, cut where a trained
               policy's own action moved the car (`expert_consistent_valid`);
  controls     steer, throttle, brake at t (the imitation target);
  control window  steer, throttle, brake at t .. t+T-1 (the last row repeated past the end),
               an extra action input of the modality encoder: the aggressiveness rule scores
               the window t .. t+9, so the style encoder sees the controls it is scored on.

Batches are a pure function of (seed, step): every DDP process draws the same global batch
and keeps its own shard, and a resumed run draws exactly the batches it would have drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from training.errors import DatasetError
from training.packed_images import PackedBinaryImages
from training.processing import element_names, is_image_feature

EPISODES_FORMAT = "stage-sumo-episodes"
"""For messages; the manifest's format and version are checked by `scoring.load_manifest`."""
CONTROL_COLUMNS = ("steer", "throttle", "brake")
TIE_LABEL = 0.5
EXECUTED_ACTION_COLUMN = "executed_action"
EXECUTED_CONTROL_COLUMNS = ("executed_steer", "executed_throttle", "executed_brake")
POLICY_EXECUTED = "policy"
"""`executed_action` of a DAgger row: the policy's action moved the car, the label is the shadow expert's."""


@dataclass
class EpisodeDataset:
    """Every sample of every episode, as contiguous arrays (sample i of episode e at offsets[e] + step)."""

    data_dir: Path
    manifest: dict
    observation_spec: dict
    observations: dict[str, np.ndarray | PackedBinaryImages]
    """name -> [N, *shape], dtype from the spec; 0/255 images packed as bits (index them like the array)."""
    trajectory: np.ndarray  # [N, T, 2] float32
    trajectory_valid: np.ndarray  # [N] int64
    controls: np.ndarray  # [N, 3] float32
    control_window: np.ndarray  # [N, T, 3] float32
    episode_ids: list[str]
    episode_offsets: np.ndarray  # [E + 1]
    label_disagreement: np.ndarray | None = None
    """[N] float32: on rows a trained policy executed (DAgger), the largest |label - executed| over the three
    controls, i.e. how wrong the policy was there by its shadow expert; 0 on every other row. None: all 0."""
    brake_shortfall: np.ndarray | None = None
    """[N] float32: on DAgger rows, how much harder the shadow expert braked than the policy did (label brake -
    executed brake, 0 when the policy braked as hard or harder); 0 on every other row. None: all 0."""

    @property
    def num_samples(self) -> int:
        return int(self.episode_offsets[-1])

    @property
    def chunk_size(self) -> int:
        return int(self.trajectory.shape[1])

    def sample_episode(self) -> np.ndarray:
        """[N] episode index of every sample."""
        return np.repeat(np.arange(len(self.episode_ids)), np.diff(self.episode_offsets))

    def sample_index(self, episode_ids: pd.Series, steps: pd.Series) -> np.ndarray:
        """Sample indices of (episode_id, step) rows; -1 where the sample does not exist."""
        position = {eid: i for i, eid in enumerate(self.episode_ids)}
        episode = episode_ids.map(position)
        known = episode.notna().to_numpy()
        episode_index = np.where(known, episode.fillna(0).to_numpy(dtype=np.int64), 0)
        step = pd.to_numeric(steps, errors="coerce").to_numpy(dtype=np.float64)
        length = np.diff(self.episode_offsets)[episode_index]
        ok = known & np.isfinite(step) & (step >= 0) & (step < length) & (step == np.floor(step))
        return np.where(ok, self.episode_offsets[episode_index] + np.where(ok, step, 0).astype(np.int64), -1)

    def gather(self, indices: np.ndarray, images: bool = True) -> dict[str, object]:
        """The raw arrays of some samples (numpy; converted to tensors by the caller).

        `images=False` leaves the image observations out: the normaliser takes no statistics of them, and a
        copy of every BEV of a training split is most of its memory (~9 GB for the split of 490,000 samples
        of spec 5, next to the dataset's own 10 GB: the OOM killer ended such a run on a 24 GB machine)."""
        return {
            "observation": {name: values[indices] for name, values in self.observations.items()
                            if images or not is_image_feature(self.observation_spec[name])},
            "trajectory": self.trajectory[indices],
            "trajectory_valid": self.trajectory_valid[indices],
            "controls": self.controls[indices],
            "control_window": self.control_window[indices],
        }


def read_manifest(data_dir: Path) -> dict:
    """manifest.json, read by `scoring.load_manifest` (format, version, episodes), plus what the trainer needs:
    the observation and target specs."""
    from scoring import ScoringError
    from scoring.dataset import load_manifest

    path = data_dir / "manifest.json"
    try:
        manifest = load_manifest(data_dir)
    except ScoringError as err:
        raise DatasetError(str(err).strip().splitlines()[0]) from None
    for key in ("observation_spec", "target_spec"):
        if key not in manifest:
            raise DatasetError(f"{path}: field {key!r} is missing")
    spec = manifest["observation_spec"]
    if not isinstance(spec, dict) or not spec:
        raise DatasetError(f"{path}: field 'observation_spec' must be a non-empty mapping")
    for name, entry in list(spec.items()) + [("target_spec", manifest["target_spec"])]:
        if not isinstance(entry, dict) or not {"column", "shape"} <= set(entry):
            raise DatasetError(f"{path}: observation {name!r} needs 'column' and 'shape'")
        if not all(isinstance(s, int) and s > 0 for s in entry["shape"]):
            raise DatasetError(f"{path}: observation {name!r} has an invalid shape {entry['shape']!r}")
    target_shape = manifest["target_spec"]["shape"]
    if len(target_shape) != 2 or target_shape[1] != 2:
        raise DatasetError(f"{path}: field 'target_spec.shape' must be [T, 2], got {target_shape!r}")
    return manifest


def control_window(controls: np.ndarray, steps: int) -> np.ndarray:
    """[N, steps, 3]: the controls at t .. t+steps-1 for every step t of one episode, the last row repeated past
    its end. The style encoder's control input (the rule scores the same window); the one definition, used by
    the trainer, `read_episode_samples` and the evaluation's in-memory rollouts alike."""
    controls = np.asarray(controls)
    rows = len(controls)
    return controls[np.minimum(np.arange(rows)[:, None] + np.arange(steps)[None, :], rows - 1)]


def expert_consistent_valid(valid: np.ndarray, executed_action: np.ndarray) -> np.ndarray:
    """`target_valid` of one episode, cut to the future points that the labelled driver's own actions produced.

    Future point k of row t is where the car was after the actions executed at t .. t+k-1. In a DAgger
    episode most of those were the policy's (`executed_action` = `policy`), so the recorded trajectory is
    where the *policy* went, not where the expert labelling the row would have gone: training the
    trajectory head on it teaches the policy its own mistakes (at the straight's slow leader: keep closing
    while the expert label brakes). Point k stays a target only while actions t .. t+k-1 were the label
    or the label plus DART noise (`label`, `perturbed`), so a row the policy executed has no trajectory
    target and a takeover row keeps the points up to the policy's next step. Its control labels are kept.
    """
    valid = np.asarray(valid, dtype=np.int64)
    steps = np.arange(len(valid))
    # the first policy-executed step at or after t (the episode's length if none): run[t] = that - t
    policy_steps = np.where(np.asarray(executed_action) == POLICY_EXECUTED, steps, len(valid))
    next_policy = np.minimum.accumulate(policy_steps[::-1])[::-1]
    return np.minimum(valid, next_policy - steps)


def _fixed_list_to_numpy(column: pa.ChunkedArray, rows: int, shape: tuple[int, ...], dtype: str,
                         file: Path, name: str) -> np.ndarray:
    array = column.combine_chunks()
    if not (pa.types.is_fixed_size_list(array.type) or pa.types.is_list(array.type)
            or pa.types.is_large_list(array.type)):
        raise DatasetError(f"{file}: column {name!r} must be a list column, got {array.type}")
    if array.null_count:
        raise DatasetError(f"{file}: column {name!r} has {array.null_count} null rows")
    flat = array.flatten().to_numpy(zero_copy_only=False)
    size = math.prod(shape)
    if flat.size != rows * size:
        raise DatasetError(f"{file}: column {name!r} holds {flat.size // max(rows, 1)} values per row, "
                           f"the manifest's shape {list(shape)} needs {size}")
    return flat.astype(dtype, copy=False).reshape((rows, *shape))


def _require_columns(path: Path, columns, format_hint: str) -> tuple[set[str], int]:
    """A readable Parquet file that holds every named column, or a DatasetError naming file and column.
    Returns every column name of the file (the optional ones are read when present) and its row count,
    both from the footer (nothing else is read)."""
    try:
        footer = pq.read_metadata(path)
        names = set(footer.schema.to_arrow_schema().names)
    except (pa.ArrowException, OSError) as err:
        raise DatasetError(f"{path}: not a readable Parquet file ({err})") from None
    missing = [c for c in columns if c not in names]
    if missing:
        raise DatasetError(f"{path}: column {missing[0]!r} is missing ({format_hint})")
    return names, int(footer.num_rows)


RECOLLECT_HINT = "run the same `stage-sumo collect` again: it re-records episode files that fail their checksum"
RESCORE_HINT = "run `stage-sumo score` again"


def _read_columns(path: Path, columns: list[str]) -> pa.Table:
    """The named columns of a Parquet file; a damaged body (intact header and footer) is a one-line DatasetError."""
    try:
        return pq.read_table(path, columns=columns)
    except (pa.ArrowException, OSError, KeyError) as err:
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DatasetError(f"{path}: the file's data cannot be read, it is damaged ({reason}); {RECOLLECT_HINT}") from None


def _observation_storage(rows: int, spec_entry: Mapping) -> np.ndarray | PackedBinaryImages:
    """Where a feature's rows are loaded: image observations packed as bits (they are 0/255; see
    `training.packed_images`), everything else one dense array at its final size."""
    shape = tuple(map(int, spec_entry["shape"]))
    dtype = np.dtype(spec_entry.get("dtype", "float32"))
    if is_image_feature(spec_entry) and dtype == np.uint8:
        return PackedBinaryImages(rows, shape)
    return np.empty((rows, *shape), dtype=dtype)


def load_episode_dataset(data_dir: str | Path) -> EpisodeDataset:
    """Read every episode listed in the manifest into memory (only the columns the trainer uses)."""
    data_dir = Path(data_dir)
    manifest = read_manifest(data_dir)
    spec = manifest["observation_spec"]
    target = manifest["target_spec"]
    steps_ahead = int(target["shape"][0])
    columns = ["step", *CONTROL_COLUMNS, target["column"], "target_valid"] + [e["column"] for e in spec.values()]
    # The observation arrays (the BEV is most of the memory) are allocated once at their final size and
    # filled episode by episode: concatenating per-episode chunks at the end held every observation
    # twice (375k rows: 2 x 7.2 GiB of BEV), which ran a 24 GiB machine out of memory in training.
    files = []
    for entry in manifest["episodes"]:
        if not isinstance(entry, dict) or "episode_id" not in entry or "file" not in entry:
            raise DatasetError(f"{data_dir / 'manifest.json'}: every episode needs 'episode_id' and 'file'")
        file = data_dir / entry["file"]
        if not file.is_file():
            raise DatasetError(f"{file}: listed in the manifest but missing")
        names, rows = _require_columns(file, columns, f"dataset format {EPISODES_FORMAT}")
        files.append((entry, file, names, rows))
    total = sum(rows for *_, rows in files)
    parts = {name: _observation_storage(total, e) for name, e in spec.items()}
    trajectories, valids, controls, windows, episode_ids, lengths = [], [], [], [], [], []
    disagreements: list[np.ndarray] = []
    shortfalls: list[np.ndarray] = []
    offset = 0
    for entry, file, names, expected_rows in files:
        # Files from before recovery data have no executed_action column: they executed their labels.
        recovery = EXECUTED_ACTION_COLUMN in names
        table = _read_columns(file, columns + ([EXECUTED_ACTION_COLUMN, *EXECUTED_CONTROL_COLUMNS] if recovery else []))
        rows = table.num_rows
        if rows != expected_rows:
            raise DatasetError(f"{file}: {rows} rows, its footer says {expected_rows}; {RECOLLECT_HINT}")
        if rows == 0:
            continue  # an empty episode contributes nothing; the split checks that enough remain
        step = table.column("step").to_numpy()
        if not np.array_equal(step, np.arange(rows)):
            raise DatasetError(f"{file}: column 'step' must be 0, 1, 2, ... in order")
        for name, spec_entry in spec.items():
            dtype = spec_entry.get("dtype", "float32")
            values = _fixed_list_to_numpy(table.column(spec_entry["column"]), rows, tuple(spec_entry["shape"]),
                                          dtype, file, spec_entry["column"])
            if values.dtype.kind == "f" and not np.isfinite(values).all():
                raise DatasetError(f"{file}: column {spec_entry['column']!r} has NaN or infinite values")
            storage = parts[name]
            if isinstance(storage, PackedBinaryImages):
                if storage.store(offset, values):
                    continue
                storage = parts[name] = storage.dense()  # not 0/255 after all: hold this feature densely
            storage[offset:offset + rows] = values
        offset += rows
        trajectory = _fixed_list_to_numpy(table.column(target["column"]), rows, (steps_ahead, 2), "float32",
                                          file, target["column"])
        if not np.isfinite(trajectory).all():
            raise DatasetError(f"{file}: column {target['column']!r} has NaN or infinite values")
        trajectories.append(trajectory)
        valid = np.clip(table.column("target_valid").to_numpy().astype(np.int64), 0, steps_ahead)
        disagreement = np.zeros(rows, np.float32)
        shortfall = np.zeros(rows, np.float32)
        if recovery:
            executed_action = table.column(EXECUTED_ACTION_COLUMN).to_numpy(zero_copy_only=False)
            valid = expert_consistent_valid(valid, executed_action)
            executed = np.stack([table.column(c).to_numpy().astype(np.float32) for c in EXECUTED_CONTROL_COLUMNS], axis=1)
            labels = np.stack([table.column(c).to_numpy().astype(np.float32) for c in CONTROL_COLUMNS], axis=1)
            policy_rows = np.asarray(executed_action) == POLICY_EXECUTED
            disagreement = np.where(policy_rows, np.abs(labels - executed).max(axis=1), 0.0).astype(np.float32)
            brake = CONTROL_COLUMNS.index("brake")
            shortfall = np.where(policy_rows, np.maximum(labels[:, brake] - executed[:, brake], 0.0),
                                 0.0).astype(np.float32)
        valids.append(valid)
        disagreements.append(disagreement)
        shortfalls.append(shortfall)
        control = np.stack([table.column(c).to_numpy().astype(np.float32) for c in CONTROL_COLUMNS], axis=1)
        if not np.isfinite(control).all():
            raise DatasetError(f"{file}: columns steer/throttle/brake have NaN or infinite values")
        controls.append(control)
        windows.append(control_window(control, steps_ahead))
        episode_ids.append(str(entry["episode_id"]))
        lengths.append(rows)
    if not episode_ids:
        raise DatasetError(f"{data_dir}: every episode file is empty; nothing to train on")
    if len(set(episode_ids)) != len(episode_ids):
        raise DatasetError(f"{data_dir / 'manifest.json'}: episode ids are not unique")
    return EpisodeDataset(
        data_dir=data_dir,
        manifest=manifest,
        observation_spec={name: dict(entry) for name, entry in spec.items()},
        observations=parts,
        trajectory=np.concatenate(trajectories),
        trajectory_valid=np.concatenate(valids),
        controls=np.concatenate(controls),
        control_window=np.concatenate(windows),
        episode_ids=episode_ids,
        episode_offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        label_disagreement=np.concatenate(disagreements),
        brake_shortfall=np.concatenate(shortfalls),
    )


@dataclass
class PreferencePairs:
    """Labelled pairs as sample indices: label 1.0 = a more aggressive, 0.0 = b, 0.5 = tie."""

    a: np.ndarray  # [P] int64
    b: np.ndarray  # [P] int64
    label: np.ndarray  # [P] float32

    def __len__(self) -> int:
        return int(self.a.shape[0])

    def subset(self, keep: np.ndarray) -> "PreferencePairs":
        return PreferencePairs(self.a[keep], self.b[keep], self.label[keep])


def _scoring_reader(reader, path: Path) -> pd.DataFrame:
    """A file in a format `scoring` owns, read by scoring's own reader (one reader per format); its errors
    become DatasetErrors. A body damaged behind an intact footer is a one-line error here too."""
    from scoring import ScoringError

    try:
        return reader(path)
    except ScoringError as err:
        raise DatasetError(str(err).strip().splitlines()[0]) from None
    except (pa.ArrowException, OSError) as err:
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DatasetError(f"{path}: the file's data cannot be read, it is damaged ({reason}); {RESCORE_HINT}") from None


def load_pairs(path: str | Path, dataset: EpisodeDataset, include_ties: bool = False) -> PreferencePairs:
    """pairs.parquet (format `stage-sumo-pairs` v1, read by `scoring.read_pairs`) -> sample indices; every pair
    must exist in the dataset."""
    from scoring import read_pairs

    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: pairs file not found (make one with `stage-sumo score`)")
    frame = _scoring_reader(read_pairs, path)
    if frame.empty:
        raise DatasetError(f"{path}: the pairs file has no pairs")
    label = frame["label"].to_numpy(dtype=np.float64)
    a = dataset.sample_index(frame["a_episode_id"], frame["a_step"])
    b = dataset.sample_index(frame["b_episode_id"], frame["b_step"])
    absent = (a < 0) | (b < 0)
    if absent.any():
        row = int(np.flatnonzero(absent)[0])
        side = "a" if a[row] < 0 else "b"
        raise DatasetError(
            f"{path}: {int(absent.sum())} pairs refer to samples not in {dataset.data_dir} (first: row {row}, "
            f"{side}_episode_id={frame[f'{side}_episode_id'].iloc[row]!r} {side}_step={int(frame[f'{side}_step'].iloc[row])}); "
            "score the same data directory you train on")
    keep = label != TIE_LABEL if not include_ties else np.ones(len(label), dtype=bool)
    if not (label != TIE_LABEL).any():
        raise DatasetError(f"{path}: every pair is a tie (label 0.5); the style value needs pairs with a preference")
    return PreferencePairs(a[keep].astype(np.int64), b[keep].astype(np.int64), label[keep].astype(np.float32))


def load_sample_scores(path: str | Path, dataset: EpisodeDataset) -> np.ndarray:
    """scores.parquet (read by `scoring.read_scores`) -> [N] aggressiveness score per sample.

    Steps the scorer left out (e.g. the last steps, without a full rule window) take the
    nearest scored step of their episode. An episode shorter than one rule window (a conflict at
    the first step ends one after a single step) has no score at all: the median score stands in
    (the middle, "normal" class: no evidence either way). Any longer episode without a score is an
    error: the scores are of another data directory.
    """
    from scoring import read_scores

    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: scores file not found; cvae-discrete needs the scores.parquet that "
                           "`stage-sumo score` writes (pass it with --scores)")
    frame = _scoring_reader(read_scores, path)
    index = dataset.sample_index(frame["episode_id"].astype(str), frame["step"])
    score = pd.to_numeric(frame["score"], errors="coerce").to_numpy(dtype=np.float64)
    ok = (index >= 0) & np.isfinite(score)
    per_sample = np.full(dataset.num_samples, np.nan)
    per_sample[index[ok]] = score[ok]
    series = pd.Series(per_sample)
    episode = dataset.sample_episode()
    filled = series.groupby(episode).transform(lambda s: s.ffill().bfill()).to_numpy().copy()
    if np.isnan(filled).any():
        lengths = np.diff(dataset.episode_offsets)
        window = _rule_window(path)
        unscored = episode[np.flatnonzero(np.isnan(filled))]
        long_enough = [int(e) for e in unscored if lengths[e] >= window]
        if long_enough:
            first = dataset.episode_ids[long_enough[0]]
            raise DatasetError(f"{path}: episode {first!r} has no scores; score the same data directory you train on")
        filled[np.isnan(filled)] = float(np.nanmedian(filled))
    return filled


def _rule_window(scores_path: Path) -> int:
    """Steps of one rule window: from the rules.yaml `stage-sumo score` wrote beside the scores, else the default."""
    from scoring.rules import Rules

    rules = scores_path.parent / "rules.yaml"
    return int((Rules.from_yaml(rules) if rules.is_file() else Rules()).window_steps)


def style_class_thresholds(scores: np.ndarray) -> tuple[float, float]:
    """The score terciles (33.3rd and 66.7th percentiles) over the training split."""
    low, high = np.quantile(scores, [1.0 / 3.0, 2.0 / 3.0])
    return float(low), float(high)


def style_classes(scores: np.ndarray, thresholds: tuple[float, float]) -> np.ndarray:
    """0 conservative (< low tercile), 1 normal, 2 aggressive (>= high tercile)."""
    return np.digitize(scores, thresholds).astype(np.int64)


@dataclass
class DatasetSplit:
    """Episode-level train / validation split and the pairs that fall in each."""

    train_episodes: list[str]
    val_episodes: list[str]
    train_samples: np.ndarray  # sample indices
    val_samples: np.ndarray
    train_pairs: PreferencePairs | None = None
    val_pairs: PreferencePairs | None = None


def split_dataset(dataset: EpisodeDataset, val_fraction: float, seed: int,
                  pairs: PreferencePairs | None = None) -> DatasetSplit:
    """Hold out whole episodes (seeded), so validation samples are never neighbours of training ones.

    A pair is a training pair when both its samples are training samples; a validation pair
    when at least one is a validation sample (with random pairs across episodes, pairs with
    both samples held out would be only val_fraction**2 of them).
    """
    count = len(dataset.episode_ids)
    if count < 2:
        raise DatasetError(f"{dataset.data_dir}: {count} non-empty episode; need at least 2 for a "
                           "train / validation split (collect more episodes)")
    order = np.random.default_rng([seed, 7]).permutation(count)
    val_count = min(count - 1, max(1, int(round(val_fraction * count))))
    is_val_episode = np.zeros(count, dtype=bool)
    is_val_episode[order[:val_count]] = True
    is_val_sample = is_val_episode[dataset.sample_episode()]
    split = DatasetSplit(
        train_episodes=[e for e, v in zip(dataset.episode_ids, is_val_episode) if not v],
        val_episodes=[e for e, v in zip(dataset.episode_ids, is_val_episode) if v],
        train_samples=np.flatnonzero(~is_val_sample),
        val_samples=np.flatnonzero(is_val_sample),
    )
    if pairs is not None:
        in_val = is_val_sample[pairs.a] | is_val_sample[pairs.b]
        split.train_pairs = pairs.subset(~in_val)
        split.val_pairs = pairs.subset(in_val)
        if len(split.train_pairs) == 0 or not (split.train_pairs.label != TIE_LABEL).any():
            raise DatasetError(f"{dataset.data_dir}: no preference pair has both samples in the training split "
                               "(score more pairs, or lower val_fraction)")
    return split


@dataclass
class BatchPlan:
    """Which samples one process puts in its forward pass at one step, and the global counts."""

    samples: np.ndarray  # [B_local] sample indices: pair a samples, pair b samples, then random samples
    num_pairs: int  # local pairs: pair k compares samples[k] and samples[num_pairs + k]
    pair_label: np.ndarray  # [num_pairs]
    latent_noise: np.ndarray  # [B_local, latent] standard normal
    global_samples: int
    global_pairs: int
    global_trajectory_points: int  # real (x, y) points over the global batch


class BatchSampler:
    """Global batches as a pure function of (seed, step), sharded round-robin over processes."""

    def __init__(self, dataset: EpisodeDataset, samples: np.ndarray, pairs: PreferencePairs | None,
                 batch_size: int, pairs_per_batch: int, latent_dim: int, seed: int,
                 rank: int = 0, world_size: int = 1, sample_weights: np.ndarray | None = None):
        """`sample_weights` ([len(samples)], > 0): the random samples are drawn in proportion to them
        (`correction_sample_weights`); None draws them uniformly (the exact draws of a run without weights)."""
        if len(samples) == 0:
            raise DatasetError(f"{dataset.data_dir}: the training split is empty")
        if batch_size < world_size:
            raise DatasetError(f"batch_size {batch_size} is smaller than the number of processes {world_size}")
        self.dataset = dataset
        self.samples = samples
        self.pairs = pairs if pairs_per_batch > 0 else None
        self.pairs_per_batch = pairs_per_batch if self.pairs is not None else 0
        self.random_per_batch = batch_size - 2 * self.pairs_per_batch
        self.latent_dim = latent_dim
        self.seed = seed
        self.rank = rank
        self.world_size = world_size
        self._cumulative = None
        if sample_weights is not None:
            weights = np.asarray(sample_weights, dtype=np.float64)
            if weights.shape != (len(samples),) or not (np.isfinite(weights).all() and (weights > 0).all()):
                raise DatasetError("sample_weights must be one finite weight > 0 per training sample")
            self._cumulative = np.cumsum(weights) / weights.sum()

    def plan(self, step: int) -> BatchPlan:
        rng = np.random.default_rng([self.seed, step, 11])
        pair_rows = np.zeros(0, dtype=np.int64)
        if self.pairs is not None:
            pair_rows = rng.integers(0, len(self.pairs), size=self.pairs_per_batch)
        if self._cumulative is None:
            random_samples = self.samples[rng.integers(0, len(self.samples), size=self.random_per_batch)]
        else:
            drawn = np.searchsorted(self._cumulative, rng.random(self.random_per_batch), side="right")
            random_samples = self.samples[np.minimum(drawn, len(self.samples) - 1)]
        noise_rng = np.random.default_rng([self.seed, step, 13])
        noise_a = noise_rng.standard_normal((self.pairs_per_batch, self.latent_dim), dtype=np.float32)
        noise_b = noise_rng.standard_normal((self.pairs_per_batch, self.latent_dim), dtype=np.float32)
        noise_r = noise_rng.standard_normal((self.random_per_batch, self.latent_dim), dtype=np.float32)
        global_a = self.pairs.a[pair_rows] if self.pairs is not None else pair_rows
        global_b = self.pairs.b[pair_rows] if self.pairs is not None else pair_rows
        global_all = np.concatenate([global_a, global_b, random_samples])
        shard = slice(self.rank, None, self.world_size)
        local_pairs = pair_rows[shard]
        samples = np.concatenate([global_a[shard], global_b[shard], random_samples[shard]])
        return BatchPlan(
            samples=samples,
            num_pairs=len(local_pairs),
            pair_label=self.pairs.label[local_pairs] if self.pairs is not None else np.zeros(0, np.float32),
            latent_noise=np.concatenate([noise_a[shard], noise_b[shard], noise_r[shard]]),
            global_samples=len(global_all),
            global_pairs=len(pair_rows),
            global_trajectory_points=int(self.dataset.trajectory_valid[global_all].sum()),
        )


def correction_sample_weights(dataset: EpisodeDataset, samples: np.ndarray, weight: float,
                              threshold: float) -> np.ndarray | None:
    """The `BatchSampler` weights of `StageConfig.correction_weight`: `weight` on the DAgger corrections among
    `samples` (label_disagreement > threshold), 1 elsewhere; None when nothing is weighted (uniform draws)."""
    if weight == 1.0 or dataset.label_disagreement is None:
        return None
    corrections = dataset.label_disagreement[samples] > threshold
    if not corrections.any():
        return None
    return np.where(corrections, float(weight), 1.0)


def label_onsets(dataset: EpisodeDataset, window_steps: int, threshold: float) -> np.ndarray:
    """[N] bool: rows whose expert label differs from the label `window_steps` rows earlier in the same
    episode by more than `threshold` in any control (the first `window_steps` rows of an episode: False)."""
    rows = np.arange(dataset.num_samples)
    earlier = rows - window_steps
    inside = earlier >= dataset.episode_offsets[dataset.sample_episode()]
    change = np.abs(dataset.controls - dataset.controls[np.maximum(earlier, 0)]).max(axis=1)
    return inside & (change > threshold)


GIVE_WAY_FEATURES = ("junction_m", "priority_arrival_s", "junction_give_way")
"""The ego-vector elements (observation spec 5) that `give_way_stops` reads, found by name in the spec."""


def give_way_stops(dataset: EpisodeDataset, distance_m: float, arrival_s: float, brake_threshold: float) -> np.ndarray:
    """[N] bool: rows where the expert brakes (label brake > `brake_threshold`) short of a give-way conflict
    area (0 < junction_m < `distance_m`) with a vehicle it must give way to under `arrival_s` away.

    The fixed left turn's failures are policies that creep in on a 1-2.5 s gap a few metres short of the
    area where their teacher says brake (docs/results/issue11, tenth session); such rows are ~0.8 % of a
    dataset. Raises DatasetError when the ego vector does not name the junction features."""
    ego = dataset.observation_spec.get("ego")
    names = element_names(ego) if ego is not None else []
    missing = [f for f in GIVE_WAY_FEATURES if f not in names]
    if missing or len(names) != int(np.prod(ego["shape"])):
        raise DatasetError(f"{dataset.data_dir}: give_way_weight needs the ego features {', '.join(GIVE_WAY_FEATURES)} "
                           "(observation spec 5); this dataset's ego vector does not name them")
    values = dataset.observations["ego"]
    distance, arrival, give_way = (values[:, names.index(f)] for f in GIVE_WAY_FEATURES)
    brake = dataset.controls[:, CONTROL_COLUMNS.index("brake")]
    return (give_way > 0.5) & (distance > 0.0) & (distance < distance_m) & (arrival < arrival_s) & (brake > brake_threshold)


def sample_weights(dataset: EpisodeDataset, samples: np.ndarray, correction_weight: float,
                   correction_threshold: float, onset_weight: float = 1.0, onset_threshold: float = 0.2,
                   onset_window_steps: int = 5, brake_correction_weight: float = 1.0, give_way_weight: float = 1.0,
                   give_way_distance_m: float = 8.0, give_way_arrival_s: float = 3.0) -> np.ndarray | None:
    """The `BatchSampler` weights of a config: the correction weight (`correction_sample_weights`) times
    `onset_weight` on the `label_onsets` rows times `brake_correction_weight` on the brake corrections
    (`brake_shortfall` > correction_threshold) times `give_way_weight` on the `give_way_stops` (label brake >
    correction_threshold); None when nothing is weighted (uniform draws)."""
    def times(weights: np.ndarray | None, rows: np.ndarray, weight: float) -> np.ndarray | None:
        if not rows.any():
            return weights
        return (1.0 if weights is None else weights) * np.where(rows, float(weight), 1.0)

    weights = correction_sample_weights(dataset, samples, correction_weight, correction_threshold)
    if onset_weight != 1.0:
        weights = times(weights, label_onsets(dataset, onset_window_steps, onset_threshold)[samples], onset_weight)
    if brake_correction_weight != 1.0 and dataset.brake_shortfall is not None:
        weights = times(weights, dataset.brake_shortfall[samples] > correction_threshold, brake_correction_weight)
    if give_way_weight != 1.0:
        stops = give_way_stops(dataset, give_way_distance_m, give_way_arrival_s, correction_threshold)
        weights = times(weights, stops[samples], give_way_weight)
    return weights


def read_episode_samples(path: str | Path, observation_spec: Mapping[str, Mapping],
                         chunk_size: int = 10) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """One recorded episode file -> (observation batch, action batch) for `Policy.encode_style`.

    The action batch is {"trajectory": target_traj [N, T, 2], "controls": steer/throttle/brake at
    t..t+T-1 [N, T, 3]}, the same action inputs the trainer gives the style encoder.
    """
    path = Path(path)
    columns = ["step", *CONTROL_COLUMNS, "target_traj"] + [e["column"] for e in observation_spec.values()]
    table = _read_columns(path, columns)
    rows = table.num_rows
    observation = {name: _fixed_list_to_numpy(table.column(e["column"]), rows, tuple(e["shape"]),
                                              e.get("dtype", "float32"), path, e["column"])
                   for name, e in observation_spec.items()}
    trajectory = _fixed_list_to_numpy(table.column("target_traj"), rows, (chunk_size, 2), "float32", path,
                                      "target_traj")
    control = np.stack([table.column(c).to_numpy().astype(np.float32) for c in CONTROL_COLUMNS], axis=1)
    return observation, {"trajectory": trajectory, "controls": control_window(control, chunk_size)}
