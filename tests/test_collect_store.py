"""The dataset directory (stage_sumo/collect/store.py).

First a collection killed at the worst moments: during an episode write, and between writing an episode
file and the manifest (real `stage-sumo collect` processes, killed with SIGKILL at a chosen point). Then the
store in this process (fast; also what the mutation tester links to store.py): the manifest a reader
relies on, --out checks, the lock, resume bookkeeping and damaged files. Expected values are the
documented ones (docs/dataset-format.md) or computed independently (hashlib), never by the store."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from collect_fixtures import REPO, run_cli

ARGS = ["collect", "--driver", "normal", "--scenario", "straight", "--episodes", "3", "--seed", "21", "--no-progress"]

# Runs the real CLI; the N-th call of HOOK kills the process (SIGKILL: no clean-up runs).
KILLER = textwrap.dedent("""
    import os, pathlib, signal, sys
    from stage_sumo.collect import store
    from stage_sumo.cli import main

    hook, n = sys.argv[1], int(sys.argv[2])
    calls = [0]
    if hook == "write":        # the kill lands in the middle of writing an episode file to disk
        real_write = pathlib.Path.write_bytes
        def write_bytes(self, data):
            if ".parquet" in self.name:
                calls[0] += 1
                if calls[0] == n:
                    real_write(self, data[: len(data) // 2])
                    os.kill(os.getpid(), signal.SIGKILL)
            return real_write(self, data)
        pathlib.Path.write_bytes = write_bytes
    else:                      # the episode file is in place, the manifest not yet rewritten
        real_add = store.DatasetStore.add
        def add(self, entry):
            calls[0] += 1
            if calls[0] == n:
                os.kill(os.getpid(), signal.SIGKILL)
            return real_add(self, entry)
        store.DatasetStore.add = add
    sys.exit(main(sys.argv[3:]))
""")


def _killed_run(out, hook: str, n: int) -> None:
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy")
    proc = subprocess.run([sys.executable, "-c", KILLER, hook, str(n), *ARGS, "--out", str(out)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == -9, (proc.returncode, proc.stderr[-2000:])


def _manifest(out) -> dict:
    return json.loads((out / "manifest.json").read_text())


def _episode_files(out):
    return sorted((out / "episodes").glob("*.parquet"))


def _resume_and_check(out) -> tuple[dict, str]:
    """Run the same command again: it finishes the dataset, every listed episode complete, no temp files."""
    again = run_cli(*ARGS, "--out", str(out))
    assert again.returncode == 0, again.stderr
    final = _manifest(out)
    assert final["counts"]["episodes"] == 3 and len(_episode_files(out)) == 3
    for entry in final["episodes"]:
        assert pq.read_table(out / entry["file"]).num_rows == entry["steps"]
    leftovers = [p.name for p in list(out.iterdir()) + list((out / "episodes").iterdir()) if ".tmp-" in p.name]
    assert not leftovers
    return final, again.stderr


def test_a_kill_during_an_episode_write_leaves_no_partial_episode(tmp_path):
    out = tmp_path / "data"
    _killed_run(out, "write", 2)  # the first episode is written, the kill lands half-way through the second
    manifest = _manifest(out)
    assert len(manifest["episodes"]) == 1
    files = _episode_files(out)
    assert [p.name for p in files] == [manifest["episodes"][0]["file"].split("/")[-1]]  # the half file is not one
    assert pq.read_table(files[0]).num_rows == manifest["episodes"][0]["steps"]
    first_mtime = files[0].stat().st_mtime_ns
    _, stderr = _resume_and_check(out)
    assert "1 of 3 episodes already" in stderr
    assert files[0].stat().st_mtime_ns == first_mtime  # the finished episode was kept, not redone


def test_an_episode_written_just_before_a_kill_is_adopted_not_redone(tmp_path):
    out = tmp_path / "data"
    _killed_run(out, "add", 2)  # episode 2 is on disk, the manifest still lists episode 1 only
    assert len(_manifest(out)["episodes"]) == 1
    files = _episode_files(out)
    assert len(files) == 2
    mtimes = {p.name: p.stat().st_mtime_ns for p in files}
    final, stderr = _resume_and_check(out)
    assert "2 of 3 episodes already" in stderr
    for name, mtime in mtimes.items():
        assert (out / "episodes" / name).stat().st_mtime_ns == mtime, name
    listed = {e["file"].split("/")[-1] for e in final["episodes"]}
    assert set(mtimes) <= listed


# -- the store in this process (fast; also what the mutation tester links to store.py) -------------------
import hashlib  # noqa: E402
import io  # noqa: E402

from stage_sumo import __version__  # noqa: E402
from stage_sumo.collect.format import EPISODE_METADATA_KEY  # noqa: E402
from stage_sumo.collect.store import (  # noqa: E402
    DatasetStore, check_output_dir, episode_entry_from_file, episode_file_bytes, existing_observation_spec,
    read_manifest, write_episode_bytes,
)
from stage_sumo.errors import UserError  # noqa: E402
from stage_sumo.files import atomic_write  # noqa: E402
from stage_sumo.observations import ObservationConfig, observation_spec  # noqa: E402

EPISODE_ID = "straight__normal__s000123"


def write_episode_file(out, relative_file, table):
    write_episode_bytes(out, relative_file, episode_file_bytes(table))


def _entry(episode_id=EPISODE_ID, **extra):
    scenario, driver, seed = episode_id.split("__")
    return {"episode_id": episode_id, "file": f"episodes/{episode_id}.parquet", "scenario": scenario,
            "driver": driver, "seed": int(seed[1:]), "steps": 3, "outcome": "completed", **extra}


def _episode_table(entry):
    table = pa.table({"step": [0, 1, 2], "speed": [1.0, 2.0, 3.0]})
    return table.replace_schema_metadata({EPISODE_METADATA_KEY: json.dumps(entry).encode()})


def _recorded(store, entry):
    """Write the entry's episode file and add it, as the collector does."""
    write_episode_file(store.out, entry["file"], _episode_table(entry))
    return store.add(entry)


def _sha256(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _one_line_error(excinfo) -> str:
    text = str(excinfo.value)
    assert text and "\n" not in text, text
    return text


@pytest.fixture
def store(tmp_path):
    opened = DatasetStore(tmp_path / "data", observation_spec(), 0.1)
    yield opened
    opened.close()


def test_atomic_write_leaves_the_old_file_when_the_writer_fails(tmp_path):
    target = tmp_path / "manifest.json"
    target.write_text("old")

    def failing(tmp):
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError):
        atomic_write(target, failing)
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["manifest.json"]
    atomic_write(target, lambda tmp: tmp.write_text("new"))
    assert target.read_text() == "new" and [p.name for p in tmp_path.iterdir()] == ["manifest.json"]


# -- the manifest a reader relies on ---------------------------------------------------------------------

def test_a_new_dataset_has_the_documented_manifest(store):
    text = (store.out / "manifest.json").read_text(encoding="utf-8")
    on_disk = json.loads(text)
    assert on_disk == store.manifest()
    assert text.endswith("}\n") and '\n "format": "stage-sumo-episodes",\n' in text  # indented for people, one key a line
    assert on_disk["format"] == "stage-sumo-episodes" and on_disk["format_version"] == 2
    assert on_disk["project_version"] == __version__
    assert on_disk["step_length_s"] == 0.1 and on_disk["future_steps"] == 10
    assert on_disk["observation_spec"] == observation_spec()
    assert on_disk["observation_spec_version"] == 6
    assert on_disk["target_spec"]["column"] == "target_traj"
    assert on_disk["target_spec"]["shape"] == [10, 2] and on_disk["target_spec"]["dtype"] == "float32"
    assert "ego frame" in on_disk["target_spec"]["description"]
    assert on_disk["scenarios"] == [] and on_disk["drivers"] == [] and on_disk["seeds"] == []
    assert on_disk["counts"] == {"episodes": 0, "steps": 0, "outcomes": {}}
    assert on_disk["episodes"] == []
    assert (store.out / "episodes").is_dir()
    assert existing_observation_spec(store.out) == observation_spec()


def test_the_manifest_summarises_its_episodes_sorted(store):
    entries = [
        _entry("straight__normal__s000050", steps=7, outcome="off_road", base_seed=1, index=0),
        _entry("left_turn__normal__s000020", steps=2, outcome="completed", base_seed=0, index=1),
        _entry("straight__aggressive__s000010", steps=4, outcome="collision", base_seed=0, index=0),
        _entry("left_turn__normal__s000030", steps=5, outcome="completed", base_seed=0, index=0),
        # no base_seed / index (entries from before they were recorded): sorted as 0
        _entry("straight__normal__s000090", steps=1, outcome="completed", index=5),
        _entry("straight__normal__s000040", steps=1, outcome="completed", base_seed=0),
        _entry("straight__normal__s000001", steps=1, outcome="completed", base_seed=0, index=1),
    ]
    for entry in entries:
        _recorded(store, entry)
    manifest = json.loads((store.out / "manifest.json").read_text(encoding="utf-8"))
    assert [e["episode_id"] for e in manifest["episodes"]] == [
        "left_turn__normal__s000030",       # scenario, then driver, then (base_seed, index), then id
        "left_turn__normal__s000020",
        "straight__aggressive__s000010",
        "straight__normal__s000040",        # (0, 0)
        "straight__normal__s000001",        # (0, 1)
        "straight__normal__s000090",        # (0, 5)
        "straight__normal__s000050",        # (1, 0)
    ]
    assert manifest["scenarios"] == ["left_turn", "straight"]
    assert manifest["drivers"] == ["aggressive", "normal"]
    assert manifest["seeds"] == [1, 10, 20, 30, 40, 50, 90]
    assert manifest["counts"] == {"episodes": 7, "steps": 21,
                                  "outcomes": {"collision": 1, "completed": 5, "off_road": 1}}
    assert list(manifest["counts"]["outcomes"]) == ["collision", "completed", "off_road"]


def test_a_store_creates_its_directory_and_parents(tmp_path):
    out = tmp_path / "runs" / "2026" / "data"
    DatasetStore(out, observation_spec(), 0.1).close()
    assert read_manifest(out / "manifest.json")["episodes"] == [] and (out / "episodes").is_dir()


def test_added_entries_are_stamped_with_their_files_size_and_checksum(store):
    returned = _recorded(store, _entry())
    path = store.out / "episodes" / f"{EPISODE_ID}.parquet"
    assert returned == {**_entry(), "bytes": len(path.read_bytes()), "sha256": _sha256(path)}
    assert read_manifest(store.out / "manifest.json")["episodes"] == [returned]
    assert store.get(EPISODE_ID) == returned and store.get("straight__normal__s000999") is None


def test_non_finite_numbers_are_written_as_null(store):
    entry = _entry(min_gap=float("inf"), mean=float("nan"),
                   metrics={"min_ttc_s": float("-inf"), "per_step": [1.5, float("nan")], "n": 2})
    _recorded(store, entry)
    text = (store.out / "manifest.json").read_text()
    assert '"min_gap": null' in text and '"mean": null' in text
    listed = json.loads(text)["episodes"][0]
    assert listed["metrics"] == {"min_ttc_s": None, "per_step": [1.5, None], "n": 2}


def test_a_dataset_keeps_the_observation_spec_version_it_was_started_with(tmp_path):
    out = tmp_path / "data"
    old_spec = observation_spec(ObservationConfig(traffic_signals=False, junction_features=False))
    first = DatasetStore(out, old_spec, 0.1)
    _recorded(first, _entry())
    first.close()
    assert read_manifest(out / "manifest.json")["observation_spec_version"] == 2

    # The version the manifest records wins over what the shapes alone say, through every rewrite.
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["observation_spec_version"] = 1
    (out / "manifest.json").write_text(json.dumps(manifest))
    again = DatasetStore(out, old_spec, 0.1)
    _recorded(again, _entry("straight__normal__s000124"))
    again.close()
    rewritten = read_manifest(out / "manifest.json")
    assert rewritten["observation_spec_version"] == 1 and rewritten["counts"]["episodes"] == 2
    assert rewritten["observation_spec"] == old_spec
    assert existing_observation_spec(out) == old_spec

    # A manifest from before the version was recorded: the version its shapes describe.
    del manifest["observation_spec_version"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    unversioned = DatasetStore(out, old_spec, 0.1)
    unversioned.close()
    assert read_manifest(out / "manifest.json")["observation_spec_version"] == 2


def test_no_dataset_has_no_observation_spec(tmp_path):
    assert existing_observation_spec(tmp_path) is None
    (tmp_path / "manifest.json").mkdir()  # not a file: no dataset
    assert existing_observation_spec(tmp_path) is None


def test_warn_prints_each_note_on_its_own_prefixed_line(store):
    store.notes[:] = ["first thing", "second thing"]
    stream = io.StringIO()
    store.warn(stream)
    assert stream.getvalue() == "stage-sumo collect: note: first thing\nstage-sumo collect: note: second thing\n"


# -- episode files ---------------------------------------------------------------------------------------

def test_episode_files_are_zstd_with_statistics_and_dictionaries_only_on_scalar_columns(tmp_path):
    table = pa.table({"step": pa.array([0, 1, 2], pa.int32()), "lane_id": ["a", "a", "b"],
                      "obs_lidar": pa.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]], pa.list_(pa.float32(), 2))})
    table = table.replace_schema_metadata({EPISODE_METADATA_KEY: b'{"episode_id": "x"}'})
    data = episode_file_bytes(table)
    assert isinstance(data, bytes)
    path = tmp_path / "x.parquet"
    path.write_bytes(data)
    back = pq.read_table(path)
    assert back.equals(table) and back.schema.metadata[EPISODE_METADATA_KEY] == b'{"episode_id": "x"}'
    group = pq.ParquetFile(path).metadata.row_group(0)
    columns = {group.column(i).path_in_schema.split(".")[0]: group.column(i) for i in range(group.num_columns)}
    assert {c.compression for c in columns.values()} == {"ZSTD"}
    assert columns["step"].is_stats_set and columns["lane_id"].is_stats_set
    assert columns["step"].statistics.min == 0 and columns["step"].statistics.max == 2
    assert not columns["obs_lidar"].is_stats_set
    assert columns["lane_id"].has_dictionary_page
    assert not columns["step"].has_dictionary_page and not columns["obs_lidar"].has_dictionary_page


