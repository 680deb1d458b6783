"""`stage-sumo bench`: where users wait, measured: env steps/s, the policy step, closed-loop eval.

env: steps/s with full observations on each scenario, against bare libsumo stepping the same
    traffic (same seed, same flows, same warm-up) in the same run; vehicle counts for both.
policy: the bundled (or given) model's step at batch 1, median and p90 (wall) and the median CPU time,
    with 1 thread and with torch's default, on an idle machine and with one core kept busy by another
    process; the default (traced graph) and the eager model call interleaved in the same run; and the
    per-sample cost of `act_batch` at larger batches.
eval: closed-loop evaluation episodes per minute (the policy at fixed styles) with 1 and K workers.
safety: the safety measures' cost per step (`SafetyMonitor.measure`) on a recorded scripted episode, the
    fast monitor against the reference hot paths (`sim/safety_reference.py`) on the same states,
    interleaved, median of --repeats runs, and its share of a world step.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import subprocess
import sys
import time

import numpy as np

from stage_sumo.errors import UserError
from stage_sumo.scenarios.resolve import SCENARIO_HELP

EXAMPLE = """\
examples:
  stage-sumo bench                                  # env part, every scenario, 2000 steps each
  stage-sumo bench --part policy                    # policy step: idle and with one core busy
  stage-sumo bench --part eval --episodes 6 --workers 2
  stage-sumo bench --part all --steps 1000
  stage-sumo bench --part safety --steps 600 --repeats 5   # fast vs reference safety measures
"""

PARTS = ("env", "policy", "eval", "safety")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmark env steps/s (full observations) against bare libsumo, the policy "
                       "step and closed-loop eval", description=__doc__, epilog=EXAMPLE,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--part", default="env", help=f"comma-separated parts: {', '.join(PARTS)} or all (default: env)")
    p.add_argument("--scenario", default="all", help="env: " + SCENARIO_HELP)
    p.add_argument("--steps", type=int, default=2000, help="env: steps per scenario (default: 2000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--checkpoint", help="policy/eval: a checkpoint (default: the bundled model)")
    p.add_argument("--calls", type=int, default=500, help="policy: timed steps per setting (default: 500)")
    p.add_argument("--episodes", type=int, default=6, help="eval: episodes per worker setting (default: 6)")
    p.add_argument("--workers", type=int, default=2, help="eval: worker processes to compare with 1 (default: 2)")
    p.add_argument("--repeats", type=int, default=5, help="safety: timed replays of each monitor (default: 5)")
    p.set_defaults(func=run)


# --- env ----------------------------------------------------------------------------------------
def bench_scenario(source, steps: int, seed: int) -> dict:
    """`source`: a ScenarioSource (or spec); a per-episode family changes map at every reset, which is timed too."""
    from stage_sumo.drivers.factory import LANE_KEEPING_DRIVER, DriverSpec, make_driver
    from stage_sumo.observations import ObservationBuilder
    from stage_sumo.scenarios import EpisodeWorlds, resolve_scenario

    source = resolve_scenario(source) if isinstance(source, str) else source
    worlds = EpisodeWorlds()
    world = worlds.get(source, seed)
    builder = ObservationBuilder()
    driver = make_driver(DriverSpec(LANE_KEEPING_DRIVER))
    try:
        episode_seed = seed
        world.reset(episode_seed)
        driver.reset(world, episode_seed)
        builder.build(world)
        driver_s = 0.0
        episodes = [[episode_seed, 0]]  # (seed, steps) of every episode, for the bare loop
        env_vehicles = []
        t0 = time.perf_counter()
        for k in range(1, steps + 1):
            td = time.perf_counter()
            action = driver.act(world)
            driver_s += time.perf_counter() - td  # the driver is not part of the env's cost
            state = world.step(action)
            builder.build(world)
            episodes[-1][1] += 1
            if k % VEHICLE_SAMPLE_STEPS == 0:
                env_vehicles.append(world.sumo.vehicle.getIDCount())
            if state.done and k < steps:  # resets (and map changes) are part of the cost: they happen in every real run
                episode_seed += 1
                world = worlds.get(source, episode_seed)
                world.reset(episode_seed)
                driver.reset(world, episode_seed)
                episodes.append([episode_seed, 0])
        env_s = time.perf_counter() - t0 - driver_s
        bare = bare_libsumo(lambda episode_seed: worlds.get(source, episode_seed), episodes)
    finally:
        worlds.close()
    env_rate = steps / env_s
    return {"scenario": source.label, "env_steps_per_s": env_rate, "bare_steps_per_s": bare["steps_per_s"],
            "ratio": env_rate / bare["steps_per_s"], "episodes": len(episodes),
            "env_vehicles_mean": float(np.mean(env_vehicles or [0])), "bare_vehicles_mean": bare["vehicles_mean"]}


VEHICLE_SAMPLE_STEPS = 10
"""Both loops count SUMO's vehicles every this many steps (the printed means)."""


