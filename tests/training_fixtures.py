"""Shared fixtures of the training tests: a small synthetic dataset in the exact episode format.

Imported by tests/test_training*.py (pytest puts tests/ on sys.path). Torch is kept to one
thread: other engineers share the CPU and the tiny models gain nothing from more.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run from a checkout without `pip install -e .`
    sys.path.insert(0, str(REPO_ROOT))

import torch  # noqa: E402

from training.configuration import StageConfig  # noqa: E402
from training.data import EpisodeDataset, PreferencePairs, load_episode_dataset, load_pairs  # noqa: E402
from training.synthetic import SyntheticData, write_synthetic_data  # noqa: E402

torch.set_num_threads(1)

#: Smaller than the collector's 64x64: also checks that nothing hard-codes the BEV size.
TEST_BEV_SHAPE = (4, 32, 32)


@pytest.fixture(scope="session")
def synthetic_data(tmp_path_factory) -> SyntheticData:
    return write_synthetic_data(tmp_path_factory.mktemp("synthetic"), episodes=6, steps=40,
                                bev_shape=TEST_BEV_SHAPE, pairs=400, seed=0)


@pytest.fixture(scope="module")
def dataset(synthetic_data) -> EpisodeDataset:
    """The synthetic dataset in memory (one copy per test module: a module may not change another's)."""
    return load_episode_dataset(synthetic_data.data_dir)


@pytest.fixture(scope="module")
def pairs(synthetic_data, dataset) -> PreferencePairs:
    return load_pairs(synthetic_data.pairs_path, dataset)


def tiny_config(**overrides) -> StageConfig:
    return StageConfig.preset("tiny", num_threads=1, **overrides)


def damage_column_body(path: Path, column: str) -> None:
    """Flip 64 bytes inside one column's data pages of a Parquet file: header, footer and schema stay intact."""
    import pyarrow.parquet as pq

    metadata = pq.ParquetFile(path).metadata
    group = metadata.row_group(0)
    chunk = next(group.column(i) for i in range(metadata.num_columns)
                 if group.column(i).path_in_schema.startswith(column))
    data = bytearray(path.read_bytes())
    start = chunk.data_page_offset + chunk.total_compressed_size // 4
    data[start: start + 64] = bytes(b ^ 0x5A for b in data[start: start + 64])
    path.write_bytes(bytes(data))


def grown_copy(src, dst, grow: dict[str, int], seed: int = 0):
    """The dataset with elements appended to observations (feature -> how many: vector elements of random
    values, or image channels of random 0/255 pixels; negative: that many cut off a vector's end), as a new spec."""
    shutil.copytree(src, dst)
    manifest = json.loads((dst / "manifest.json").read_text())
    rng = np.random.default_rng(seed)
    for episode in manifest["episodes"]:
        path = dst / episode["file"]
        table = pq.read_table(path)
        for feature, extra in grow.items():
            entry = manifest["observation_spec"][feature]
            shape = [int(v) for v in entry["shape"]]
            image = entry["dtype"] == "uint8"
            values = np.stack(table.column(entry["column"]).to_pylist()).reshape(-1, *shape)
            if extra < 0:
                wide = values[:, :shape[0] + extra]
            elif image:
                wide = np.concatenate([values, 255 * rng.integers(0, 2, (len(values), extra, *shape[1:]))], axis=1)
            else:
                wide = np.concatenate([values, rng.normal(5.0, 2.0, (len(values), extra))], axis=1)
            wide = wide.astype(np.uint8 if image else np.float32)
            flat = pa.array(wide.reshape(-1), pa.uint8() if image else pa.float32())
            column = pa.FixedSizeListArray.from_arrays(flat, int(np.prod(wide.shape[1:])))
            table = table.set_column(table.schema.get_field_index(entry["column"]), entry["column"], column)
        pq.write_table(table, path)
    for feature, extra in grow.items():
        entry = manifest["observation_spec"][feature]
        entry["shape"] = [int(entry["shape"][0]) + extra, *entry["shape"][1:]]
    (dst / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return dst