def test_an_episode_file_is_put_in_place_whole(tmp_path):
    (tmp_path / "episodes").mkdir()
    write_episode_bytes(tmp_path, "episodes/a.parquet", b"0123")
    assert (tmp_path / "episodes" / "a.parquet").read_bytes() == b"0123"
    assert [p.name for p in (tmp_path / "episodes").iterdir()] == ["a.parquet"]


def test_an_episode_file_carries_its_own_entry(tmp_path):
    path = tmp_path / f"{EPISODE_ID}.parquet"
    path.write_bytes(episode_file_bytes(_episode_table(_entry())))
    assert episode_entry_from_file(path) == _entry()
    other = tmp_path / "straight__normal__s000777.parquet"  # renamed: its entry is another episode's
    other.write_bytes(path.read_bytes())
    assert episode_entry_from_file(other) is None
    bare = tmp_path / "straight__normal__s000778.parquet"
    pq.write_table(pa.table({"step": [0]}), bare)
    assert episode_entry_from_file(bare) is None
    listed = tmp_path / "straight__normal__s000779.parquet"
    pq.write_table(pa.table({"step": [0]}).replace_schema_metadata({EPISODE_METADATA_KEY: b"[1, 2]"}), listed)
    assert episode_entry_from_file(listed) is None
    garbage = tmp_path / "straight__normal__s000780.parquet"
    garbage.write_bytes(b"not parquet")
    assert episode_entry_from_file(garbage) is None


