"""Shared fixtures of the training tests: a small synthetic dataset in the exact episode format.

Imported by tests/test_training*.py (pytest puts tests/ on sys.path). Torch is kept to one
thread: other engineers share the CPU and the tiny models gain nothing from more.
"""

from __future__ import annotations

import sys
from pathlib import Path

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
