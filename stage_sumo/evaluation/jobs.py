"""One closed-loop episode of the evaluation as a self-contained job, and the code that runs it.

A job names everything its result depends on (scenario, seed, driver, style or style
sequence, checkpoint digests, limits), so its `key` can cache the result on disk and a
rerun skips it; a job is a pure function of itself (the world and the drivers are seeded),
so the result does not depend on which process runs it or in which order.
Workers keep one World per scenario (libsumo: one running SUMO per process, so the active
one is closed before another starts) and one loaded policy per checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass

import numpy as np

ENCODE_BATCH = 256
"""Samples per style-encoder forward pass (bounds memory for long episodes)."""
MEASURES_VERSION = "safety-2"
"""Episodes are driven with conflicts and wrong-way driving recorded, not ended on, so that one run gives
both the strict and the lenient completion (docs/safety.md). safety-2: the spawn also clears a follower whose
own IDM would brake harder than comfortable behind the new ego (before, an unavoidable conflict at 0.1 s), and
checks again after the insertion step: cached episodes rerun."""


@dataclass(frozen=True)
class Encoder:
    """A style encoder to run over the finished episode: a method's checkpoint."""

    name: str
    checkpoint: str
    sha256: str


@dataclass(frozen=True)
class EpisodeJob:
    """One episode to drive and measure.

    tag: which experiment asked for it: "sweep" (policy at a fixed style), "scripted",
        "imitation-source" (a `mixed` scripted episode), "imitation-replay".
    method: a variant name for policies, "scripted" (fixed aggressiveness) or "mixed".
    scenario: a scenario name or folder; seed: the episode seed.
    checkpoint / checkpoint_sha256: the policy (None for scripted drivers).
    style: a constant style; style_schedule: the style per step instead (imitation).
    aggressiveness: the scripted driver's (None for `mixed`: drawn from the seed).
    encoders: style encoders run over the recorded episode (per-step styles in the result).
    execute, shield, max_steps: as `stage-sumo drive`; None = the scenario's own limit.
    record_path: keep the driven path, speeds, plans and traffic snapshots (figure runs).
    plan_every_steps: with record_path, how often a plan and a snapshot are kept.
    source: the imitation source's job key (replays).
    scenario_sha256: digest of the scenario's definition (only for the key: an edited scenario reruns).
    """

    tag: str
    method: str
    scenario: str
    seed: int
    checkpoint: str | None = None
    checkpoint_sha256: str | None = None
    style: float | None = None
    style_schedule: tuple[float, ...] | None = None
    aggressiveness: float | None = None
    encoders: tuple[Encoder, ...] = ()
    execute: str = "controls"
    shield: bool = False
    max_steps: int | None = None
    record_path: bool = False
    plan_every_steps: int = 20
    source: str | None = None
    scenario_sha256: str = ""
    measures: str = MEASURES_VERSION
    """What the summary measures (only for the key: results from before strict/lenient completion rerun)."""

    @property
    def key(self) -> str:
        """Digest of what the result depends on (checkpoint contents, not their paths)."""
        identity = asdict(self)
        identity.pop("checkpoint")
        if identity["shield"]:
            from stage_sumo.drivers.shield import SHIELD_VERSION

            identity["shield"] = SHIELD_VERSION  # results of an older shield rerun
        else:
            identity.pop("shield")  # the keys of the runs from before the shield stay theirs
        identity["encoders"] = [(e.name, e.sha256) for e in self.encoders]
        text = json.dumps(identity, sort_keys=True, default=str)
        return hashlib.sha1(text.encode()).hexdigest()[:20]

    def describe(self) -> str:
        what = f"style {self.style:+.2f}" if self.style is not None else (
            "style sequence" if self.style_schedule is not None else
            f"aggressiveness {self.aggressiveness:.2f}" if self.aggressiveness is not None else "mixed")
        return f"{self.tag} {self.method} {self.scenario} seed {self.seed} {what}"


# --- worker side -------------------------------------------------------------------------------
_WORLDS = None
_POLICIES: dict = {}

WORKER_MODULES = ("training.inference", "stage_sumo.closed_loop", "stage_sumo.drivers.factory",
                  "stage_sumo.episode_metrics", "stage_sumo.evaluation.metrics", "stage_sumo.evaluation.recording",
                  "stage_sumo.observations", "stage_sumo.scenarios", "stage_sumo.sim.world")
"""What `run_job` imports: the local workers' server imports it once (`parallel.start_worker_server`)."""


def init_worker(torch_threads: int = 1) -> None:
    """Pool initializer: the job's torch threads, set once per process (1: results match a serial run)."""
    from training import set_inference_threads

    set_inference_threads(torch_threads)


def close_worlds() -> None:
    if _WORLDS is not None:
        _WORLDS.close()