def bare_libsumo(world_for, episodes: list) -> dict:
    """SUMO alone on the env run's traffic: each of its episodes again, same seed (flows, warm-up,
    ego insertion), same map and same number of steps, with nothing but `simulationStep` in the timed
    loop. The ego stays in SUMO as an ordinary vehicle, so the network holds what the env run held.
    `world_for(seed)`: the World of that episode."""
    counts, total_s, k = [], 0.0, 0
    for episode_seed, n in episodes:
        world = world_for(episode_seed)
        world.reset(episode_seed)
        sumo = world.sumo
        for _ in range(n):
            t0 = time.perf_counter()
            sumo.simulationStep()
            total_s += time.perf_counter() - t0
            k += 1
            if k % VEHICLE_SAMPLE_STEPS == 0:
                counts.append(sumo.vehicle.getIDCount())
    return {"steps_per_s": k / total_s, "vehicles_mean": float(np.mean(counts or [0]))}


def run_env(args) -> None:
    from stage_sumo.scenarios import resolve_scenarios

    sources = resolve_scenarios(args.scenario)
    print(f"env: lane-keeping driver (its own time excluded), all observations, resets included, {args.steps} steps")
    print(f"{'scenario':<16} {'env steps/s':>12} {'bare libsumo':>13} {'ratio':>7} {'episodes':>9} "
          f"{'vehicles env':>13} {'bare':>6}")
    for source in sources:
        r = bench_scenario(source, args.steps, args.seed)
        print(f"{source.label:<16} {r['env_steps_per_s']:>12.0f} {r['bare_steps_per_s']:>13.0f} {r['ratio']:>7.3f} "
              f"{r['episodes']:>9d} {r['env_vehicles_mean']:>13.1f} {r['bare_vehicles_mean']:>6.1f}", flush=True)


# --- policy -------------------------------------------------------------------------------------
@contextlib.contextmanager
def busy_core():
    """Another process spinning on one core for as long as the block runs.

    It also stops when this process dies without leaving the block (killed by a signal or a timeout):
    it spins only while its parent is the process that started it."""
    proc = subprocess.Popen([sys.executable, "-c", f"import os\nwhile os.getppid() == {os.getpid()}: pass"])
    try:
        time.sleep(0.3)
        yield
    finally:
        proc.kill()
        proc.wait()


def _sample_observation(policy) -> dict:
    from stage_sumo.observations import observation_config_for
    from stage_sumo.observations import ObservationBuilder
    from stage_sumo.sim.world import World

    with World("left_turn") as world:
        world.reset(0)
        return ObservationBuilder(observation_config_for(policy.observation_spec)).build(world)


def time_policy(policy, observation: dict, calls: int, batch: int = 1) -> list[float]:
    """Milliseconds per call of act (batch 1) or act_batch."""
    return time_policies({"policy": policy}, observation, calls, batch)["policy"][0]


