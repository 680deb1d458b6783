"""The collection loop: plan the episodes, skip the finished ones, drive the rest (here, in processes or on Ray).

Parallel collection runs through `stage_sumo.parallel` (one SUMO per process: libsumo).
A worker drives an episode and encodes its file; the bytes and the manifest entry come
back, and only this process writes (episode file atomically, then the manifest), so
`--out` only has to exist where the command runs. An episode's content depends on its
job alone (scenario, driver, seed), so the files are identical whatever the backend or
the number of workers.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from contextlib import closing
from dataclasses import dataclass, field, replace
from pathlib import Path

from stage_sumo.collect.episode import CollectJob, record_episode
from stage_sumo.collect.format import episode_seed
from stage_sumo.collect.summary import format_summary, summary_rows
from stage_sumo.collect.store import (DatasetStore, episode_file_bytes, existing_observation_spec,
                                      same_observations, write_episode_bytes)
from stage_sumo.drivers.human import HumanStop
from stage_sumo.drivers.factory import HUMAN_DRIVERS, POLICY_DRIVER, DriverSpec, make_driver
from stage_sumo.drivers.recovery import ActionNoiseConfig, TakeoverConfig
from stage_sumo.errors import UserError
from stage_sumo.observations import ObservationBuilder, ObservationConfig, observation_config_for, observation_spec
from stage_sumo.parallel import Backend, Work, run_episodes
from stage_sumo.scenarios import EpisodeWorlds
from stage_sumo.sim.world import World, WorldConfig

@dataclass(frozen=True)
class CollectConfig:
    """One `stage-sumo collect` invocation, validated by the CLI."""

    driver: str
    scenarios: tuple[str, ...]
    episodes: int
    """Per scenario."""
    seed: int
    out: Path
    scenario_sources: tuple[str, ...] = ()
    """What to load each scenario from (a `ScenarioSource.spec`: a name under networks/, a folder, or
    `<family>:random` for a map per episode); default: the names."""
    aggressiveness: float | None = None
    """Overrides the preset's aggressiveness (scripted presets only)."""
    workers: int = 1
    ray_address: str | None = None
    """Run the episodes on this Ray cluster ("auto", "local", HOST:PORT) instead of local processes."""
    gui: bool = False
    overwrite: bool = False
    progress: bool = True
    realtime_factor: float = 1.0
    """Human drivers: 1 = real time (10 Hz), 2 = twice as fast, 0 = as fast as possible (tests)."""
    wheel_profile: Path | None = None
    joystick_index: int = 0
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    noise: ActionNoiseConfig = field(default_factory=ActionNoiseConfig)
    """DART: noise on the executed controls of a scripted driver (labels stay clean)."""
    checkpoint: Path | None = None
    """`--driver policy`: the policy that drives (None: the bundled model)."""
    expert: str = "mixed"
    """`--driver policy`: the shadow expert, `mixed` (aggressiveness from the episode's style) or a preset."""
    takeover: TakeoverConfig = field(default_factory=TakeoverConfig)

    @property
    def human(self) -> bool:
        return self.driver in HUMAN_DRIVERS

    def scenario_source(self, name: str) -> str:
        sources = dict(zip(self.scenarios, self.scenario_sources)) if self.scenario_sources else {}
        return sources.get(name, name)

    @property
    def relabels(self) -> bool:
        """A policy drives and a scripted expert labels (DAgger)."""
        return self.driver == POLICY_DRIVER

    @property
    def backend(self) -> Backend:
        return Backend(workers=self.workers, ray_address=self.ray_address)

    @property
    def driver_spec(self) -> DriverSpec:
        """The driver this collection drives with, as the driver factory takes it."""
        return DriverSpec(name=self.driver, aggressiveness=self.aggressiveness, noise=self.noise,
                          checkpoint=self.checkpoint, expert=self.expert if self.relabels else None,
                          takeover=self.takeover, realtime_factor=self.realtime_factor,
                          window_title=f"stage-sumo collect: {self.driver}", wheel_profile=self.wheel_profile,
                          joystick_index=self.joystick_index)

    def fixed_aggressiveness(self) -> float | None:
        """The aggressiveness every episode is recorded with: the preset's, the override, or a fixed
        expert's (None: drawn per episode, or a person)."""
        return self.driver_spec.fixed_aggressiveness


