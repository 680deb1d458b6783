"""Benchmark of `stage-sumo collect`: scripted throughput (serial vs workers) and driver competence.

    python -m stage_sumo.collect.bench                      # both parts (a few minutes on 2 cores)
    python -m stage_sumo.collect.bench --skip-competence --episodes 10
    python -m stage_sumo.collect.bench --skip-throughput --seeds 20
    python -m stage_sumo.collect.bench --skip-throughput --seeds 20 --first-seed 100000   # unseen seeds
    python -m stage_sumo.collect.bench --backends --episodes 4 --rounds 3   # local pool vs Ray (needs [ray])

Throughput collects `mixed` episodes of every scenario with all observations
and Parquet writing, exactly as the CLI does, once serially and once with
`--workers K`; steps/s is recorded steps over wall time (worker start-up
included), and per worker that over K. Competence drives each preset on the first `--seeds` collect seeds
of every scenario (`--seed 0`; or the plain seeds `--first-seed`, `--first-seed` + 1, ...)
without recording, and checks the bar of issue 3 (completion >= 90 % and
collisions <= 5 % per scenario and preset) and the safety bar of issue 10: no
episode with a conflict for the conservative and normal presets, at most 2 % for
the aggressive one. Conflicts are recorded, not ended on, so one conflict does
not hide what the rest of the episode would have done.
`--backends` compares episodes/s of `--workers K` with `--ray` on a Ray cluster of K CPUs on this
machine, in alternating (paired) rounds, and measures Ray's overhead per task (see `backends`).
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

COMPLETION_BAR = 0.90
COLLISION_BAR = 0.05
CONFLICT_BAR = {"conservative": 0.0, "normal": 0.0, "aggressive": 0.02}
"""Highest share of episodes with a conflict per preset (issue 10); `mixed` is reported, not held to one."""
PRESETS = ("conservative", "normal", "aggressive", "mixed")


def throughput(episodes: int, workers: int, seed: int = 1000) -> list[dict]:
    """Steps/s of a serial and a parallel collection of the same episodes."""
    from stage_sumo.collect.runner import CollectConfig, collect
    from stage_sumo.sim.scenario import list_scenarios

    rows = []
    with tempfile.TemporaryDirectory(prefix="stage-sumo-bench-") as tmp:
        for k in (1, workers):
            config = CollectConfig(driver="mixed", scenarios=tuple(list_scenarios()), episodes=episodes, seed=seed,
                                   out=Path(tmp) / f"workers{k}", workers=k, progress=False)
            t0 = time.perf_counter()
            result = collect(config)
            wall = time.perf_counter() - t0
            steps = sum(e["steps"] for e in result.collected)
            rows.append({"workers": k, "episodes": len(result.collected), "steps": steps, "wall_s": wall,
                         "steps_per_s": steps / wall})
    return rows


def backends(episodes: int, workers: int, rounds: int, seed: int = 2000) -> dict:
    """Episodes/s of the same collection on the local pool and on Ray, alternating, same cores.

    The Ray cluster (one node, `workers` CPUs, no dashboard) is started once before timing, as a user's
    running cluster would be; each Ray run is a new connection, as each `collect --ray` command is, so
    both backends pay their worker start-up (spawn + imports) in every run. Ray's overhead per task is
    then measured apart: the round trip of an empty task, one at a time, on warm workers.
    """
    import ray
    from ray.cluster_utils import Cluster

    from stage_sumo.collect.runner import CollectConfig, collect
    from stage_sumo.sim.scenario import list_scenarios

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": workers, "include_dashboard": False,
                                                            "object_store_memory": 200 * 2**20})
    runs: list[dict] = []
    try:
        with tempfile.TemporaryDirectory(prefix="stage-sumo-bench-") as tmp:
            for r in range(rounds):
                for name in ("local", "ray"):
                    config = CollectConfig(driver="mixed", scenarios=tuple(list_scenarios()), episodes=episodes,
                                           seed=seed, out=Path(tmp) / f"{name}{r}", progress=False,
                                           workers=workers if name == "local" else 1,
                                           ray_address=cluster.address if name == "ray" else None)
                    t0 = time.perf_counter()
                    result = collect(config)
                    wall = time.perf_counter() - t0
                    if name == "ray":
                        ray.shutdown()
                    runs.append({"backend": name, "round": r, "episodes": len(result.collected), "wall_s": wall,
                                 "episodes_per_s": len(result.collected) / wall})
            same = all(_files(Path(tmp) / f"local{r}") == _files(Path(tmp) / f"ray{r}") for r in range(rounds))
        ray.init(address=cluster.address, logging_level="WARNING", log_to_driver=False)
        noop = ray.remote(num_cpus=1)(_noop)
        ray.get([noop.remote() for _ in range(workers * 4)])  # warm the workers
        latencies = []
        for _ in range(100):
            t0 = time.perf_counter()
            ray.get(noop.remote())
            latencies.append(time.perf_counter() - t0)
        ray.shutdown()
    finally:
        if ray.is_initialized():
            ray.shutdown()
        cluster.shutdown()
    return {"runs": runs, "identical": same, "task_round_trip_s": float(np.median(latencies))}


def _noop() -> None:
    return None


def _files(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "episodes").glob("*.parquet"))}


def format_backends(report: dict, episodes: int, workers: int) -> str:
    runs = report["runs"]
    lines = [f"backends: driver mixed, all scenarios, {episodes} episodes each, {workers} local workers vs Ray "
             f"with {workers} CPUs ({multiprocessing.cpu_count()} CPU cores; worker start-up included)"]
    for r in runs:
        lines.append(f"  round {r['round']} {r['backend']:<5}: {r['episodes']} episodes in {r['wall_s']:.1f} s "
                     f"= {r['episodes_per_s']:.3f} episodes/s")
    ratios = [ray_run["episodes_per_s"] / local["episodes_per_s"]
              for local, ray_run in zip(runs[0::2], runs[1::2])]
    local_rate = float(np.median([r["episodes_per_s"] for r in runs if r["backend"] == "local"]))
    ray_rate = float(np.median([r["episodes_per_s"] for r in runs if r["backend"] == "ray"]))
    per_episode_s = float(np.median([(b["wall_s"] - a["wall_s"]) / a["episodes"]
                                     for a, b in zip(runs[0::2], runs[1::2])]))
    lines.append(f"  median: local {local_rate:.3f} episodes/s, Ray {ray_rate:.3f} episodes/s; Ray / local per round: "
                 + ", ".join(f"{x:.2f}" for x in ratios) + f" (median {np.median(ratios):.2f}; target >= 0.85)")
    lines.append(f"  Ray overhead: {1000 * report['task_round_trip_s']:.1f} ms per empty task (round trip, warm "
                 f"workers); {per_episode_s:+.2f} s per episode against the local pool (median of paired rounds)")
    lines.append(f"  episode files identical between the backends: {'yes' if report['identical'] else 'NO'}")
    return "\n".join(lines)


def _competence_task(task: tuple[str, str, int, int | None]) -> dict:
    scenario, preset, seeds, first_seed = task
    from stage_sumo.collect.competence import collect_seeds, drive_episodes
    from stage_sumo.drivers.factory import DriverSpec, make_driver
    from stage_sumo.sim.world import World, WorldConfig

    seed_list = collect_seeds(0, scenario, seeds) if first_seed is None else list(range(first_seed, first_seed + seeds))
    with World(scenario, config=WorldConfig(conflict_ends_episode=False)) as world:
        episodes = drive_episodes(world, make_driver(DriverSpec(preset)), seed_list)
    outcomes = [e.outcome for e in episodes]
    conflicted = [e for e in episodes if e.metrics["conflicts"]]

    def mean(key, cap=None):
        vals = [e.metrics[key] for e in episodes if e.metrics[key] is not None]
        vals = [min(v, cap) for v in vals] if cap else vals
        return float(np.mean(vals)) if vals else float("nan")

    return {
        "scenario": scenario, "preset": preset, "episodes": len(episodes),
        "completion": outcomes.count("completed") / len(outcomes),
        "collision": outcomes.count("collision") / len(outcomes),
        "other": sorted({o for o in outcomes if o not in ("completed", "collision")}),
        "mean_speed_mps": mean("mean_speed_mps"), "mean_throttle": mean("mean_throttle"),
        "conflict": len(conflicted) / len(episodes),
        "conflict_seeds": [e.seed for e in conflicted],
        "accepted_gap": mean("accepted_gap_s", cap=10.0), "wait": mean("wait_s"),
        "overtakes": mean("overtakes"), "lane_changes": mean("lane_changes"),
        "wide_turns": float(np.mean([e.metrics["exit_lane"] == "C2E_1" for e in episodes])),
        "steps": sum(e.steps for e in episodes),
    }


def competence(seeds: int, workers: int, first_seed: int | None = None, presets=PRESETS) -> list[dict]:
    from stage_sumo.sim.scenario import list_scenarios

    tasks = [(s, p, seeds, first_seed) for s in list_scenarios() for p in presets]
    if workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            return pool.map(_competence_task, tasks, chunksize=1)
    return [_competence_task(t) for t in tasks]


def format_competence(rows: list[dict]) -> str:
    head = ("scenario", "preset", "n", "completed", "collision", "conflict", "speed m/s", "throttle", "gap s*",
            "wait s", "overtakes", "lane chg", "wide turn", "ok")
    lines = [head]
    for r in rows:
        ok = _meets_bars(r)
        lines.append((r["scenario"], r["preset"], str(r["episodes"]), f"{100 * r['completion']:.0f}%",
                      f"{100 * r['collision']:.0f}%", f"{100 * r['conflict']:.0f}%",
                      f"{r['mean_speed_mps']:.2f}", f"{r['mean_throttle']:.3f}",
                      "-" if np.isnan(r["accepted_gap"]) else f"{r['accepted_gap']:.2f}", f"{r['wait']:.1f}",
                      f"{r['overtakes']:.2f}", f"{r['lane_changes']:.2f}", f"{r['wide_turns']:.2f}",
                      "yes" if ok else "NO"))
    widths = [max(len(row[i]) for row in lines) for i in range(len(head))]
    text = ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in lines]
    text.insert(1, "  ".join("-" * w for w in widths))
    text.append("* accepted gap: time to arrival of the nearest priority vehicle at the conflict areas when the ego "
                "entered the first one, capped at 10 s (nobody coming); conflict: share of episodes with one")
    return "\n".join(text)


def _meets_bars(r: dict) -> bool:
    bar = CONFLICT_BAR.get(r["preset"])
    return (r["completion"] >= COMPLETION_BAR and r["collision"] <= COLLISION_BAR
            and (bar is None or r["conflict"] <= bar + 1e-9))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m stage_sumo.collect.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=8, help="throughput: episodes per scenario (default 8)")
    parser.add_argument("--workers", type=int, default=2, help="parallel processes to compare with (default 2)")
    parser.add_argument("--seeds", type=int, default=20, help="competence: seeds per scenario and preset (default 20)")
    parser.add_argument("--first-seed", type=int, help="competence: plain seeds from this one (e.g. 100000, unseen) "
                        "instead of the collect seeds of --seed 0")
    parser.add_argument("--presets", default=",".join(PRESETS), help="competence: comma-separated presets")
    parser.add_argument("--skip-throughput", action="store_true")
    parser.add_argument("--skip-competence", action="store_true")
    parser.add_argument("--backends", action="store_true", help="only compare the local pool with Ray (needs the "
                        "[ray] extra): episodes/s and Ray's overhead per task")
    parser.add_argument("--rounds", type=int, default=3, help="--backends: paired rounds (default 3)")
    args = parser.parse_args(argv)
    if args.backends:
        report = backends(args.episodes, args.workers, args.rounds)
        print(format_backends(report, args.episodes, args.workers))
        return 0 if report["identical"] else 1
    ok = True
    if not args.skip_throughput:
        rows = throughput(args.episodes, args.workers)
        print(f"throughput: driver mixed, all scenarios, {args.episodes} episodes each, all observations + Parquet")
        for r in rows:
            print(f"  workers {r['workers']}: {r['episodes']} episodes, {r['steps']} steps in {r['wall_s']:.1f} s "
                  f"= {r['steps_per_s']:.0f} steps/s, {r['steps_per_s'] / r['workers']:.0f} steps/s per worker")
        if len(rows) == 2:
            print(f"  speed-up x{rows[1]['steps_per_s'] / rows[0]['steps_per_s']:.2f} with {args.workers} workers "
                  f"({multiprocessing.cpu_count()} CPU cores; includes worker start-up)")
    if not args.skip_competence:
        t0 = time.perf_counter()
        presets = tuple(p for p in args.presets.split(",") if p)
        rows = competence(args.seeds, args.workers, args.first_seed, presets)
        wall = time.perf_counter() - t0
        which = "collect seeds (--seed 0)" if args.first_seed is None else f"seeds from {args.first_seed}"
        print(f"\ncompetence: {args.seeds} {which} per scenario and preset, "
              f"{sum(r['steps'] for r in rows)} steps in {wall:.0f} s")
        print(format_competence(rows))
        for r in rows:
            if r["conflict_seeds"]:
                print(f"  conflicts: {r['preset']}@{r['scenario']} seeds {r['conflict_seeds']}")
        failed = [r for r in rows if not _meets_bars(r)]
        ok = not failed
        print("bars (completion >= 90 %, collisions <= 5 %, conflicts: conservative/normal 0 %, aggressive <= 2 %): " +
              ("met by every preset on every scenario" if ok else
               "MISSED by " + ", ".join(f"{r['preset']}@{r['scenario']}" for r in failed)))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
