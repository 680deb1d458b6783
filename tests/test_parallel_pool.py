"""The local process pool (`stage_sumo.parallel`): a killed worker costs a rerun of its episode, never a hang
or a different dataset; an episode that keeps killing its worker stops the run with a one-line message."""

from __future__ import annotations

import io
import multiprocessing
import os
import signal
import sys
import threading

import pytest

from parallel_fixtures import WorkerKiller, collect_config, dataset_bytes
from stage_sumo.collect.runner import collect
from stage_sumo.errors import UserError
from stage_sumo.parallel import Backend, Work, run_episodes

HANG_DEADLINE_S = 300
"""Far above the run's time on a loaded 2-core machine (~50 s), far below forever."""


def test_collect_with_a_worker_killed_midway_writes_what_a_serial_run_writes(serial_dataset, tmp_path):
    expected = serial_dataset
    out = tmp_path / "pool"
    killer = WorkerKiller(out, lambda: [p.pid for p in multiprocessing.active_children()])
    killer.start()
    messages = io.StringIO()
    outcome = {}

    def collect_in_pool():  # in a thread with a deadline: the defect guarded against is a run that never returns
        try:
            outcome["result"] = collect(collect_config(out, workers=2), stream=messages)
        except BaseException as err:  # noqa: BLE001 - raised again below, in the test's thread
            outcome["error"] = err

    run = threading.Thread(target=collect_in_pool, daemon=True)
    run.start()
    run.join(HANG_DEADLINE_S)
    killer.stop()
    assert not run.is_alive(), f"collect hung after a worker was killed ({messages.getvalue().strip()})"
    if "error" in outcome:
        raise outcome["error"]
    result = outcome["result"]
    assert killer.killed is not None, "no worker was killed: the test did not test anything"
    assert "a worker process died (exit code -9)" in messages.getvalue()
    assert len(result.collected) == len(expected) - 1  # every episode, the lost one included
    assert dataset_bytes(out) == expected


def square_or_die(job):
    """A job for the pool: x -> x * x; "die" kills its own worker, "fail" raises."""
    if job == "die":
        os.kill(os.getpid(), signal.SIGKILL)
    if job == "fail":
        raise UserError("job fail is broken")
    return job * job


def test_an_episode_that_keeps_killing_its_worker_stops_the_run_naming_it():
    jobs = [1, 2, "die", 3, 4, 5]
    finished = []
    with pytest.raises(UserError) as caught:
        for job, result in run_episodes(Work(run=square_or_die), jobs, Backend(workers=2, reruns=1),
                                        describe=lambda j: f"job-{j}", stream=io.StringIO()):
            finished.append((job, result))
    message = str(caught.value)
    assert "episode job-die" in message and "died 2 times" in message and "rerun" in message
    assert len(message.splitlines()) == 1
    assert all(result == job * job for job, result in finished)  # what finished came back, and correct
    # The rerun of the resume: the jobs that did not finish, without the broken one, all come back.
    rest = [j for j in jobs if j != "die" and j not in dict(finished)]
    again = dict(run_episodes(Work(run=square_or_die), rest, Backend(workers=2)))
    assert again == {j: j * j for j in rest}


def test_an_error_inside_a_job_is_raised_in_the_caller_and_no_worker_is_left():
    with pytest.raises(UserError, match="job fail is broken"):
        list(run_episodes(Work(run=square_or_die), [1, "fail", 2, 3], Backend(workers=2)))
    assert multiprocessing.active_children() == []


def test_ray_without_the_extra_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    from stage_sumo.cli import main

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    code = main(["collect", "--driver", "normal", "--scenario", "straight", "--episodes", "1",
                 "--out", str(tmp_path / "data"), "--ray"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert 'pip install -c constraints.txt -e ".[ray]"' in err
    assert not (tmp_path / "data").exists()  # refused before anything was written


def test_the_worker_server_preloads_modules_that_exist():
    """The server skips a module it cannot import without a word: a renamed module would silently cost every
    worker its imports again."""
    import importlib

    from stage_sumo.collect.runner import WORKER_MODULES as COLLECT_MODULES
    from stage_sumo.evaluation.jobs import WORKER_MODULES as EVAL_MODULES

    for name in (*EVAL_MODULES, *COLLECT_MODULES, "training.inference"):
        importlib.import_module(name)
