"""DDP: `torchrun --nproc_per_node 2` (gloo, CPU) matches one process on the same global batch."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from training_fixtures import REPO_ROOT, synthetic_data  # noqa: F401  (pytest fixture)

from training.checkpoint import load_checkpoint
from training.data import load_episode_dataset
from training.inference import load_policy


def _run(command, cwd):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO_ROOT)}
    for name in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "LOCAL_WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(name, None)
    result = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr[-3000:]
    return result


def test_two_gloo_processes_agree_with_one_process(synthetic_data, tmp_path):
    common = [str(synthetic_data.data_dir), "--pairs", str(synthetic_data.pairs_path), "--config", "tiny",
              "--max-steps", "4", "--no-progress"]
    _run([sys.executable, "-m", "training", *common, "--out", str(tmp_path / "single")], REPO_ROOT)
    _run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
          "-m", "training", *common, "--out", str(tmp_path / "ddp")], REPO_ROOT)
    single = load_checkpoint(tmp_path / "single" / "last.pt")
    ddp = load_checkpoint(tmp_path / "ddp" / "last.pt")
    assert ddp["training_state"]["world_size"] == 2 and single["training_state"]["world_size"] == 1
    for name, weight in single["model_state"].items():
        other = ddp["model_state"][name]
        if name.endswith("in_proj_bias"):
            # The key third of an attention input bias gets no gradient (softmax ignores a shift
            # shared by all keys): only rounding noise, which Adam blows up. Compare query + value.
            third = weight.shape[0] // 3
            weight, other = torch.cat([weight[:third], weight[2 * third:]]), torch.cat([other[:third], other[2 * third:]])
        # The control-head bias's gradient is a sum of L1 signs over standardised (centred) control
        # targets, which nearly cancels; Adam normalises it, so the rounding noise of that
        # cancellation moves it by a few 1e-5 (measured 3.8e-5 on steer). Every other weight, and
        # the controls the policy outputs (below), must agree at the tight tolerance.
        atol = 1e-4 if name == "control_head.bias" else 1e-5
        if name == "modality_encoder.style_head.bias":
            # With the decoder conditioned on the episode's style (style_condition "episode"), V learns
            # from the preference loss alone, which depends on V(a) - V(b): a shift of V (this bias) gets
            # no gradient but rounding noise, which Adam turns into steps of up to the learning rate.
            atol = 4 * 1e-3  # 4 steps at the tiny preset's learning rate

        torch.testing.assert_close(other, weight, rtol=1e-4, atol=atol, msg=name)
    dataset = load_episode_dataset(synthetic_data.data_dir)
    observation = {name: values[:16] for name, values in dataset.observations.items()}
    single_out = load_policy(tmp_path / "single" / "last.pt").act_batch(observation, 0.5)
    ddp_out = load_policy(tmp_path / "ddp" / "last.pt").act_batch(observation, 0.5)
    np.testing.assert_allclose(ddp_out.trajectory, single_out.trajectory, atol=1e-4)
    np.testing.assert_allclose(ddp_out.throttle, single_out.throttle, atol=1e-5)
    np.testing.assert_allclose(ddp_out.steer, single_out.steer, atol=1e-4)
    # ... and the runs did train: the weights moved away from the (seeded) initial ones.
    torch.manual_seed(0)
    from training.configuration import StageConfig
    from training.modeling import StagePolicyModel

    initial = StagePolicyModel(StageConfig.from_dict(single["config"]), single["observation_spec"]).state_dict()
    moved = max((single["model_state"][n] - initial[n]).abs().max().item() for n in initial)
    assert moved > 1e-4
    # The logged losses are the global batch's, whatever the split: the same numbers in both runs
    # (a rank training on the whole global batch would log twice the loss and push twice the gradient,
    # which Adam's scale invariance hides from the weights).
    records = {run: [json.loads(line) for line in (tmp_path / run / "metrics.jsonl").read_text().splitlines()]
               for run in ("single", "ddp")}
    assert [(r["split"], r["step"]) for r in records["ddp"]] == [(r["split"], r["step"]) for r in records["single"]]
    train = {run: [r for r in rs if r["split"] == "train"] for run, rs in records.items()}
    assert train["single"], "no training record was logged"
    for one, two in zip(train["single"], train["ddp"]):
        for name in ("loss", "mae", "trajectory_mae", "control_mae", "kl", "pref_loss", "pref_accuracy"):
            assert two[name] == pytest.approx(one[name], rel=1e-4, abs=1e-6), (name, one["step"])
