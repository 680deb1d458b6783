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
    import os, signal, sys
    import pyarrow.parquet as pq
    from stage_sumo.collect import store
    from stage_sumo.cli import main

    hook, n = sys.argv[1], int(sys.argv[2])
    calls = [0]
    if hook == "write":        # the kill lands in the middle of writing an episode file
        real_write = pq.write_table
        def write_table(table, where, **kw):
            calls[0] += 1
            real_write(table, where, **kw)
            if calls[0] == n:
                with open(where, "r+b") as f:
                    f.truncate(os.path.getsize(where) // 2)
                os.kill(os.getpid(), signal.SIGKILL)
        pq.write_table = write_table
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