def _world(scenario: str, seed: int):
    """The job's World (a per-episode family: the map of this seed); one SUMO per process.

    Conflicts, wrong way and red lights are recorded, not ended on: the strict completion is read up to the first
    failure, the lenient one (as before they were measured) where the episode ends.
    """
    global _WORLDS
    from stage_sumo.scenarios import EpisodeWorlds
    from stage_sumo.sim.world import WorldConfig

    if _WORLDS is None:
        _WORLDS = EpisodeWorlds(config=WorldConfig(conflict_ends_episode=False, wrong_way_ends_episode=False,
                                                     red_light_ends_episode=False))
    return _WORLDS.get(scenario, seed)


def _policy(path: str):
    from training import load_policy

    if path not in _POLICIES:
        _POLICIES[path] = load_policy(path)
    return _POLICIES[path]


def _driver(job: EpisodeJob):
    from stage_sumo.drivers.factory import MIXED_DRIVER, POLICY_DRIVER, SCRIPTED_AT, DriverSpec, make_driver

    if job.method == MIXED_DRIVER:
        return make_driver(DriverSpec(MIXED_DRIVER))
    if job.method == SCRIPTED_AT:
        return make_driver(DriverSpec(SCRIPTED_AT, aggressiveness=float(job.aggressiveness)))
    first = job.style if job.style is not None else (job.style_schedule[0] if job.style_schedule else 0.0)
    spec = DriverSpec(POLICY_DRIVER, checkpoint=job.checkpoint, style=float(np.clip(first, -1, 1)), execute=job.execute,
                      shield=job.shield)
    return make_driver(spec, policy=_policy(job.checkpoint))


def _builders(job: EpisodeJob) -> tuple[dict, dict]:
    """One ObservationBuilder per distinct observation spec among the job's encoders."""
    from stage_sumo.observations import observation_config_for
    from stage_sumo.observations import ObservationBuilder

    builders, key_of = {}, {}
    for encoder in job.encoders:
        spec = _policy(encoder.checkpoint).observation_spec
        key = json.dumps({k: v["shape"] for k, v in sorted(spec.items())})
        if key not in builders:
            builders[key] = ObservationBuilder(observation_config_for(spec))
        key_of[encoder.name] = key
    return builders, key_of


def run_job(job: EpisodeJob) -> dict:
    """Drive the episode, summarise it, run the encoders: a JSON-ready dict (see `EpisodeJob`)."""
    from stage_sumo.closed_loop import run_episode
    from stage_sumo.episode_metrics import summarize
    from stage_sumo.evaluation.metrics import throttle_brake_counts
    from stage_sumo.evaluation.recording import InstrumentedDriver, round_values

    started = time.perf_counter()
    from stage_sumo.scenarios import resolve_scenario

    source = resolve_scenario(job.scenario)
    world = _world(job.scenario, job.seed)
    builders, key_of = _builders(job)
    inner = _driver(job)
    driver = InstrumentedDriver(inner, builders, job.style_schedule, job.plan_every_steps if job.record_path else 0)
    trace = run_episode(world, driver, job.seed, max_steps=job.max_steps)
    result = {
        "key": job.key, "tag": job.tag, "method": job.method, "scenario": source.label, "seed": job.seed,
        "style": job.style, "aggressiveness": driver.aggressiveness if job.method in ("scripted", "mixed") else None,
        "source": job.source,
        "summary": summarize(trace, job.style),
        "throttle_brake_counts": throttle_brake_counts(trace.throttle, trace.brake).tolist(),
        "styles_applied": [round(float(s), 6) for s in trace.style] if job.style_schedule is not None else None,
    }
    if job.shield:
        result["shield_vetoes"] = len(inner.shield.vetoes)  # steps the shield changed the action on
    encoded = {}
    for encoder in job.encoders:
        if not driver.poses:
            encoded[encoder.name] = []
            continue
        policy = _policy(encoder.checkpoint)
        obs, action = driver.encoder_inputs(trace, key_of[encoder.name], policy.chunk_size)
        values = []
        for lo in range(0, len(driver.poses), ENCODE_BATCH):
            part = slice(lo, lo + ENCODE_BATCH)
            values.append(policy.encode_style({k: v[part] for k, v in obs.items()},
                                              {k: v[part] for k, v in action.items()}))
        encoded[encoder.name] = [float(v) for v in np.concatenate(values)]
    result["encoded"] = encoded
    if world.scenario.generated:
        from stage_sumo.scenarios.generate import map_record

        result["map"] = map_record(world.scenario)
    if job.record_path:
        result["path"] = {"x": round_values(trace.x), "y": round_values(trace.y), "speed": round_values(trace.speed),
                          "start": round_values(driver.poses[0]) if driver.poses else None}
        result["plans"] = driver.plans
        result["snapshots"] = driver.snapshots
    result["wall_s"] = round(time.perf_counter() - started, 3)
    return result


def run_job_safely(job: EpisodeJob) -> dict:
    """`run_job` for a pool: an exception comes back as a message instead of killing the pool."""
    try:
        return run_job(job)
    except Exception as err:  # noqa: BLE001 - reported by the parent with the job's description
        reason = str(err).strip().splitlines()[0] if str(err).strip() else ""
        return {"key": job.key, "error": f"{type(err).__name__}: {reason}"[:300]}

