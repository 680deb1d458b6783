"""Which episodes the experiments need, as jobs (one list per round; replays depend on round one).

Round one: every policy at every style of the sweep (A, B-i, C), scripted drivers at fixed
aggressiveness with every style encoder run over them (B-iii, C's expert rows), and the
held-out `mixed` scripted episodes encoded by STAGE (B-ii's sources). Round two: the replays
of those encoded style sequences through STAGE and cvae-discrete (B-ii).
"""

from __future__ import annotations

import numpy as np

from stage_sumo.evaluation.config import EvalConfig
from stage_sumo.evaluation.jobs import Encoder, EpisodeJob
from stage_sumo.evaluation.methods import Method

REPLAY_METHODS = ("stage", "cvae-discrete")
"""The imitation experiment compares these two, each re-encoded by its own style encoder."""


def encoder_of(method: Method) -> Encoder:
    return Encoder(method.name, method.checkpoint, method.sha256)


def sweep_styles(method: Method, config: EvalConfig) -> tuple[float, ...]:
    """Styles a method is driven at: the sweep; plus the class styles for cvae-discrete; 0 without style."""
    if not method.has_style:
        return (0.0,)
    if method.style_kind == "discrete":
        return tuple(sorted(set(config.styles) | set(config.discrete_styles)))
    return config.styles


def sweep_jobs(config: EvalConfig, methods: list[Method], scenarios: list[str]) -> list[EpisodeJob]:
    jobs = []
    for method in methods:
        for scenario in scenarios:
            for seed in config.seed_list:
                for style in sweep_styles(method, config):
                    jobs.append(EpisodeJob(
                        "sweep", method.name, scenario, seed, method.checkpoint, method.sha256, style=float(style),
                        execute=config.execute, shield=config.shield, max_steps=config.max_steps,
                        record_path=method.name == "stage" and seed == config.first_seed,
                        plan_every_steps=config.plan_every_steps))
    return jobs


def scripted_jobs(config: EvalConfig, methods: list[Method], scenarios: list[str]) -> list[EpisodeJob]:
    encoders = tuple(encoder_of(m) for m in methods if m.has_encoder)
    return [EpisodeJob("scripted", "scripted", scenario, seed, aggressiveness=float(a), encoders=encoders,
                       max_steps=config.max_steps)
            for a in config.aggressiveness for scenario in scenarios for seed in config.seed_list]


def imitation_source_jobs(config: EvalConfig, methods: list[Method], scenarios: list[str]) -> list[EpisodeJob]:
    stage = next((m for m in methods if m.name == "stage"), None)
    if stage is None:
        return []
    return [EpisodeJob("imitation-source", "mixed", scenario, seed, encoders=(encoder_of(stage),),
                       max_steps=config.max_steps)
            for scenario in scenarios for seed in config.imitation_seeds]


def imitation_replay_jobs(config: EvalConfig, methods: list[Method], sources: list[EpisodeJob],
                          results: dict[str, dict]) -> list[EpisodeJob]:
    """Drive each replay method with the source's STAGE-encoded style sequence (clipped to [-1, 1])."""
    jobs = []
    for source in sources:
        sequence = results[source.key]["encoded"].get("stage") or []
        if not sequence:
            continue
        schedule = tuple(float(v) for v in np.clip(sequence, -1.0, 1.0))
        for method in methods:
            if method.name in REPLAY_METHODS:
                jobs.append(EpisodeJob(
                    "imitation-replay", method.name, source.scenario, source.seed, method.checkpoint, method.sha256,
                    style_schedule=schedule, encoders=(encoder_of(method),), execute=config.execute,
                    shield=config.shield, max_steps=config.max_steps, source=source.key,
                    scenario_sha256=source.scenario_sha256))
    return jobs