# -- resume: orphans, temp files, missing and damaged files ----------------------------------------------

def test_store_adopts_complete_orphans_and_drops_temp_files(tmp_path):
    out = tmp_path / "data"
    store = DatasetStore(out, observation_spec(), 0.1)
    _recorded(store, _entry("straight__normal__s000001"))
    write_episode_file(out, f"episodes/{EPISODE_ID}.parquet", _episode_table(_entry()))  # never added: an orphan
    (out / "episodes" / "straight__normal__s000009.parquet").write_bytes(b"PAR1 cut short")  # not complete
    (out / "episodes" / f".{EPISODE_ID}.parquet.tmp-99").write_bytes(b"partial")
    (out / ".manifest.json.tmp-98").write_text("{")  # a manifest rewrite cut short
    # a Parquet file that is not named like an episode is not the store's business, even if it says it is one
    write_episode_file(out, "episodes/extra.parquet", _episode_table(_entry("extra__normal__s000005") | {"episode_id": "extra"}))
    store.close()

    again = DatasetStore(out, observation_spec(), 0.1)
    adopted = dict(again.get(EPISODE_ID))
    orphan_file = out / "episodes" / f"{EPISODE_ID}.parquet"
    assert adopted.pop("bytes") == orphan_file.stat().st_size and adopted.pop("sha256") == _sha256(orphan_file)
    assert adopted == _entry()  # adopted from the file's own metadata, stamped with its size and checksum
    assert again.get("straight__normal__s000001") is not None
    assert again.get("straight__normal__s000009") is None and again.get("extra") is None
    assert [n for n in again.notes if "straight__normal__s000009" in n] == [
        f"{out / 'episodes' / 'straight__normal__s000009.parquet'}: not a complete stage-sumo episode file; left alone"]
    assert len(again.notes) == 1
    assert not [p for p in list(out.iterdir()) + list((out / "episodes").iterdir()) if ".tmp-" in p.name]
    assert (out / "episodes" / "extra.parquet").is_file()
    manifest = read_manifest(out / "manifest.json")
    assert sorted(e["episode_id"] for e in manifest["episodes"]) == ["straight__normal__s000001", EPISODE_ID]
    assert manifest["counts"] == {"episodes": 2, "steps": 6, "outcomes": {"completed": 2}}
    again.close()


