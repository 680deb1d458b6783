"""The Ray backend on a real two-node Ray cluster on this machine: `collect --ray` writes what a serial run
writes, byte for byte, even with a Ray worker killed mid-run, and resumes a partial dataset; eval's episode jobs
give what they give serially; a job that keeps killing its worker stops the run with a one-line message naming it.

One cluster (a head and a second node, one CPU each, no dashboard, a small object store) serves the whole
module: Ray takes seconds to start on two cores.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import pytest

from parallel_fixtures import EPISODES, SEED, WorkerKiller, collect_config, dataset_bytes

if os.environ.get("CI"):
    import ray  # CI installs the [ray] extra: a missing Ray is a failure there, not a skip
else:
    ray = pytest.importorskip("ray", reason='the Ray backend needs the extra: pip install -e ".[ray]"')

from collect_fixtures import REPO  # noqa: E402
from stage_sumo.errors import UserError  # noqa: E402
from stage_sumo.parallel import Backend, Work, run_episodes  # noqa: E402

OBJECT_STORE_BYTES = 100 * 2**20
TASK_TITLE = b"ray::_ray_task"
"""The process title of a Ray worker while it runs an episode (idle workers are `ray::IDLE`)."""


@pytest.fixture(scope="module")
def cluster():
    from ray.cluster_utils import Cluster

    # Ray's default worker niceness (15) starves the workers whenever anything else keeps the cores busy
    # (two of this module's tests took minutes then); the raylets pass this on to every worker they start.
    previous = os.environ.get("RAY_worker_niceness")
    os.environ["RAY_worker_niceness"] = "0"
    cluster = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 1, "include_dashboard": False, "object_store_memory": OBJECT_STORE_BYTES})
    try:
        cluster.add_node(num_cpus=1, object_store_memory=OBJECT_STORE_BYTES)
        cluster.wait_for_nodes()
        yield cluster
    finally:
        if ray.is_initialized():
            ray.shutdown()
        cluster.shutdown()
        if previous is None:
            os.environ.pop("RAY_worker_niceness", None)
        else:
            os.environ["RAY_worker_niceness"] = previous


def running_ray_tasks() -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if (entry / "cmdline").read_bytes().startswith(TASK_TITLE):
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


def test_collect_on_ray_with_a_killed_worker_writes_what_a_serial_run_writes(cluster, serial_dataset, tmp_path):
    expected = serial_dataset
    out = tmp_path / "ray"
    killer = WorkerKiller(out, running_ray_tasks)
    killer.start()
    try:
        done = subprocess.run([sys.executable, "-m", "stage_sumo.cli", "collect", "--driver", "mixed",
                               "--scenario", "right_turn", "--episodes", str(EPISODES), "--seed", str(SEED), "--out", str(out),
                               "--ray", cluster.address], capture_output=True, text=True, timeout=300, cwd=REPO)
    finally:
        killer.stop()
    assert done.returncode == 0, done.stderr
    assert killer.killed is not None, "no Ray worker was killed: the test did not test anything"
    assert dataset_bytes(out) == expected
    assert f"collected {EPISODES} episode(s)" in done.stdout and "right_turn  mixed" in done.stdout  # the usual summary
    assert "collect: 100%" in done.stderr  # the usual progress bar


def test_collect_on_ray_resumes_a_partial_dataset(cluster, serial_dataset, tmp_path):
    from stage_sumo.collect.runner import collect

    expected = serial_dataset
    out = tmp_path / "ray"
    collect(collect_config(out, episodes=2))  # an interrupted run: the first two episodes
    kept = {p: (out / p).stat().st_mtime_ns for p in dataset_bytes(out) if p.startswith("episodes/")}
    messages = io.StringIO()
    result = collect(collect_config(out, ray_address=cluster.address), stream=messages)
    assert result.skipped == 2 and len(result.collected) == EPISODES - 2
    assert f"2 of {EPISODES} episodes already in" in messages.getvalue()
    assert dataset_bytes(out) == expected
    assert {p: (out / p).stat().st_mtime_ns for p in kept} == kept  # finished episodes were not redone


def square_or_die(job):
    """x -> x * x; "die" kills the Ray worker that runs it, "fail" raises."""
    if job == "die":
        os.kill(os.getpid(), 9)
    if job == "fail":
        raise UserError("job fail is broken")
    return job * job


def test_a_job_that_keeps_killing_its_ray_worker_stops_the_run_naming_it_and_errors_come_back(cluster):
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module
    finished = []
    with pytest.raises(UserError) as caught:
        for job, result in run_episodes(Work(run=square_or_die), [1, 2, 3, "die"],
                                        Backend(ray_address=cluster.address, reruns=1), describe=lambda j: f"job-{j}"):
            finished.append((job, result))
    message = str(caught.value)
    assert "episode job-die" in message and "lost 2 times" in message and "rerun" in message
    assert len(message.splitlines()) == 1
    assert sorted(finished) == [(1, 1), (2, 4), (3, 9)]
    with pytest.raises(UserError, match="job fail is broken"):  # the job's own error, as a local run raises it
        list(run_episodes(Work(run=square_or_die), ["fail"], Backend(ray_address=cluster.address)))


def test_eval_jobs_on_ray_give_what_serial_jobs_give(cluster, tmp_path):
    from stage_sumo.evaluation.jobs import EpisodeJob
    from stage_sumo.evaluation.runner import ResultCache, run_jobs

    jobs = [EpisodeJob(tag="scripted", method="scripted", scenario="straight", seed=100000 + k, aggressiveness=a,
                       max_steps=25) for k, a in enumerate((0.2, 0.8))]
    jobs.append(EpisodeJob(tag="imitation-source", method="mixed", scenario="left_turn", seed=100002, max_steps=25))
    serial = run_jobs(jobs, ResultCache(tmp_path / "serial"), Backend(), progress=False)
    on_ray = run_jobs(jobs, ResultCache(tmp_path / "ray"), Backend(ray_address=cluster.address), progress=False)

    def timeless(results):
        return {key: {k: v for k, v in r.items() if k != "wall_s"} for key, r in results.items()}

    assert len(serial) == 3 and timeless(on_ray) == timeless(serial)
    assert sorted(p.name for p in (tmp_path / "ray").iterdir()) == sorted(f"{j.key}.json" for j in jobs)


def test_a_local_ray_cluster_runs_its_workers_at_the_commands_priority():
    """`--ray local`: Ray's default worker niceness (15) would starve the episodes on a busy machine."""
    script = ("import os; from stage_sumo.parallel import connect_ray; ray = connect_ray('local'); "
              "print('NICE', ray.get(ray.remote(num_cpus=1)(lambda: os.nice(0)).remote()))")
    env = {k: v for k, v in os.environ.items() if k != "RAY_worker_niceness"}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=180, cwd=REPO, env=env)
    assert done.returncode == 0, done.stderr
    assert "NICE 0" in done.stdout
