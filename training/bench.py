"""Benchmark: training samples/s of the cpu and paper presets, and inference latency per step.

    python -m training.bench                   # cpu + paper training, cpu inference at batch 1
    python -m training.bench --presets cpu --train-steps 30 --threads 2

Synthetic data (training.synthetic) in a temporary directory, at the collector's 64x64 BEV;
the same forward/backward/optimiser step as the train loop, without evaluation or checkpoints.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import numpy as np
import torch

from training.configuration import StageConfig
from training.data import BatchSampler, load_episode_dataset, load_pairs, split_dataset
from training.inference import Policy
from training.modeling import StagePolicyModel
from training.processing import Normalizer
from training.synthetic import write_synthetic_data
from training.train import (batch_tensors, episode_style_values, forward_and_loss, learning_rate_factor,
                            style_calibration)

DEFAULT_STEPS = {"tiny": 30, "cpu": 20, "paper": 2}


def _setup(dataset, pairs, config):
    split = split_dataset(dataset, config.val_fraction, config.seed, pairs)
    arrays = dataset.gather(split.train_samples, images=False)
    normalizer = Normalizer.fit(arrays["observation"], dataset.observation_spec, arrays["trajectory"],
                                arrays["trajectory_valid"], config.min_std)
    torch.manual_seed(config.seed)
    model = StagePolicyModel(config, dataset.observation_spec)
    sampler = BatchSampler(dataset, split.train_samples, split.train_pairs, config.batch_size,
                           config.pairs_per_batch(True), config.latent_dim, config.seed)
    return split, normalizer, model, sampler


def bench_training(dataset, pairs, preset: str, steps: int) -> dict:
    config = StageConfig.preset(preset)
    split, normalizer, model, sampler = _setup(dataset, pairs, config)
    sample_episode = torch.from_numpy(dataset.sample_episode())
    refresh_start = time.perf_counter()  # the episode-style table, as train() refreshes it (style_condition)
    table = torch.from_numpy(episode_style_values(model, normalizer, dataset, split.train_samples,
                                                  config.style_episode_samples, torch.device("cpu"))).float()
    refresh_s = time.perf_counter() - refresh_start
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, learning_rate_factor(config))
    model.train()
    times = []
    for step in range(steps + 1):  # step 0 warms up (allocator, kernels) and is not counted
        start = time.perf_counter()
        plan = sampler.plan(step)
        batch = batch_tensors(dataset, plan.samples, torch.device("cpu"))
        condition = table[sample_episode[torch.from_numpy(plan.samples)]] if config.conditions_on_episode_style else None
        terms = forward_and_loss(model, normalizer, batch, plan, config, condition)
        optimizer.zero_grad(set_to_none=True)
        terms.total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip_norm)
        optimizer.step()
        scheduler.step()
        times.append(time.perf_counter() - start)
    step_s = statistics.median(times[1:])
    return {"preset": preset, "parameters": sum(p.numel() for p in model.parameters()),
            "batch_size": config.batch_size, "step_s": step_s, "samples_per_s": config.batch_size / step_s,
            "style_refresh_s": refresh_s,
            "style_refresh_interval": config.style_refresh_interval}


def bench_inference(dataset, pairs, preset: str, calls: int) -> dict:
    config = StageConfig.preset(preset)
    split, normalizer, model, _ = _setup(dataset, pairs, config)
    calibration = style_calibration(model, normalizer, dataset, split.train_samples, config, None,
                                    torch.device("cpu"))
    policy = Policy(model, normalizer, calibration, config, dataset.observation_spec)
    observation = {name: values[0] for name, values in dataset.observations.items()}
    for _ in range(20):
        policy.act(observation, 0.0)
    latencies = []
    for index in range(calls):
        start = time.perf_counter()
        policy.act(observation, float(np.sin(index)))
        latencies.append((time.perf_counter() - start) * 1e3)
    return {"preset": preset, "median_ms": statistics.median(latencies),
            "p95_ms": float(np.percentile(latencies, 95)), "calls": calls}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["cpu", "paper"], help="presets to time training for")
    parser.add_argument("--train-steps", type=int, help="timed optimiser steps per preset (default: cpu 20, paper 2)")
    parser.add_argument("--inference-calls", type=int, default=300, help="timed act() calls at batch 1 (cpu preset)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads for training (0: torch's default)")
    args = parser.parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as root:
        data = write_synthetic_data(root, episodes=12, steps=80, bev_shape=(4, 64, 64), pairs=2000, seed=0)
        dataset = load_episode_dataset(data.data_dir)
        pairs = load_pairs(data.pairs_path, dataset)
        print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, synthetic data: "
              f"{dataset.num_samples} samples, BEV {dataset.observation_spec['bev']['shape']}")
        for preset in args.presets:
            steps = args.train_steps or DEFAULT_STEPS.get(preset, 5)
            result = bench_training(dataset, pairs, preset, steps)
            print(f"train {preset:>5}: {result['samples_per_s']:8.1f} samples/s  (batch {result['batch_size']}, "
                  f"{result['step_s'] * 1e3:.0f} ms/step median of {steps}, {result['parameters'] / 1e6:.2f} M params); "
                  f"episode styles {result['style_refresh_s'] * 1e3:.0f} ms for {len(dataset.episode_ids)} episodes "
                  f"every {result['style_refresh_interval']} steps")
        threads = torch.get_num_threads()
        for count in sorted({1, threads}):
            torch.set_num_threads(count)
            result = bench_inference(dataset, pairs, "cpu", args.inference_calls)
            print(f"infer   cpu: {result['median_ms']:.2f} ms/step median, {result['p95_ms']:.2f} ms p95 "
                  f"(batch 1, {count} thread{'s' if count > 1 else ''}, {result['calls']} calls)")
        torch.set_num_threads(threads)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
