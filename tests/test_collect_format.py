"""The episode dataset `stage-sumo collect` writes matches docs/dataset-format.md, column by column."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from collect_fixtures import REPO
from stage_sumo import __version__
from stage_sumo.collect.runner import CollectConfig, collect
from stage_sumo.observations import observation_spec
from stage_sumo.sim.geometry import to_ego_frame

DOC_TYPES = {"string": pa.string(), "int32": pa.int32(), "int64": pa.int64(), "int8": pa.int8(), "uint8": pa.uint8(),
             "float64": pa.float64(), "float32": pa.float32(), "bool": pa.bool_()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("collect_format") / "data"
    config = CollectConfig(driver="normal", scenarios=("left_turn", "straight"), episodes=1, seed=0, out=out,
                           progress=False)
    result = collect(config)
    assert len(result.collected) == 2
    return out


def documented_columns() -> dict[str, str]:
    """column -> type cell, from the 'Episode columns' table of docs/dataset-format.md (the contract)."""
    text = (REPO / "docs" / "dataset-format.md").read_text()
    table = text.split("### Episode columns", 1)[1].split("###", 1)[0]
    columns = {}
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or not cells[0].startswith("`"):
            continue
        for name in re.findall(r"`([a-z_]+)`", cells[0]):
            columns[name] = cells[1]
    return columns


def test_every_documented_column_has_its_type_and_shape(dataset):
    manifest = json.loads((dataset / "manifest.json").read_text())
    spec = manifest["observation_spec"]
    sizes = {e["column"]: math.prod(e["shape"]) for e in spec.values()}
    sizes["target_traj"] = math.prod(manifest["target_spec"]["shape"])
    documented = documented_columns()
    assert len(documented) >= 30
    for entry in manifest["episodes"]:
        schema = pq.read_schema(dataset / entry["file"])
        assert set(schema.names) == set(documented), set(schema.names) ^ set(documented)
        for name, kind in documented.items():
            field_type = schema.field(name).type
            if kind.startswith("fixed_size_list"):
                element = re.search(r"<(\w+)>", kind).group(1)
                assert pa.types.is_fixed_size_list(field_type), name
                assert field_type.value_type == DOC_TYPES[element], name
                assert field_type.list_size == sizes[name], name
            else:
                assert field_type == DOC_TYPES[kind], (name, field_type, kind)


def test_manifest_fields(dataset):
    manifest = json.loads((dataset / "manifest.json").read_text())
    assert manifest["format"] == "stage-sumo-episodes" and manifest["format_version"] == 2
    assert manifest["project_version"] == __version__ and manifest["step_length_s"] == 0.1
    assert manifest["future_steps"] == 10
    assert manifest["observation_spec"] == json.loads(json.dumps(observation_spec()))
    assert manifest["target_spec"]["column"] == "target_traj" and manifest["target_spec"]["shape"] == [10, 2]
    assert manifest["scenarios"] == ["left_turn", "straight"] and manifest["drivers"] == ["normal"]
    episodes = manifest["episodes"]
    assert manifest["seeds"] == sorted(e["seed"] for e in episodes)
    assert manifest["counts"]["episodes"] == 2 and manifest["counts"]["steps"] == sum(e["steps"] for e in episodes)
    assert sum(manifest["counts"]["outcomes"].values()) == 2
    for e in episodes:
        assert e["episode_id"] == f"{e['scenario']}__normal__s{e['seed']:06d}"
        assert e["file"] == f"episodes/{e['episode_id']}.parquet" and e["human"] is False
        assert e["aggressiveness"] == 0.5 and 0 <= e["seed"] < 1_000_000
        assert {"mean_speed_mps", "mean_throttle", "median_gap_m", "lane_changes", "overtakes"} <= set(e["metrics"])
        assert {"entry_speed", "stopped_before_junction", "accepted_gap_s", "max_decel_caused", "min_ttc_s",
                "conflicts"} <= set(e["metrics"])
        assert (e["metrics"]["entry_speed"] is None) == (e["scenario"] == "straight")  # no junction on it


def test_rows_are_consistent_steps_of_one_episode(dataset):
    manifest = json.loads((dataset / "manifest.json").read_text())
    for e in manifest["episodes"]:
        df = pd.read_parquet(dataset / e["file"])
        n = len(df)
        assert n == e["steps"] and n > 50
        assert df["step"].tolist() == list(range(n))
        assert np.allclose(df["t"], df["step"] * 0.1)
        for col, value in (("episode_id", e["episode_id"]), ("scenario", e["scenario"]), ("driver", "normal"),
                           ("outcome", e["outcome"]), ("seed", e["seed"]), ("aggressiveness", 0.5)):
            assert (df[col] == value).all(), col
        assert ((df["steer"] >= -1) & (df["steer"] <= 1) & (df["throttle"] >= 0) & (df["brake"] <= 1)).all()
        assert ((df["progress_fraction"] >= 0) & (df["progress_fraction"] <= 1)).all()
        assert ((df["gap"] > 0) | np.isinf(df["gap"])).all()
        assert df["lane_id"].str.len().gt(0).all()
        ego = np.stack(df["obs_ego"].to_numpy())
        assert np.allclose(ego[:, 0], df["speed"], atol=1e-4) and np.allclose(ego[:, 3], df["lane_offset"], atol=1e-4)
        bev = np.stack(df["obs_bev"].to_numpy()).reshape(n, 5, 64, 64)
        assert set(np.unique(bev)) <= {0, 255} and bev[:, 0].any()


def test_safety_columns_are_finite_where_defined_and_agree_with_the_metrics(dataset):
    manifest = json.loads((dataset / "manifest.json").read_text())
    for e in manifest["episodes"]:
        table = pq.read_table(dataset / e["file"], columns=["min_ttc_s", "max_decel_caused", "conflict"])
        ttc = table["min_ttc_s"].to_numpy(zero_copy_only=False)
        decel = table["max_decel_caused"].to_numpy()
        conflict = table["conflict"].to_numpy(zero_copy_only=False)
        defined = ~np.isnan(ttc)  # null (read as NaN) where nobody was on a collision course
        assert np.isfinite(ttc[defined]).all() and (ttc[defined] >= 0).all()
        assert np.isfinite(decel).all() and (decel >= 0).all()
        assert conflict.dtype == bool
        m = e["metrics"]
        # The episode numbers are the same measures, over the rows and the terminal state.
        assert m["max_decel_caused"] >= decel.max() - 1e-3
        if defined.any():
            assert m["min_ttc_s"] is not None and m["min_ttc_s"] <= ttc[defined].min() + 1e-3
        assert bool(conflict.any()) <= bool(m["conflicts"])


def test_trajectory_target_is_the_future_in_the_ego_frame(dataset):
    manifest = json.loads((dataset / "manifest.json").read_text())
    df = pd.read_parquet(dataset / manifest["episodes"][0]["file"])
    n = len(df)
    xy = df[["x", "y"]].to_numpy()
    target = np.stack(df["target_traj"].to_numpy()).reshape(n, 10, 2)
    valid = df["target_valid"].to_numpy()
    for t in (0, n // 2, n - 12):
        expected = to_ego_frame(xy[t + 1:t + 11], xy[t, 0], xy[t, 1], df["heading"].iloc[t])
        assert np.allclose(target[t], expected, atol=1e-4)
    assert (valid[: n - 10] == 10).all() and valid[-1] == 1 and valid[-3] == 3
    # Past the end the last real position repeats.
    assert np.allclose(target[-1, 1:], target[-1, :1])


def test_readable_by_the_scorer_and_the_trainer(dataset):
    from scoring.dataset import score_dataset

    scores, counts = score_dataset(dataset)
    assert counts["episodes"] == 2 and len(scores) > 0
    training = pytest.importorskip("training.data")
    manifest = training.read_manifest(dataset)
    assert len(manifest["episodes"]) == 2
