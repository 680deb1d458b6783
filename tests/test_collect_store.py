"""A collection killed at the worst moments: during an episode write, and between writing an episode
file and the manifest. Real `stage-sumo collect` processes, killed with SIGKILL at a chosen point."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pyarrow.parquet as pq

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
import pyarrow as pa  # noqa: E402
import pytest  # noqa: E402

from stage_sumo.collect.format import EPISODE_METADATA_KEY  # noqa: E402
from stage_sumo.collect.store import (  # noqa: E402
    DatasetStore, episode_file_bytes, read_manifest, write_episode_bytes,
)
from stage_sumo.files import atomic_write  # noqa: E402
from stage_sumo.errors import UserError  # noqa: E402
from stage_sumo.files import atomic_write  # noqa: E402
from stage_sumo.observations import observation_spec  # noqa: E402

EPISODE_ID = "straight__normal__s000123"


def write_episode_file(out, relative_file, table):
    write_episode_bytes(out, relative_file, episode_file_bytes(table))


def _entry(episode_id=EPISODE_ID, **extra):
    return {"episode_id": episode_id, "file": f"episodes/{episode_id}.parquet", "scenario": "straight",
            "driver": "normal", "seed": 123, "steps": 3, "outcome": "completed", **extra}


def _episode_table(entry):
    table = pa.table({"step": [0, 1, 2], "speed": [1.0, 2.0, 3.0]})
    return table.replace_schema_metadata({EPISODE_METADATA_KEY: json.dumps(entry).encode()})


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


def test_store_adopts_complete_orphans_and_drops_temp_files(tmp_path):
    out = tmp_path / "data"
    store = DatasetStore(out, observation_spec(), 0.1)
    write_episode_file(out, "episodes/straight__normal__s000001.parquet", _episode_table(_entry("straight__normal__s000001")))
    store.add(_entry("straight__normal__s000001"))
    write_episode_file(out, f"episodes/{EPISODE_ID}.parquet", _episode_table(_entry()))  # never added: an orphan
    (out / "episodes" / "straight__normal__s000009.parquet").write_bytes(b"PAR1 cut short")  # not complete
    (out / "episodes" / f".{EPISODE_ID}.parquet.tmp-99").write_bytes(b"partial")
    store._lock.close()

    again = DatasetStore(out, observation_spec(), 0.1)
    adopted = dict(again.get(EPISODE_ID))
    orphan_file = out / "episodes" / f"{EPISODE_ID}.parquet"
    assert adopted.pop("bytes") == orphan_file.stat().st_size and len(adopted.pop("sha256")) == 64
    assert adopted == _entry()  # adopted from the file's own metadata, stamped with its size and checksum
    assert again.get("straight__normal__s000001") is not None
    assert again.get("straight__normal__s000009") is None
    assert any("straight__normal__s000009" in note and "left alone" in note for note in again.notes)
    assert not [p for p in (out / "episodes").iterdir() if ".tmp-" in p.name]
    manifest = read_manifest(out / "manifest.json")
    assert sorted(e["episode_id"] for e in manifest["episodes"]) == ["straight__normal__s000001", EPISODE_ID]
    assert manifest["counts"] == {"episodes": 2, "steps": 6, "outcomes": {"completed": 2}}
    assert manifest["seeds"] == [123] and manifest["drivers"] == ["normal"] and manifest["scenarios"] == ["straight"]
    again._lock.close()


def test_store_notes_listed_episodes_whose_file_is_gone(tmp_path):
    out = tmp_path / "data"
    store = DatasetStore(out, observation_spec(), 0.1)
    write_episode_file(out, f"episodes/{EPISODE_ID}.parquet", _episode_table(_entry()))
    store.add(_entry())
    store._lock.close()
    (out / "episodes" / f"{EPISODE_ID}.parquet").unlink()
    again = DatasetStore(out, observation_spec(), 0.1)
    assert again.get(EPISODE_ID) is None
    assert any(EPISODE_ID in n and "file is missing" in n for n in again.notes)
    again._lock.close()


def test_store_refuses_a_dataset_of_other_settings(tmp_path):
    out = tmp_path / "data"
    DatasetStore(out, observation_spec(), 0.1)._lock.close()
    with pytest.raises(UserError, match="step_length_s=0.1"):
        DatasetStore(out, observation_spec(), 0.2)
    from stage_sumo.observations import ObservationConfig

    with pytest.raises(UserError, match="other observation shapes"):
        DatasetStore(out, observation_spec(ObservationConfig(bev_size_px=32)), 0.1)


def test_overwrite_removes_this_datasets_files_only(tmp_path):
    out = tmp_path / "data"
    store = DatasetStore(out, observation_spec(), 0.1)
    write_episode_file(out, f"episodes/{EPISODE_ID}.parquet", _episode_table(_entry()))
    store.add(_entry())
    (out / "episodes" / "notes.txt").write_text("mine")
    store._lock.close()
    fresh = DatasetStore(out, observation_spec(), 0.1, overwrite=True)
    assert fresh.entries == {} and (out / "episodes" / "notes.txt").read_text() == "mine"
    assert not list((out / "episodes").glob("*.parquet"))
    assert read_manifest(out / "manifest.json")["episodes"] == []
    fresh._lock.close()


@pytest.mark.parametrize("text, needle", [("{", "not a readable manifest"), ('{"format": "other"}', "not a"),
                                          ('{"format": "stage-sumo-episodes", "format_version": 999}', "version 999")])
def test_broken_manifests_are_one_line_errors(tmp_path, text, needle):
    from stage_sumo.collect.format import FORMAT

    path = tmp_path / "manifest.json"
    path.write_text(text.replace("stage-sumo-episodes", FORMAT))
    with pytest.raises(UserError, match=needle) as err:
        read_manifest(path)
    assert "\n" not in str(err.value)


def test_non_finite_numbers_are_written_as_null(tmp_path):
    out = tmp_path / "data"
    store = DatasetStore(out, observation_spec(), 0.1)
    entry = _entry(min_gap=float("inf"), mean=float("nan"))
    write_episode_file(out, f"episodes/{EPISODE_ID}.parquet", _episode_table(entry))
    store.add(entry)
    text = (out / "manifest.json").read_text()
    assert '"min_gap": null' in text and '"mean": null' in text
    store._lock.close()