@dataclass
class CollectResult:
    collected: list[dict]
    skipped: int
    entries: list[dict]
    """Every episode of the dataset after this run (for the summary)."""
    stopped_by_user: bool = False

    def summary(self) -> str:
        return format_summary(summary_rows(self.entries))


@dataclass(frozen=True)
class EpisodeFile:
    """A driven episode as it travels back from a worker: its manifest entry and its encoded file."""

    entry: dict
    data: bytes
    steps: int


def plan_jobs(config: CollectConfig) -> list[CollectJob]:
    """Every episode the command asks for, in a fixed order (scenario by scenario, then index)."""
    jobs = []
    for scenario in config.scenarios:
        taken: set[int] = set()
        for index in range(config.episodes):
            seed = episode_seed(config.seed, scenario, index, taken)
            taken.add(seed)
            jobs.append(CollectJob(scenario=scenario, driver=config.driver, seed=seed, index=index,
                                   base_seed=config.seed, aggressiveness=config.fixed_aggressiveness(),
                                   human=config.human))
    return jobs


def _check_same_job(existing: dict, job: CollectJob) -> None:
    """A finished episode with this id must be the episode this command would produce."""
    if job.aggressiveness is not None and existing.get("aggressiveness") is not None \
            and abs(existing["aggressiveness"] - job.aggressiveness) > 1e-6:
        raise UserError(f"{existing['file']} was collected with aggressiveness {existing['aggressiveness']}, "
                        f"this command asks for {job.aggressiveness}; use another --out or --overwrite")


class EpisodeCollector:
    """Drives episodes in this process: one World at a time (libsumo), changed when the scenario or map changes."""

    def __init__(self, config: CollectConfig, driver=None):
        self.config = config
        self.builder = ObservationBuilder(config.observation)
        self._worlds = EpisodeWorlds(config=config.world, gui=config.gui)
        self._driver = driver
        self.steps = 0

    def world_for(self, scenario: str, seed: int) -> World:
        return self._worlds.get(self.config.scenario_source(scenario), seed)

    def driver(self):
        if self._driver is None:
            if self.config.relabels:
                import torch

                torch.set_num_threads(1)  # one SUMO and one small network per process; workers add processes
            self._driver = make_driver(self.config.driver_spec)
        return self._driver

    def run(self, job: CollectJob) -> EpisodeFile:
        world = self.world_for(job.scenario, job.seed)
        before = self.steps

        def count(_world):
            self.steps += 1

        try:
            driver = self.driver()
            recorded = record_episode(world, driver, self.builder, job, on_step=count)
            if hasattr(driver, "episode_finished"):
                driver.episode_finished(world)  # a person sees how the episode ended
        except (UserError, HumanStop):
            raise
        except Exception as err:  # SUMO fatal errors: name the episode, keep the message to one line
            self.close()
            first = str(err).strip().splitlines()[0] if str(err).strip() else ""
            raise UserError(f"episode {job.episode_id} failed: {type(err).__name__}: {first}") from None
        return EpisodeFile(entry=recorded.entry, data=episode_file_bytes(recorded.table), steps=self.steps - before)

    def close(self) -> None:
        self._worlds.close()


# -- worker processes (local or Ray) ------------------------------------------------------
_WORKER: EpisodeCollector | None = None


WORKER_MODULES = ("stage_sumo.collect.runner",)
"""What a collect worker imports (this module imports the simulator, drivers and observations): the local workers'
server imports it once (`parallel.start_worker_server`); a policy driver adds the inference module (torch)."""


def _init_worker(config: CollectConfig) -> None:
    global _WORKER
    _WORKER = EpisodeCollector(config)


def _work(job: CollectJob) -> EpisodeFile:
    return _WORKER.run(job)


def _close_worker() -> None:
    if _WORKER is not None:
        _WORKER.close()