def test_an_orphan_whose_data_does_not_decode_is_left_alone(tmp_path):
    out = tmp_path / "data"
    DatasetStore(out, observation_spec(), 0.1).close()
    path = out / "episodes" / f"{EPISODE_ID}.parquet"
    table = pa.table({"speed": pa.array(range(5000), pa.float64())})
    path.write_bytes(episode_file_bytes(table.replace_schema_metadata({EPISODE_METADATA_KEY: json.dumps(_entry()).encode()})))
    data = bytearray(path.read_bytes())
    data[100:4000] = bytes(3900)  # the footer (and its entry) intact, the column data not
    path.write_bytes(bytes(data))
    assert episode_entry_from_file(path) == _entry()
    again = DatasetStore(out, observation_spec(), 0.1)
    assert again.get(EPISODE_ID) is None and any("left alone" in n for n in again.notes)
    assert path.is_file()
    again.close()


def test_store_notes_listed_episodes_whose_file_is_gone(tmp_path):
    out = tmp_path / "data"
    store = DatasetStore(out, observation_spec(), 0.1)
    _recorded(store, _entry())
    store.close()
    (out / "episodes" / f"{EPISODE_ID}.parquet").unlink()
    again = DatasetStore(out, observation_spec(), 0.1)
    assert again.get(EPISODE_ID) is None and again.entries == {}
    assert again.notes == [f"{EPISODE_ID}: listed in the manifest but its file is missing; "
                           "it will be collected again if this command asks for it"]
    assert read_manifest(out / "manifest.json")["episodes"] == []
    again.close()


