"""Run episode jobs in parallel, one simulation per process: a local process pool or a Ray cluster.

The one place where episodes leave the calling process (collect, eval, anything else that
drives many independent episodes). The caller hands over a `Work` (module-level callables, so
they pickle by reference) and its jobs, and gets `(job, result)` pairs back as episodes finish,
in completion order; the caller alone writes files, so an output directory only has to exist
where the command runs, and what it writes does not depend on the backend or the worker count.

Why not `multiprocessing.Pool` or `ProcessPoolExecutor`: when a worker dies (`kill -9`, a crash
inside SUMO), Pool re-spawns it but never returns the lost task (the run hangs forever), and
ProcessPoolExecutor breaks as a whole without saying which job was lost. Here each worker has
its own pipe and the parent waits on the pipes and the process sentinels together, so a death
is seen at once, pinned on the episode that worker was running, and that episode alone is run
again (at most `reruns` times) by a fresh worker. Ray does the same with task retries.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import sys
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Any

from stage_sumo.errors import UserError

DEFAULT_RERUNS = 2
"""An episode whose worker died is run again this many times before the run stops."""

RAY_INSTALL_HINT = 'pip install -c constraints.txt -e ".[ray]"'

RESUME_HINT = "finished episodes are kept: rerun the same command to resume"


@dataclass(frozen=True)
class Work:
    """What a worker runs for each job.

    run: job -> result (both picklable); may keep per-process caches (a World per scenario).
    setup: called with `setup_args` once per local worker process, and before every Ray task.
    teardown: called after every Ray task, in `finally`: a Ray worker process is shared by
        many tasks (and jobs), so each task closes the SUMO it opened instead of leaving one running;
        and by a local worker when it is told to stop, before it exits.
    preload: modules the local workers need (torch, the simulator, the drivers), imported once in
        the process they are forked from (`start_worker_server`) instead of in every worker.
    """

    run: Callable[[Any], Any]
    setup: Callable[..., None] | None = None
    setup_args: tuple = ()
    teardown: Callable[[], None] | None = None
    preload: tuple[str, ...] = ()


@dataclass(frozen=True)
class Backend:
    """Where episodes run (from `--workers K` / `--ray [ADDRESS]`).

    workers: local processes, one SUMO each (ignored with Ray: the cluster's CPUs decide).
    ray_address: None = local processes; "auto" = the running cluster (`ray start`, or RAY_ADDRESS);
        "local" = a throw-away cluster on this machine, for this process; else the HOST:PORT of a cluster
        this machine is a node of.
    reruns: how often an episode whose worker died is run again before the run stops.
    """

    workers: int = 1
    ray_address: str | None = None
    reruns: int = DEFAULT_RERUNS

    def __post_init__(self):
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.reruns < 0:
            raise ValueError(f"reruns must be >= 0, got {self.reruns}")

    @property
    def uses_ray(self) -> bool:
        return self.ray_address is not None

    @property
    def parallel(self) -> bool:
        """False: the caller drives its episodes in its own process."""
        return self.uses_ray or self.workers > 1

    def describe(self) -> str:
        if self.uses_ray:
            return f"Ray cluster {self.ray_address}"
        return f"{self.workers} worker process(es)"


def run_episodes(work: Work, jobs: Iterable, backend: Backend, describe: Callable[[Any], str] = str,
                 stream=sys.stderr) -> Iterator[tuple[Any, Any]]:
    """Yield `(job, result)` for every job as it finishes (completion order, not job order).

    An exception raised by `work.run` is raised here (the run stops; finished results were yielded
    already). A worker that dies costs its episode one attempt; after `backend.reruns` reruns the run
    stops with a one-line UserError naming the episode (`describe(job)`). Closing the generator
    early (an error in the caller, Ctrl-C) stops every worker.
    """
    jobs = list(jobs)
    if not jobs:
        return iter(())
    if backend.uses_ray:
        return _run_on_ray(work, jobs, backend, describe)
    return _run_in_processes(work, jobs, min(backend.workers, len(jobs)), backend.reruns, describe, stream)


def require_ray():
    """The `ray` module, or a one-line UserError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise UserError(f"--ray needs the optional Ray extra: {RAY_INSTALL_HINT}") from None
    return ray


# --- local processes ---------------------------------------------------------------------------
WORKER_START_METHOD = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
"""How local workers start: forked from a server process that imported `Work.preload` once (where the platform
has no forkserver, Windows, spawned as before).

Why not "spawn": every worker imported torch, numba's kernels and the simulator itself, ~2-3 s of
CPU each, paid again by every worker of every run and competing for the same two cores as the
parent. Why not "fork" from the caller: the caller may hold a running libsumo simulation, torch's
thread pools or a Ray connection, none of which survives a fork. The server is a fresh interpreter
that imports the modules and runs nothing else: no simulation, no torch op, no threads, so a worker
forked from it has what a spawned one would have had, already imported."""


def start_worker_server(modules: Iterable[str] = ()) -> None:
    """Start the server local workers are forked from, importing `modules` in it, now and in the background.

    A caller that knows it will run local workers calls this first thing, so the server's imports
    overlap its own set-up (reading checkpoints, planning jobs); `run_episodes` starts it otherwise.
    Idempotent: once the server runs, later module lists are not imported there (workers import
    what they miss themselves).
    """
    if WORKER_START_METHOD != "forkserver":
        return
    context = multiprocessing.get_context(WORKER_START_METHOD)
    context.set_forkserver_preload(sorted(set(modules)))
    from multiprocessing import forkserver

    forkserver.ensure_running()


@dataclass
class _Worker:
    process: multiprocessing.process.BaseProcess
    conn: Any
    job_index: int | None = None


def _worker_main(conn, work: Work) -> None:
    """A worker process: set up once, then run jobs from the pipe until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle (it stops us)
    setup_error = None
    try:
        if work.setup is not None:
            work.setup(*work.setup_args)
    except BaseException as err:  # noqa: BLE001 - reported for every job this worker gets
        setup_error = _portable(err)
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            _exit_worker(work)
        index, job = message
        if setup_error is not None:
            reply = (index, False, setup_error)
        else:
            try:
                reply = (index, True, work.run(job))
            except BaseException as err:  # noqa: BLE001 - raised again in the parent
                reply = (index, False, _portable(err))
        conn.send(reply)


def _exit_worker(work: Work) -> None:
    """Close what the worker opened and leave at once.

    Why `os._exit`: results went back through the pipe and the parent writes every file, so nothing
    of a worker needs finalising but its simulation (the teardown); letting the interpreter tear torch,
    numba and SUMO down took ~0.7 s per worker at the end of every run, and the parent waits for it.
    """
    code = 0
    try:
        if work.teardown is not None:
            work.teardown()
    except BaseException:  # noqa: BLE001 - nothing is left to report it to; the exit code says it
        code = 1
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def _portable(err: BaseException) -> BaseException:
    """The exception itself if it survives pickling, else a RuntimeError with its one-line message."""
    try:
        pickle.loads(pickle.dumps(err))
        return err
    except Exception:  # noqa: BLE001
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        return RuntimeError(f"{type(err).__name__}: {first}")


def _run_in_processes(work: Work, jobs: list, workers: int, reruns: int, describe, stream) -> Iterator:
    start_worker_server(work.preload)
    ctx = multiprocessing.get_context(WORKER_START_METHOD)

    def start() -> _Worker:
        parent_end, child_end = ctx.Pipe()
        process = ctx.Process(target=_worker_main, args=(child_end, work), daemon=True)
        process.start()
        child_end.close()  # the parent's copy: EOF on our end once the child is gone
        return _Worker(process, parent_end)

    queue = deque(range(len(jobs)))
    deaths = [0] * len(jobs)
    pool = [start() for _ in range(workers)]
    try:
        while queue or any(w.job_index is not None for w in pool):
            for slot, worker in enumerate(pool):
                if worker.job_index is None and queue:
                    pool[slot] = worker = _hand_over(worker, queue.popleft(), jobs, start)
            busy = [w for w in pool if w.job_index is not None]
            ready = set(wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
            for worker in busy:
                if worker.conn not in ready and worker.process.sentinel not in ready:
                    continue
                reply = _receive(worker)
                if reply is None:  # the process is gone and left no answer
                    index = worker.job_index
                    deaths[index] += 1
                    _discard(worker)
                    worker.job_index = None  # nothing of it is left to stop
                    code = worker.process.exitcode
                    if deaths[index] > reruns:
                        raise UserError(f"episode {describe(jobs[index])}: its worker process died "
                                        f"{deaths[index]} times (last exit code {code}); {RESUME_HINT}")
                    pool[pool.index(worker)] = start()
                    print(f"stage-sumo: a worker process died (exit code {code}) during episode "
                          f"{describe(jobs[index])}; running it again ({deaths[index]} of {reruns})",
                          file=stream, flush=True)
                    queue.appendleft(index)
                    continue
                index, ok, value = reply
                worker.job_index = None
                if not ok:
                    raise value
                yield jobs[index], value
    finally:
        _stop(pool)


def _hand_over(worker: _Worker, index: int, jobs: list, start) -> _Worker:
    """Send job `index` to `worker`, or to a fresh one if it died while idle (that costs the job nothing)."""
    for _ in range(2):
        try:
            if worker.process.is_alive():
                worker.conn.send((index, jobs[index]))
                worker.job_index = index
                return worker
        except (OSError, ValueError):
            pass
        _discard(worker)
        worker = start()
    raise UserError("could not start a worker process; " + RESUME_HINT)


def _receive(worker: _Worker):
    """The worker's reply, or None if it died without one (a reply sent just before dying still counts)."""
    try:
        if worker.conn.poll():
            return worker.conn.recv()
    except (EOFError, OSError, pickle.UnpicklingError):  # died mid-reply
        return None
    return None  # only the sentinel fired: the process ended without answering


def _discard(worker: _Worker) -> None:
    worker.conn.close()
    if worker.process.is_alive():
        worker.process.kill()
    worker.process.join()


def _stop(pool: list[_Worker]) -> None:
    """Idle workers are asked to stop; busy ones (an error or Ctrl-C elsewhere) are killed."""
    for worker in pool:
        if worker.job_index is None:
            try:
                worker.conn.send(None)
            except (OSError, ValueError):
                pass
        else:
            worker.process.kill()
    for worker in pool:
        worker.process.join(10)
        if worker.process.is_alive():
            worker.process.kill()
            worker.process.join()
        worker.conn.close()


# --- Ray ---------------------------------------------------------------------------------------
def _ray_task(work: Work, job):
    """One episode in a Ray worker: fresh state (a fresh SUMO), closed whatever happens."""
    try:
        if work.setup is not None:
            work.setup(*work.setup_args)
        return work.run(job)
    finally:
        if work.teardown is not None:
            work.teardown()


def connect_ray(address: str):
    """`ray.init` for `address` (see `Backend.ray_address`) unless this process is connected already.

    The connection stays until the process ends (Ray closes it at exit): a command that runs episodes
    in rounds (eval's imitation replays) keeps the cluster's warm worker processes, which belong to
    one connection; a new connection starts new ones (seconds each: they import the project).
    """
    import logging

    ray = require_ray()
    if ray.is_initialized():
        return ray
    options = {"logging_level": logging.WARNING, "log_to_driver": False}
    try:
        if address == "local":
            # Ray runs its workers at niceness 15: on a machine busy with anything else they starve (measured
            # 10x slower). Here they are this command's own episodes, as the local pool's processes are (nice
            # 0); a RAY_worker_niceness the user set wins. A `ray start` cluster keeps what it was started with.
            os.environ.setdefault("RAY_worker_niceness", "0")
            ray.init(include_dashboard=False, **options)
        else:
            ray.init(address=address, **options)
    except ConnectionError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise UserError(f"--ray {address}: no Ray cluster reachable ({first}); start one with "
                        "`ray start --head` (see README, Running on a cluster) or use --ray local") from None
    return ray


def _run_on_ray(work: Work, jobs: list, backend: Backend, describe) -> Iterator:
    ray = connect_ray(backend.ray_address)
    from ray.exceptions import RayError, RayTaskError

    task = ray.remote(_ray_task).options(num_cpus=1, max_retries=backend.reruns, retry_exceptions=False)
    work_ref = ray.put(work)
    job_of = {task.remote(work_ref, job): job for job in jobs}
    try:
        while job_of:
            done, _ = ray.wait(list(job_of), num_returns=1)
            ref = done[0]
            job = job_of.pop(ref)
            try:
                result = ray.get(ref)
            except RayTaskError as err:  # the job itself raised: the same error as a local run
                cause = err.cause if isinstance(getattr(err, "cause", None), BaseException) else None
                if cause is not None:
                    raise cause from None
                raise UserError(f"episode {describe(job)} failed on the Ray cluster: "
                                f"{str(err).strip().splitlines()[0]}") from None
            except RayError as err:  # worker or node lost more often than the retries allow
                raise UserError(f"episode {describe(job)}: its Ray worker was lost {backend.reruns + 1} times "
                                f"({type(err).__name__}); {RESUME_HINT}") from None
            del ref
            yield job, result
    finally:
        for ref in job_of:
            try:
                ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - already finished or its worker is gone
                pass
        job_of.clear()