def time_policies(policies: dict, observation: dict, calls: int, batch: int = 1) -> dict[str, tuple[list, list]]:
    """Wall and CPU (this thread's) milliseconds per call for each policy, interleaved call by call (the
    order alternating) so that all see the same machine load: {name: (wall_ms, cpu_ms)}."""
    batched = {k: np.repeat(v[None], batch, axis=0) for k, v in observation.items()}
    styles = np.linspace(-1, 1, batch)

    def once(policy, i):
        if batch == 1:
            policy.act(observation, float(np.sin(i)))
        else:
            policy.act_batch(batched, styles)
    for i in range(min(20, calls)):  # warm-up: allocator, kernels, the traced graph's first runs
        for policy in policies.values():
            once(policy, i)
    times = {name: ([], []) for name in policies}
    order = list(policies.items())
    for i in range(calls):
        for name, policy in order if i % 2 == 0 else order[::-1]:
            c0, t0 = time.thread_time(), time.perf_counter()
            once(policy, i)
            times[name][0].append((time.perf_counter() - t0) * 1e3)
            times[name][1].append((time.thread_time() - c0) * 1e3)
    return times


def run_policy(args) -> None:
    import torch

    from stage_sumo.checkpoints import load_policy_or_fail

    default_threads = torch.get_num_threads()
    policy = load_policy_or_fail(args.checkpoint)
    # The eager model call (the path before the traced graph, training/inference_graph.py), timed beside it.
    policies = {"fast": policy, "eager": load_policy_or_fail(args.checkpoint, fast=False)}
    observation = _sample_observation(policy)
    print(f"policy: {args.checkpoint or 'bundled model'}, act() at batch 1, {args.calls} timed steps per path, "
          f"fast (traced graph, the default) and eager interleaved, {os.cpu_count()} CPU cores, load average "
          f"{os.getloadavg()[0]:.1f}")
    print(f"{'threads':>8} {'machine':<12} {'path':<6} {'median ms':>10} {'p90 ms':>8} {'p99 ms':>8} {'cpu ms':>7}")
    # torch's default is one thread per core (OMP_NUM_THREADS may have lowered it in this shell).
    for threads in sorted({1, os.cpu_count() or 1}):
        for load in ("idle", "1 core busy"):
            torch.set_num_threads(threads)
            with busy_core() if load != "idle" else contextlib.nullcontext():
                times = time_policies(policies, observation, args.calls)
            for name, (wall, cpu) in times.items():
                print(f"{threads:>8} {load:<12} {name:<6} {statistics.median(wall):>10.2f} "
                      f"{np.percentile(wall, 90):>8.2f} {np.percentile(wall, 99):>8.2f} {statistics.median(cpu):>7.2f}",
                      flush=True)
    torch.set_num_threads(1)
    print("act_batch (fast), 1 thread, idle: per call and per sample")
    for batch in (1, 2, 4, 8, 16):
        t = time_policy(policy, observation, max(5, args.calls // 5), batch)
        med = statistics.median(t)
        print(f"  batch {batch:>3}: {med:7.2f} ms/call {med / batch:7.3f} ms/sample", flush=True)
    torch.set_num_threads(default_threads)


# --- eval ---------------------------------------------------------------------------------------
def eval_jobs(checkpoint, episodes: int, seed: int) -> list:
    """Policy episodes at fixed styles over the scenarios, as `stage-sumo eval`'s sweep plans them."""
    import hashlib

    from stage_sumo.checkpoints import BUNDLED_MODEL, FIRST_EVAL_SEED
    from stage_sumo.evaluation.jobs import EpisodeJob
    from stage_sumo.sim.scenario import list_scenarios

    path = str(checkpoint or BUNDLED_MODEL)
    digest = hashlib.sha256(open(path, "rb").read()).hexdigest()
    names = list_scenarios()
    styles = (-1.0, 0.0, 1.0)
    jobs = []
    for k in range(episodes):
        jobs.append(EpisodeJob(tag="sweep", method="stage", scenario=names[k % len(names)],
                               seed=FIRST_EVAL_SEED + seed + k, checkpoint=path, checkpoint_sha256=digest,
                               style=styles[k % len(styles)]))
    return jobs


def run_eval(args) -> None:
    import tempfile
    from pathlib import Path

    from stage_sumo.evaluation.runner import ResultCache, run_jobs
    from stage_sumo.parallel import Backend

    jobs = eval_jobs(args.checkpoint, args.episodes, args.seed)
    print(f"eval: {len(jobs)} policy episodes (bundled model, styles -1/0/+1, every scenario), worker start-up "
          "included")
    for workers in sorted({1, args.workers}):
        with tempfile.TemporaryDirectory(prefix="stage-sumo-bench-") as tmp:
            t0 = time.perf_counter()
            results = run_jobs(jobs, ResultCache(Path(tmp)), Backend(workers=workers), progress=False)
            wall = time.perf_counter() - t0
        steps = sum(r["summary"]["steps"] for r in results.values())
        print(f"  workers {workers}: {len(results)} episodes, {steps} steps in {wall:.1f} s = "
              f"{60 * len(results) / wall:.1f} episodes/min", flush=True)


# --- safety -------------------------------------------------------------------------------------
def bench_safety(source, steps: int, seed: int, repeats: int) -> dict:
    """µs per `measure` of the fast and the reference monitor on one recorded scripted (normal) run, A/B
    interleaved so both see the same machine load; and the fast one's share of a world step."""
    from stage_sumo.drivers.scripted import ScriptedDriver
    from stage_sumo.scenarios import EpisodeWorlds, resolve_scenario
    from stage_sumo.sim.safety import SafetyMonitor
    from stage_sumo.sim.safety_reference import ReferenceSafetyMonitor, monitor_for, record_frames, replay

    source = resolve_scenario(source) if isinstance(source, str) else source
    worlds = EpisodeWorlds()
    try:
        world = worlds.get(source, seed)
        frames, _, step_s = record_frames(world, ScriptedDriver("normal"), seed, steps)
    finally:
        worlds.close()
    fast, reference = [], []
    for _ in range(repeats):
        fast.append(replay(monitor_for(world, SafetyMonitor), frames)[2])
        reference.append(replay(monitor_for(world, ReferenceSafetyMonitor), frames)[2])
    fast_s, reference_s = statistics.median(fast), statistics.median(reference)
    return {"scenario": source.label, "frames": len(frames), "fast_us": 1e6 * fast_s, "reference_us": 1e6 * reference_s,
            "speedup": reference_s / fast_s, "step_us": 1e6 * step_s, "share": fast_s / step_s,
            "vehicles_mean": float(np.mean([len(f[4]) for f in frames]))}


def run_safety(args) -> None:
    from stage_sumo.scenarios import resolve_scenarios

    print(f"safety: SafetyMonitor.measure per step on a scripted (normal) run of {args.steps} steps, fast vs reference "
          f"hot paths on the same states, interleaved, median of {args.repeats}")
    print(f"{'scenario':<16} {'vehicles':>9} {'fast us':>9} {'reference us':>13} {'speed-up':>9} {'world step us':>14} "
          f"{'share':>6}")
    for source in resolve_scenarios(args.scenario):
        r = bench_safety(source, args.steps, args.seed, args.repeats)
        print(f"{r['scenario']:<16} {r['vehicles_mean']:>9.1f} {r['fast_us']:>9.0f} {r['reference_us']:>13.0f} "
              f"{r['speedup']:>8.2f}x {r['step_us']:>14.0f} {r['share']:>6.0%}", flush=True)


def run(args: argparse.Namespace) -> int:
    parts = PARTS if args.part == "all" else tuple(p.strip() for p in args.part.split(",") if p.strip())
    unknown = [p for p in parts if p not in PARTS]
    if unknown or not parts:
        raise UserError(f"--part must name {', '.join(PARTS)} or all, got {args.part!r}")
    for flag in ("steps", "calls", "episodes", "workers", "repeats"):
        if getattr(args, flag) < 1:
            raise UserError(f"--{flag} must be >= 1, got {getattr(args, flag)}")
    for part in parts:
        {"env": run_env, "policy": run_policy, "eval": run_eval, "safety": run_safety}[part](args)
    return 0