def test_a_listed_entry_without_a_file_is_noted_as_missing(tmp_path):
    out = tmp_path / "data"
    DatasetStore(out, observation_spec(), 0.1).close()
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["episodes"] = [{k: v for k, v in _entry().items() if k != "file"}]
    (out / "manifest.json").write_text(json.dumps(manifest))
    again = DatasetStore(out, observation_spec(), 0.1)
    assert again.entries == {} and len(again.notes) == 1 and "its file is missing" in again.notes[0]
    again.close()


@pytest.mark.parametrize("damage", ["same size", "shorter"])
def test_a_file_damaged_after_it_was_written_is_moved_aside_and_noted(tmp_path, damage):
    out = tmp_path / "data"
    store = DatasetStore(out, observation_spec(), 0.1)
    _recorded(store, _entry())
    _recorded(store, _entry("straight__normal__s000124"))
    store.close()
    path = out / "episodes" / f"{EPISODE_ID}.parquet"
    data = path.read_bytes()
    damaged = data[:40] + bytes([data[40] ^ 0xFF]) + data[41:] if damage == "same size" else data[:-10]
    path.write_bytes(damaged)

    again = DatasetStore(out, observation_spec(), 0.1)
    assert again.get(EPISODE_ID) is None and again.get("straight__normal__s000124") is not None
    aside = out / "episodes" / f"{EPISODE_ID}.parquet.damaged"
    assert not path.exists() and aside.read_bytes() == damaged  # renamed, never deleted
    assert again.notes == [f"{EPISODE_ID}: {path} is damaged (its size or checksum differs from the manifest); "
                           f"moved to {aside.name}, it will be collected again if this command asks for it"]
    assert [e["episode_id"] for e in read_manifest(out / "manifest.json")["episodes"]] == ["straight__normal__s000124"]
    again.close()


