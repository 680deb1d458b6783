"""Run episode jobs serially, in worker processes or on Ray, caching every result on disk as it arrives.

The cache makes a long evaluation resumable: an interrupted run leaves one JSON file per
finished episode, and the next run with the same jobs (same keys) only drives the rest.
Parallel runs go through `stage_sumo.parallel` (a dying worker costs its episode a rerun,
never a hang); results come back here and only this process writes the cache.
Results are keyed, never positional, so the order in which workers finish does not matter.
"""

from __future__ import annotations

import json
from contextlib import closing
from pathlib import Path

from stage_sumo.episode_metrics import upgrade_summary
from stage_sumo.errors import UserError
from stage_sumo.evaluation.jobs import WORKER_MODULES, EpisodeJob, close_worlds, init_worker, run_job_safely
from stage_sumo.files import atomic_write
from stage_sumo.parallel import Backend, Work, run_episodes


class ResultCache:
    """One `<key>.json` per finished job in a directory (written atomically)."""

    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        return self.directory / f"{key}.json"

    def get(self, key: str) -> dict | None:
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            result = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            return None  # a damaged entry is simply run again
        if isinstance(result, dict) and isinstance(result.get("summary"), dict):
            result["summary"] = upgrade_summary(result["summary"])  # written before the keys had units
        return result

    def put(self, result: dict) -> None:
        text = json.dumps(result, allow_nan=False, separators=(",", ":"))
        atomic_write(self.path(result["key"]), lambda tmp: tmp.write_text(text, encoding="utf-8"))


def run_jobs(jobs: list[EpisodeJob], cache: ResultCache, backend: Backend = Backend(), desc: str = "episodes",
             progress: bool = True, torch_threads: int = 1) -> dict[str, dict]:
    """Every job's result by key: cached ones read back, the others driven (here, in processes or on Ray).

    `torch_threads` is set once in each worker process (and before each Ray task); a serial run
    sets it in this process and restores the caller's setting afterwards.
    """
    from tqdm import tqdm

    unique = {job.key: job for job in jobs}
    results, pending = {}, []
    for key, job in unique.items():
        cached = cache.get(key)
        if cached is not None:
            results[key] = cached
        else:
            pending.append(job)
    # Same-scenario jobs next to each other: a worker then rarely switches its SUMO network.
    pending.sort(key=lambda j: (j.scenario, j.method, j.seed))
    bar = tqdm(total=len(unique), initial=len(results), desc=desc, unit="ep", disable=not progress, leave=False)

    def take(result: dict) -> None:
        if "error" in result:
            job = unique[result["key"]]
            raise UserError(f"episode failed ({job.describe()}): {result['error']}; finished episodes are "
                            "cached, rerun the same command to resume")
        cache.put(result)
        results[result["key"]] = result
        bar.update(1)

    try:
        if not pending:
            pass
        elif not backend.parallel or (len(pending) == 1 and not backend.uses_ray):
            import torch

            threads = torch.get_num_threads()
            init_worker(torch_threads)
            try:
                for job in pending:
                    take(run_job_safely(job))
            finally:
                torch.set_num_threads(threads)
                close_worlds()
        else:
            work = Work(run=run_job_safely, setup=init_worker, setup_args=(torch_threads,), teardown=close_worlds,
                        preload=WORKER_MODULES)
            with closing(run_episodes(work, pending, backend, describe=EpisodeJob.describe)) as finished:
                for _job, result in finished:
                    take(result)
    finally:
        bar.close()
    return results