# -- the loop -------------------------------------------------------------------------
def with_dataset_observations(config: CollectConfig, stream=sys.stderr) -> CollectConfig:
    """`config` recording the observations of the dataset already in `config.out`, when that is another spec.

    A dataset is one format: episodes added to it (a DAgger round, more seeds) must have the shapes of
    those already there, or no trainer could read them together. When the default spec has grown since
    the dataset was started (version 3 added traffic signals), its episodes go on being recorded with
    the spec it was started with (`observation_config_for`), instead of refusing the folder.
    """
    if config.overwrite:
        return config
    existing = existing_observation_spec(config.out)
    if existing is None or same_observations(existing, observation_spec(config.observation)):
        return config
    observation = observation_config_for(existing, owner=f"the dataset in {config.out}")
    print(f"stage-sumo collect: {config.out} was started with another observation spec (an earlier version, or "
          "--observations-like / --history-range-m); "
          "recording these episodes with it", file=stream)
    return replace(config, observation=observation)


def collect(config: CollectConfig, driver=None, stream=sys.stderr) -> CollectResult:
    """Collect every missing episode of `config` into `config.out`; returns what was done.

    `driver` replaces the scripted driver (human drivers are passed in by the CLI).
    """
    config = with_dataset_observations(config, stream)
    spec = observation_spec(config.observation)
    store = DatasetStore(config.out, spec, config.world.step_length_s, overwrite=config.overwrite)
    store.warn(stream)
    jobs = plan_jobs(config)
    pending = []
    for job in jobs:
        existing = store.get(job.episode_id)
        if existing is None:
            pending.append(job)
        else:
            try:
                _check_same_job(existing, job)
            except UserError:
                store.close()
                raise
    skipped = len(jobs) - len(pending)
    if skipped:
        print(f"stage-sumo collect: {skipped} of {len(jobs)} episodes already in {config.out}, skipping them",
              file=stream)
    progress = _Progress(len(pending), enabled=config.progress, stream=stream)
    collected: list[dict] = []
    stopped = False

    def keep(job: CollectJob, episode: EpisodeFile) -> None:
        write_episode_bytes(config.out, job.file, episode.data)
        store.add(episode.entry)
        collected.append(episode.entry)
        progress.episode_done(episode.entry, episode.steps)

    try:
        if config.backend.parallel and (len(pending) > 1 or config.ray_address is not None):
            work = Work(run=_work, setup=_init_worker, setup_args=(config,), teardown=_close_worker,
                        preload=WORKER_MODULES + (("training.inference",) if config.relabels else ()))
            with closing(run_episodes(work, pending, config.backend, describe=_describe, stream=stream)) as finished:
                for job, episode in finished:
                    keep(job, episode)
        else:
            collector = EpisodeCollector(config, driver=driver)
            try:
                for job in pending:
                    try:
                        episode = collector.run(job)
                    except HumanStop:
                        stopped = True
                        break
                    keep(job, episode)
            finally:
                collector.close()
    finally:
        progress.close()
        store.close()
    return CollectResult(collected=collected, skipped=skipped, entries=list(store.manifest()["episodes"]),
                         stopped_by_user=stopped)


def _describe(job: CollectJob) -> str:
    return job.episode_id


class _Progress:
    """tqdm bar over episodes with steps/s and the outcomes so far."""

    def __init__(self, total: int, enabled: bool, stream):
        self.t0 = time.perf_counter()
        self.steps = 0
        self.outcomes: Counter = Counter()
        self.bar = None
        if enabled and total:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="ep", desc="collect", file=stream, dynamic_ncols=True)

    def episode_done(self, entry: dict, steps: int) -> None:
        self.steps += steps
        self.outcomes[entry["outcome"]] += 1
        if self.bar is not None:
            rate = self.steps / max(time.perf_counter() - self.t0, 1e-9)
            outcomes = " ".join(f"{k}={v}" for k, v in sorted(self.outcomes.items()))
            self.bar.set_postfix_str(f"{rate:.0f} steps/s {outcomes}", refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