def test_entries_from_before_checksums_are_checked_by_decoding_then_stamped(tmp_path):
    out = tmp_path / "data"
    store = DatasetStore(out, observation_spec(), 0.1)
    _recorded(store, _entry())
    _recorded(store, _entry("straight__normal__s000124"))
    store.close()
    manifest = json.loads((out / "manifest.json").read_text())
    for entry in manifest["episodes"]:
        del entry["bytes"], entry["sha256"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    broken = out / "episodes" / "straight__normal__s000124.parquet"
    broken.write_bytes(b"PAR1 not an episode PAR1")

    again = DatasetStore(out, observation_spec(), 0.1)
    good = out / "episodes" / f"{EPISODE_ID}.parquet"
    assert again.get(EPISODE_ID) == {**_entry(), "bytes": len(good.read_bytes()), "sha256": _sha256(good)}
    assert again.get("straight__normal__s000124") is None
    assert (out / "episodes" / "straight__normal__s000124.parquet.damaged").is_file()
    assert len(again.notes) == 1 and "straight__normal__s000124" in again.notes[0] and "damaged" in again.notes[0]
    assert read_manifest(out / "manifest.json")["episodes"] == [again.get(EPISODE_ID)]
    again.close()


# -- refusing a dataset it cannot extend -----------------------------------------------------------------

def test_store_refuses_a_dataset_of_other_settings(tmp_path):
    out = tmp_path / "data"
    DatasetStore(out, observation_spec(), 0.1).close()
    manifest = out / "manifest.json"
    with pytest.raises(UserError) as err:
        DatasetStore(out, observation_spec(), 0.2)
    assert _one_line_error(err) == (f"{manifest}: collected with step_length_s=0.1, now 0.2; "
                                    "use another --out or --overwrite")
    with pytest.raises(UserError) as err:
        DatasetStore(out, observation_spec(ObservationConfig(bev_size_px=32)), 0.1)
    assert _one_line_error(err) == (f"{manifest}: collected with other observation shapes or history range; "
                                    "use another --out or --overwrite")
    with pytest.raises(UserError, match="other observation shapes or history range"):  # same shapes, other meaning
        DatasetStore(out, observation_spec(ObservationConfig(history_range_m=100.0)), 0.1)
    renamed = observation_spec()
    renamed["lidar"] = {**renamed["lidar"], "column": "obs_lidar2"}  # same shapes, another column
    with pytest.raises(UserError, match="other observation shapes"):
        DatasetStore(out, renamed, 0.1)
    described = observation_spec()
    described["lidar"] = {**described["lidar"], "description": "reworded"}  # only shapes and columns count
    DatasetStore(out, described, 0.1).close()
    # a refused open leaves the dataset free for the next one
    DatasetStore(out, observation_spec(), 0.1).close()


def test_store_refuses_a_manifest_without_observation_spec(tmp_path):
    out = tmp_path / "data"
    DatasetStore(out, observation_spec(), 0.1).close()
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["observation_spec"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(UserError, match="other observation shapes"):
        DatasetStore(out, observation_spec(), 0.1)
    assert not (out / ".collect.lock").exists()  # released on the way out


def test_store_refuses_a_manifest_whose_spec_entry_has_no_shape(tmp_path):
    out = tmp_path / "data"
    DatasetStore(out, observation_spec(), 0.1).close()
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["observation_spec"]["lidar"]["shape"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(UserError, match="other observation shapes"):
        DatasetStore(out, observation_spec(), 0.1)


@pytest.mark.parametrize("bad_entry", [{"file": "episodes/x.parquet"}, "straight__normal__s000123"])
def test_an_entry_without_an_episode_id_is_refused(tmp_path, bad_entry):
    out = tmp_path / "data"
    DatasetStore(out, observation_spec(), 0.1).close()
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["episodes"] = [bad_entry]
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(UserError) as err:
        DatasetStore(out, observation_spec(), 0.1)
    assert _one_line_error(err) == (f"{out / 'manifest.json'}: an episode entry has no episode_id; "
                                    "use another --out or --overwrite")


def test_overwrite_removes_this_datasets_files_only(tmp_path):
    out = tmp_path / "data"
    store = DatasetStore(out, observation_spec(), 0.1)
    _recorded(store, _entry())
    (out / "episodes" / "notes.txt").write_text("mine")
    (out / "episodes" / f".{EPISODE_ID}.parquet.tmp-7").write_bytes(b"partial")
    (out / "readme.md").write_text("mine too")
    store.close()
    fresh = DatasetStore(out, observation_spec(), 0.1, overwrite=True)
    assert fresh.entries == {} and (out / "episodes" / "notes.txt").read_text() == "mine"
    assert (out / "readme.md").read_text() == "mine too"
    assert sorted(p.name for p in (out / "episodes").iterdir()) == ["notes.txt"]
    assert read_manifest(out / "manifest.json")["episodes"] == []
    fresh.close()
    # --overwrite on a directory with no dataset yet
    DatasetStore(tmp_path / "new", observation_spec(), 0.1, overwrite=True).close()
    assert read_manifest(tmp_path / "new" / "manifest.json")["episodes"] == []


@pytest.mark.parametrize("text, message", [
    ("{", "{path}: not a readable manifest (Expecting property name enclosed in double quotes: line 1 column 2 (char 1)); "
          "use another --out or --overwrite"),
    ('["stage-sumo-episodes"]', "{path}: not a stage-sumo-episodes manifest; use another --out or --overwrite"),
    ('{"format": "other"}', "{path}: not a stage-sumo-episodes manifest; use another --out or --overwrite"),
    ('{"format": "stage-sumo-episodes", "format_version": 999, "episodes": []}',
     "{path}: dataset format version 999, this stage-sumo writes version 2; use another --out or --overwrite"),
    ('{"format": "stage-sumo-episodes", "format_version": "2", "episodes": []}',
     "{path}: dataset format version '2', this stage-sumo writes version 2; use another --out or --overwrite"),
    ('{"format": "stage-sumo-episodes", "format_version": 2, "episodes": {}}',
     "{path}: key 'episodes' must be a list; use another --out or --overwrite"),
    ('{"format": "stage-sumo-episodes", "format_version": 2}',
     "{path}: key 'episodes' must be a list; use another --out or --overwrite"),
])
def test_broken_manifests_are_one_line_errors(tmp_path, text, message):
    path = tmp_path / "manifest.json"
    path.write_text(text)
    with pytest.raises(UserError) as err:
        read_manifest(path)
    assert _one_line_error(err) == message.format(path=path)


def test_an_unreadable_manifest_is_a_one_line_error(tmp_path):
    path = tmp_path / "manifest.json"
    path.mkdir()
    with pytest.raises(UserError) as err:
        read_manifest(path)
    assert _one_line_error(err).startswith(f"{path}: not a readable manifest ([Errno 21] Is a directory")


def test_a_valid_manifest_is_returned_as_written(tmp_path):
    path = tmp_path / "manifest.json"
    payload = {"format": "stage-sumo-episodes", "format_version": 2, "episodes": [{"episode_id": "a"}], "x": 1}
    path.write_text(json.dumps(payload), encoding="utf-8")
    assert read_manifest(path) == payload


# -- --out checks, before anything is written ------------------------------------------------------------

def test_check_output_dir_accepts_new_empty_and_dataset_directories_and_writes_nothing(tmp_path):
    fds = len(os.listdir("/proc/self/fd")) if os.path.isdir("/proc/self/fd") else None
    check_output_dir(tmp_path / "a" / "b" / "new")  # parents are created later, by the store
    assert not (tmp_path / "a").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    check_output_dir(empty)
    assert list(empty.iterdir()) == []  # the writability probe leaves nothing behind
    (empty / "episodes").mkdir()
    (empty / ".collect.lock").write_text("")  # what a killed collection leaves before its first manifest
    check_output_dir(empty)
    DatasetStore(tmp_path / "data", observation_spec(), 0.1).close()
    (tmp_path / "data" / "notes.txt").write_text("beside a dataset is fine")
    check_output_dir(tmp_path / "data")
    assert sorted(p.name for p in (tmp_path / "data").iterdir()) == ["episodes", "manifest.json", "notes.txt"]
    if fds is not None:
        assert len(os.listdir("/proc/self/fd")) == fds  # the probe's file descriptors are closed


def test_check_output_dir_refuses_a_file(tmp_path):
    out = tmp_path / "data.parquet"
    out.write_bytes(b"x")
    with pytest.raises(UserError) as err:
        check_output_dir(out)
    assert _one_line_error(err) == f"--out {out} is a file, not a directory: give a new or existing dataset directory"


def test_check_output_dir_refuses_a_path_under_a_file(tmp_path):
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" / "data"
    with pytest.raises(UserError) as err:
        check_output_dir(out)
    assert _one_line_error(err) == f"--out {out}: no existing parent directory to create it in"


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc, a directory nobody can create files in")
@pytest.mark.parametrize("name", ["new-dataset", "self"])
def test_check_output_dir_refuses_a_directory_it_cannot_write(name):
    out = __import__("pathlib").Path("/proc") / name  # not writable, even for root
    probe = "/proc" if name == "new-dataset" else "/proc/self"
    with pytest.raises(UserError) as err:
        check_output_dir(out)
    assert _one_line_error(err) == (f"--out {out}: directory {probe} is not writable; "
                                    "choose a directory you can write to")


def test_check_output_dir_refuses_a_directory_of_other_files(tmp_path):
    out = tmp_path / "photos"
    out.mkdir()
    for name in ("zebra.jpg", "b.txt", "episodes", ".collect.lock"):
        (out / name).write_text("x")
    with pytest.raises(UserError) as err:
        check_output_dir(out)
    assert _one_line_error(err) == (f"--out {out} is not empty and holds no manifest.json (found 'b.txt'): "
                                    "use a new or empty directory")


def test_check_output_dir_refuses_a_broken_manifest(tmp_path):
    (tmp_path / "manifest.json").write_text('{"format": "other"}')
    with pytest.raises(UserError) as err:
        check_output_dir(tmp_path)
    assert _one_line_error(err) == (f"{tmp_path / 'manifest.json'}: not a stage-sumo-episodes manifest; "
                                    "use another --out or --overwrite")


# -- one collection per dataset --------------------------------------------------------------------------

def test_a_second_store_on_an_open_dataset_is_refused_until_the_first_closes(tmp_path):
    out = tmp_path / "data"
    first = DatasetStore(out, observation_spec(), 0.1)
    assert (out / ".collect.lock").is_file()
    fds = len(os.listdir("/proc/self/fd")) if os.path.isdir("/proc/self/fd") else None
    for _ in range(2):  # a refused attempt does not release the holder's lock
        with pytest.raises(UserError) as err:
            DatasetStore(out, observation_spec(), 0.1)
        if fds is not None:
            assert len(os.listdir("/proc/self/fd")) == fds  # nor keeps a handle open
        assert _one_line_error(err) == (f"--out {out}: another `stage-sumo collect` is writing to it; "
                                        "wait for it or use another --out")
    assert (out / ".collect.lock").is_file()
    first.close()
    assert not (out / ".collect.lock").exists()
    first.close()  # closing twice is harmless
    blocked = DatasetStore(out, observation_spec(), 0.1)
    (out / ".collect.lock").unlink()  # someone cleaned up by hand: closing still works
    blocked.close()
    second = DatasetStore(out, observation_spec(), 0.1)
    assert (out / ".collect.lock").is_file()
    second.close()


def test_a_lock_file_left_behind_does_not_block(tmp_path):
    out = tmp_path / "data"
    out.mkdir()
    (out / ".collect.lock").write_text("")  # a kill skips close(); the lock itself died with the process
    store = DatasetStore(out, observation_spec(), 0.1)
    with pytest.raises(UserError, match="another `stage-sumo collect`"):
        DatasetStore(out, observation_spec(), 0.1)
    store.close()


@pytest.mark.parametrize("previous_holder", ["removed the file", "a third process recreated it"])
def test_a_lock_taken_on_a_lock_file_that_was_since_removed_is_taken_again(tmp_path, monkeypatch, previous_holder):
    """The race `close` leaves: we open the lock file, the holder unlinks it and unlocks, we lock the
    unlinked file. Holding that would let a third collection lock a new file at the same path."""
    import fcntl

    out = tmp_path / "data"
    out.mkdir()
    lock = out / ".collect.lock"
    real_flock = fcntl.flock
    locked = []

    def flock(handle, operation):
        real_flock(handle, operation)
        locked.append(handle)
        if len(locked) == 1:  # the previous holder's close() ran between our open and our lock
            lock.unlink()
            if previous_holder != "removed the file":
                lock.write_text("")

    monkeypatch.setattr(fcntl, "flock", flock)
    store = DatasetStore(out, observation_spec(), 0.1)
    monkeypatch.setattr(fcntl, "flock", real_flock)
    assert len(locked) == 2 and locked[0].closed and store._lock is locked[1] and not locked[1].closed
    assert os.fstat(locked[1].fileno()).st_ino == os.stat(lock).st_ino
    with pytest.raises(UserError, match="another `stage-sumo collect`"):
        DatasetStore(out, observation_spec(), 0.1)
    store.close()


def test_without_fcntl_a_store_still_opens_unprotected(tmp_path, monkeypatch):
    """Not POSIX (no fcntl): no lock, as documented, but the dataset still opens, writes and closes."""
    monkeypatch.setitem(sys.modules, "fcntl", None)  # `import fcntl` now raises ImportError
    out = tmp_path / "data"
    first = DatasetStore(out, observation_spec(), 0.1)
    assert (out / ".collect.lock").is_file() and not first._lock.closed
    second = DatasetStore(out, observation_spec(), 0.1)  # unprotected: not refused
    _recorded(second, _entry())
    second.close()
    first.close()
    assert not (out / ".collect.lock").exists()
    assert [e["episode_id"] for e in read_manifest(out / "manifest.json")["episodes"]] == [EPISODE_ID]
