"""Collection is safe to interrupt and to repeat; parallel workers write exactly what a serial run writes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pyarrow.parquet as pq

from collect_fixtures import REPO, run_cli
from stage_sumo.observations.spec import EGO_FEATURES, observation_spec_version_of
from training.checkpoint import load_checkpoint


def episode_files(out):
    return sorted((out / "episodes").glob("*.parquet"))


def temp_files(out):
    return [p for p in list(out.iterdir()) + list((out / "episodes").iterdir()) if ".tmp-" in p.name]


def manifest(out):
    return json.loads((out / "manifest.json").read_text())


def test_killed_run_leaves_a_valid_dataset_and_resumes(tmp_path):
    out = tmp_path / "data"
    args = ["collect", "--driver", "mixed", "--scenario", "right_turn", "--episodes", "6", "--seed", "3",
            "--out", str(out), "--no-progress"]
    env = dict(os.environ, SDL_VIDEODRIVER="dummy")
    proc = subprocess.Popen([sys.executable, "-m", "stage_sumo.cli", *args], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            if (out / "manifest.json").exists() and len(manifest(out)["episodes"]) >= 2:
                break
            time.sleep(0.05)
        else:
            raise AssertionError("collection did not get going")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    killed = manifest(out)
    assert 2 <= len(killed["episodes"]) < 6
    for path in episode_files(out):  # every episode file that exists is complete
        assert pq.read_table(path).num_rows > 0
    for entry in killed["episodes"]:
        assert (out / entry["file"]).is_file()
    finished = {p.name: p.stat().st_mtime_ns for p in episode_files(out)}

    again = run_cli(*args)
    assert again.returncode == 0, again.stderr
    assert "already in" in again.stderr
    final = manifest(out)
    ids = [e["episode_id"] for e in final["episodes"]]
    assert len(ids) == 6 == len(set(ids)) == final["counts"]["episodes"]
    assert len(episode_files(out)) == 6 and not temp_files(out)
    for name, mtime in finished.items():  # finished episodes were skipped, not redone
        assert (out / "episodes" / name).stat().st_mtime_ns == mtime

    third = run_cli(*args)
    assert third.returncode == 0 and "6 of 6 episodes already" in third.stderr
    assert manifest(out) == final
    assert sorted(p.name for p in out.iterdir()) == ["episodes", "manifest.json"]  # no lock file left


def test_two_workers_write_what_one_writes(tmp_path):
    common = ["collect", "--driver", "mixed", "--scenario", "all", "--episodes", "2", "--seed", "11", "--no-progress"]
    serial = run_cli(*common, "--out", str(tmp_path / "serial"), "--workers", "1")
    parallel = run_cli(*common, "--out", str(tmp_path / "parallel"), "--workers", "2")
    assert serial.returncode == 0, serial.stderr
    assert parallel.returncode == 0, parallel.stderr
    a, b = episode_files(tmp_path / "serial"), episode_files(tmp_path / "parallel")
    assert [p.name for p in a] == [p.name for p in b] and len(a) == 6
    for pa_, pb in zip(a, b):
        assert pa_.read_bytes() == pb.read_bytes(), pa_.name
        pd.testing.assert_frame_equal(pd.read_parquet(pa_), pd.read_parquet(pb))
    assert manifest(tmp_path / "serial") == manifest(tmp_path / "parallel")
    assert "scenario" in serial.stdout and "completed" in serial.stdout  # the summary table


def test_drivers_share_a_dataset_and_meet_the_same_traffic(tmp_path):
    out = tmp_path / "data"
    for driver in ("conservative", "aggressive"):
        r = run_cli("collect", "--driver", driver, "--scenario", "straight", "--episodes", "2", "--out", str(out),
                    "--no-progress")
        assert r.returncode == 0, r.stderr
    m = manifest(out)
    assert m["drivers"] == ["aggressive", "conservative"] and m["counts"]["episodes"] == 4
    seeds = {d: sorted(e["seed"] for e in m["episodes"] if e["driver"] == d) for d in m["drivers"]}
    assert seeds["aggressive"] == seeds["conservative"]
    assert "aggressive" in r.stdout and "conservative" in r.stdout  # the summary covers the whole dataset

    refused = run_cli("collect", "--driver", "aggressive", "--aggressiveness", "0.6", "--scenario", "straight",
                      "--episodes", "2", "--out", str(out), "--no-progress")
    assert refused.returncode == 2 and "aggressiveness" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1 and manifest(out) == m
    assert not (out / ".collect.lock").exists()

    before = {p.name: p.stat().st_mtime_ns for p in episode_files(out)}
    redo = run_cli("collect", "--driver", "aggressive", "--aggressiveness", "0.6", "--scenario", "straight",
                   "--episodes", "1", "--out", str(out), "--overwrite", "--no-progress")
    assert redo.returncode == 0, redo.stderr
    m2 = manifest(out)
    assert m2["counts"]["episodes"] == 1 and m2["episodes"][0]["aggressiveness"] == 0.6
    assert len(episode_files(out)) == 1 and episode_files(out)[0].name in before


def test_a_second_collection_into_the_same_dataset_is_refused(tmp_path):
    import pytest

    from stage_sumo.collect.store import DatasetStore
    from stage_sumo.errors import UserError
    from stage_sumo.observations import observation_spec

    first = DatasetStore(tmp_path / "data", observation_spec(), 0.1)
    with pytest.raises(UserError, match="another `stage-sumo collect`"):
        DatasetStore(tmp_path / "data", observation_spec(), 0.1)
    first.close()
    assert not (tmp_path / "data" / ".collect.lock").exists()  # a finished collection leaves no lock file
    DatasetStore(tmp_path / "data", observation_spec(), 0.1)  # free again once the first is gone


def test_resume_recollects_an_episode_whose_file_was_damaged(tmp_path):
    """A file whose body is corrupted (header, footer and schema intact) is not a finished episode."""
    from training_fixtures import damage_column_body

    out = tmp_path / "data"
    args = ["collect", "--driver", "aggressive", "--scenario", "straight", "--episodes", "2", "--out", str(out),
            "--no-progress"]
    first = run_cli(*args)
    assert first.returncode == 0, first.stderr
    recorded = manifest(out)
    for entry in recorded["episodes"]:
        assert entry["bytes"] == (out / entry["file"]).stat().st_size and len(entry["sha256"]) == 64
    victim, intact = episode_files(out)
    original, intact_mtime = victim.read_bytes(), intact.stat().st_mtime_ns
    damage_column_body(victim, "obs_lidar")
    pq.read_schema(victim)  # still looks like a Parquet file

    again = run_cli(*args)
    assert again.returncode == 0, again.stderr
    assert victim.stem in again.stderr and "damaged" in again.stderr and "1 of 2 episodes already" in again.stderr
    assert victim.read_bytes() == original  # re-collected: same seed, same bytes
    assert (out / "episodes" / (victim.name + ".damaged")).is_file()  # kept aside, not deleted
    assert intact.stat().st_mtime_ns == intact_mtime
    assert manifest(out) == recorded


def test_out_defaults_to_data_slash_driver_and_resumes_there(tmp_path):
    """`stage-sumo collect --driver aggressive` (no --out) works, says where the data went, and resumes there."""
    import os

    env = dict(os.environ, SDL_VIDEODRIVER="dummy", PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    args = [sys.executable, "-m", "stage_sumo.cli", "collect", "--driver", "aggressive", "--scenario", "straight",
            "--episodes", "1", "--no-progress"]
    first = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240)
    assert first.returncode == 0, first.stderr
    out = tmp_path / "data" / "aggressive"
    assert manifest(out)["drivers"] == ["aggressive"] and len(episode_files(out)) == 1
    assert f"dataset: {os.path.join('data', 'aggressive')}" in first.stdout
    again = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240)
    assert again.returncode == 0 and "1 of 1 episodes already in data/aggressive" in again.stderr


def test_workers_drive_the_preset_and_aggressiveness_asked_for(tmp_path):
    """--workers 2 with a preset and --aggressiveness: the workers drive exactly what a serial run drives,
    at the asked aggressiveness (not the preset's default), and a different aggressiveness drives differently."""
    common = ["collect", "--driver", "aggressive", "--aggressiveness", "0.9", "--scenario", "left_turn",
              "--episodes", "2", "--seed", "5", "--no-progress"]
    serial = run_cli(*common, "--out", str(tmp_path / "serial"), "--workers", "1")
    parallel = run_cli(*common, "--out", str(tmp_path / "parallel"), "--workers", "2")
    assert serial.returncode == 0, serial.stderr
    assert parallel.returncode == 0, parallel.stderr
    a, b = episode_files(tmp_path / "serial"), episode_files(tmp_path / "parallel")
    assert [p.name for p in a] == [p.name for p in b] and len(a) == 2
    for pa_, pb in zip(a, b):
        assert pa_.read_bytes() == pb.read_bytes(), pa_.name
    m = manifest(tmp_path / "parallel")
    assert m == manifest(tmp_path / "serial")
    assert {(e["driver"], e["aggressiveness"]) for e in m["episodes"]} == {("aggressive", 0.9)}
    for path in b:
        rows = pd.read_parquet(path, columns=["driver", "aggressiveness"])
        assert set(rows["driver"]) == {"aggressive"} and set(rows["aggressiveness"]) == {0.9}
    # The knob is live: the same traffic at another aggressiveness gives other actions.
    low = run_cli("collect", "--driver", "aggressive", "--aggressiveness", "0.2", "--scenario", "left_turn",
                  "--episodes", "1", "--seed", "5", "--no-progress", "--out", str(tmp_path / "low"), "--workers", "1")
    assert low.returncode == 0, low.stderr
    high_first = pd.read_parquet(a[0], columns=["throttle", "brake"])
    low_first = pd.read_parquet(episode_files(tmp_path / "low")[0], columns=["throttle", "brake"])
    assert not high_first.equals(low_first)


def test_observations_like_a_checkpoint_start_a_dataset_in_its_spec(tmp_path):
    """`--observations-like CKPT`: a new folder records the spec the checkpoint was trained on, so a DAgger
    round of it can start a fresh dataset its next round can train on. The bundled model is today's spec; an
    older checkpoint (a tiny model trained on the synthetic dataset: spec 1's shapes, ego [9], 4 BEV channels,
    4 history vehicles, no `history.range_m`) gets its own shapes and the 100 m history it was trained with."""
    from training.synthetic import write_synthetic_data
    from training.train import train
    from training_fixtures import tiny_config

    bundled = str(REPO / "stage_sumo" / "models" / "stage_cpu.pt")
    out = tmp_path / "bundled_spec"
    r = run_cli("collect", "--driver", "normal", "--scenario", "straight", "--episodes", "1", "--out", str(out),
                "--observations-like", bundled, "--no-progress")
    assert r.returncode == 0, r.stderr
    m = manifest(out)
    bundled_spec = load_checkpoint(bundled)["observation_spec"]
    assert m["observation_spec_version"] == observation_spec_version_of(bundled_spec) >= 5
    assert m["observation_spec"]["ego"]["shape"] == bundled_spec["ego"]["shape"]
    assert m["observation_spec"]["history"]["range_m"] == 150.0  # the bundled model's view

    synthetic = write_synthetic_data(tmp_path / "synthetic", episodes=4, steps=30, pairs=50)
    train(synthetic.data_dir, synthetic.pairs_path, tmp_path / "old_run", tiny_config(max_steps=2, eval_interval=2),
          progress=False)
    legacy = str(tmp_path / "old_run" / "last.pt")
    old = tmp_path / "old"
    r = run_cli("collect", "--driver", "normal", "--scenario", "straight", "--episodes", "1", "--out", str(old),
                "--observations-like", legacy, "--no-progress")
    assert r.returncode == 0, r.stderr
    m = manifest(old)
    assert m["observation_spec_version"] == 1 and m["observation_spec"]["ego"]["shape"] == [9]
    table = pq.read_table(episode_files(old)[0], columns=["obs_ego", "obs_bev", "obs_history"]).to_pandas()
    assert len(table.obs_ego.iloc[0]) == 9 and len(table.obs_bev.iloc[0]) == 4 * 64 * 64
    assert len(table.obs_history.iloc[0]) == 5 * 10 * 4
    assert m["observation_spec"]["history"]["range_m"] == 100.0  # it recorded none: 100 m

    # Its shapes with today's 150 m history (a warm start that sees what the expert decides on); the dataset
    # then goes on in that spec, and another range for it is a one-line error.
    wide = tmp_path / "wide"
    r = run_cli("collect", "--driver", "normal", "--scenario", "straight", "--episodes", "1", "--out", str(wide),
                "--observations-like", legacy, "--history-range-m", "150", "--no-progress")
    assert r.returncode == 0, r.stderr
    spec = manifest(wide)["observation_spec"]
    assert spec["ego"]["shape"] == [9] and spec["history"]["range_m"] == 150.0
    assert run_cli("collect", "--driver", "normal", "--scenario", "straight", "--episodes", "2", "--out", str(wide),
                   "--no-progress").returncode == 0
    assert manifest(wide)["observation_spec"] == spec and manifest(wide)["counts"]["episodes"] == 2
    r = run_cli("collect", "--driver", "normal", "--scenario", "straight", "--episodes", "3", "--out", str(wide),
                "--history-range-m", "100", "--no-progress")
    assert r.returncode != 0 and "--history-range-m" in r.stderr and r.stderr.strip().count("\n") == 0

    current = tmp_path / "current"  # a dataset of the current spec is not switched silently
    assert run_cli("collect", "--driver", "normal", "--scenario", "straight", "--episodes", "1", "--out",
                   str(current), "--no-progress").returncode == 0
    before = {p.name: p.read_bytes() for p in sorted(current.rglob("*")) if p.is_file()}
    r = run_cli("collect", "--driver", "normal", "--scenario", "straight", "--episodes", "2", "--out", str(current),
                "--observations-like", legacy, "--no-progress")
    assert r.returncode != 0 and "--observations-like" in r.stderr and str(current) in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    assert {p.name: p.read_bytes() for p in sorted(current.rglob("*")) if p.is_file()} == before
    r = run_cli("collect", "--driver", "normal", "--scenario", "straight", "--episodes", "1", "--out",
                str(tmp_path / "x"), "--observations-like", str(tmp_path / "nowhere.pt"), "--no-progress")
    assert r.returncode != 0 and "nowhere.pt" in r.stderr and r.stderr.strip().count("\n") == 0


def test_a_dataset_started_with_an_earlier_observation_spec_grows_in_that_spec(tmp_path):
    """Collecting into a version-2 dataset (no traffic-signal observations) records version-2 episodes,
    so a DAgger round can extend a dataset that predates the current default spec."""
    import io

    from stage_sumo.collect.runner import CollectConfig, collect
    from stage_sumo.observations import ObservationConfig

    out = tmp_path / "data"
    old = ObservationConfig(traffic_signals=False, junction_features=False)
    collect(CollectConfig(driver="normal", scenarios=("straight",), episodes=1, seed=0, out=out, progress=False,
                          observation=old), stream=io.StringIO())
    assert manifest(out)["observation_spec_version"] == 2

    r = run_cli("collect", "--driver", "aggressive", "--scenario", "straight", "--episodes", "1", "--out", str(out),
                "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "another observation spec" in r.stderr
    m = manifest(out)
    assert m["counts"]["episodes"] == 2 and m["observation_spec_version"] == 2
    assert m["observation_spec"]["ego"]["shape"] == [9] and m["observation_spec"]["bev"]["shape"][0] == 4
    for path in episode_files(out):
        table = pq.read_table(path, columns=["obs_ego", "obs_bev"]).to_pandas()
        assert len(table.obs_ego.iloc[0]) == 9
        assert len(table.obs_bev.iloc[0]) == 4 * 64 * 64

    fresh = run_cli("collect", "--driver", "aggressive", "--scenario", "straight", "--episodes", "1",
                    "--out", str(tmp_path / "new"), "--no-progress")
    assert fresh.returncode == 0, fresh.stderr
    assert manifest(tmp_path / "new")["observation_spec"]["ego"]["shape"] == [len(EGO_FEATURES)]
