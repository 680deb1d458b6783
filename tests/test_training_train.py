"""The train loop: metrics, checkpoints (round trip, resume bit-for-bit), determinism, variants."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from training_fixtures import synthetic_data, tiny_config  # noqa: F401  (pytest fixture)

from training.checkpoint import load_checkpoint
from training.data import load_episode_dataset
from training.inference import load_policy
from training.train import train


def _weights(path):
    return load_checkpoint(path)["model_state"]


def _assert_same_weights(a, b):
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name


def test_train_writes_metrics_best_and_last(synthetic_data, tmp_path):
    out = tmp_path / "ckpt"
    result = train(synthetic_data.data_dir, synthetic_data.pairs_path, out, tiny_config(), progress=False)
    assert result.step == 20
    assert (out / "best.pt").is_file() and (out / "last.pt").is_file()
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]  # atomic writes leave no temporaries
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    train_lines = [r for r in records if r["split"] == "train"]
    val_lines = [r for r in records if r["split"] == "val"]
    assert [r["step"] for r in train_lines] == [5, 10, 15, 20] and [r["step"] for r in val_lines] == [10, 20]
    for key in ("loss", "mae", "kl", "pref_loss", "pref_accuracy", "lr", "samples_per_s"):
        assert all(np.isfinite(r[key]) for r in train_lines), key
    for key in ("loss", "mae", "kl", "pref_loss", "pref_accuracy", "trajectory_ade_m"):
        assert all(np.isfinite(r[key]) for r in val_lines), key
    payload = load_checkpoint(out / "last.pt")
    assert payload["format"] == "stage-sumo-checkpoint" and payload["format_version"] == 1
    assert payload["variant"] == "stage" and payload["config"]["hidden_dim"] == 32
    assert payload["observation_spec"]["bev"]["shape"] == [4, 32, 32]
    assert payload["style_calibration"]["kind"] == "continuous"
    assert payload["training_state"]["step"] == 20


def test_cosine_schedule_decays_to_its_final_fraction_and_constant_stays(synthetic_data, tmp_path):
    logged = {}
    for schedule in ("constant", "cosine"):
        config = tiny_config(max_steps=20, warmup_steps=4, log_interval=1, lr_schedule=schedule, final_lr_fraction=0.2)
        train(synthetic_data.data_dir, synthetic_data.pairs_path, tmp_path / schedule, config, progress=False)
        records = [json.loads(line) for line in (tmp_path / schedule / "metrics.jsonl").read_text().splitlines()]
        logged[schedule] = [r["lr"] for r in records if r["split"] == "train"]
    peak = tiny_config().learning_rate
    constant, cosine = logged["constant"], logged["cosine"]
    assert len(constant) == len(cosine) == 20
    assert constant[:3] == cosine[:3] and all(v < peak for v in cosine[:2])  # the same warm-up
    assert constant[3:] == pytest.approx([peak] * 17)
    assert cosine[3] == pytest.approx(peak) and cosine[-1] == pytest.approx(0.2 * peak)
    assert all(a > b for a, b in zip(cosine[3:], cosine[4:]))  # falls every step after the warm-up
    assert cosine[11] == pytest.approx(peak * (0.2 + 0.8 * 0.5 * (1 + np.cos(np.pi * 8 / 16))))  # the half cosine


def test_checkpoint_round_trip_gives_identical_outputs_without_the_dataset(synthetic_data, tmp_path):
    data_copy = tmp_path / "data"
    shutil.copytree(synthetic_data.data_dir, data_copy)
    out = tmp_path / "ckpt"
    train(data_copy, synthetic_data.pairs_path, out, tiny_config(max_steps=10), progress=False)
    dataset = load_episode_dataset(data_copy)
    observation = {name: values[:7] for name, values in dataset.observations.items()}
    styles = np.linspace(-1, 1, 7)
    first = load_policy(out / "best.pt").act_batch(observation, styles)
    shutil.rmtree(data_copy)  # loading needs no dataset
    again = load_policy(out / "best.pt")
    second = again.act_batch(observation, styles)
    for field in ("trajectory", "steer", "throttle", "brake"):
        assert np.array_equal(getattr(first, field), getattr(second, field)), field
    single = again.act({name: values[3] for name, values in observation.items()}, float(styles[3]))
    assert np.allclose(single.trajectory, second.trajectory[3], atol=1e-5)
    assert single.throttle == pytest.approx(float(second.throttle[3]), abs=1e-5)


def test_resume_continues_bit_for_bit(synthetic_data, tmp_path):
    # dropout: RNG state matters; the episode styles refresh at 0, 5 and 10: the resumed run (from step 6) must
    # condition steps 6-9 on the table of step 5 that its checkpoint kept
    config = tiny_config(max_steps=12, eval_interval=4, log_interval=2, dropout=0.1, style_refresh_interval=5)
    train(synthetic_data.data_dir, synthetic_data.pairs_path, tmp_path / "straight", config, progress=False)
    half = tiny_config(max_steps=6, eval_interval=4, log_interval=2, dropout=0.1, style_refresh_interval=5)
    train(synthetic_data.data_dir, synthetic_data.pairs_path, tmp_path / "resumed", half, progress=False)
    train(synthetic_data.data_dir, synthetic_data.pairs_path, tmp_path / "resumed", config, resume=True,
          progress=False)
    _assert_same_weights(_weights(tmp_path / "straight" / "last.pt"), _weights(tmp_path / "resumed" / "last.pt"))
    straight = load_checkpoint(tmp_path / "straight" / "last.pt")["training_state"]
    resumed = load_checkpoint(tmp_path / "resumed" / "last.pt")["training_state"]
    assert straight["step"] == resumed["step"] == 12
    assert torch.equal(straight["torch_rng"], resumed["torch_rng"])
    steps = [json.loads(line)["step"] for line in (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()
             if json.loads(line)["split"] == "train"]
    assert steps == [2, 4, 6, 8, 10, 12]


def test_same_seed_same_result_other_seed_other_result(synthetic_data, tmp_path):
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        train(synthetic_data.data_dir, synthetic_data.pairs_path, tmp_path / name, tiny_config(max_steps=4, seed=seed),
              progress=False)
    _assert_same_weights(_weights(tmp_path / "a" / "last.pt"), _weights(tmp_path / "b" / "last.pt"))
    a, c = _weights(tmp_path / "a" / "last.pt"), _weights(tmp_path / "c" / "last.pt")
    assert any(not torch.equal(a[name], c[name]) for name in a)


@pytest.mark.parametrize("variant", ["bc", "cvae", "cvae-discrete", "bc-pref"])
def test_every_variant_trains_and_loads(variant, synthetic_data, tmp_path):
    out = tmp_path / variant
    train(synthetic_data.data_dir, synthetic_data.pairs_path if variant != "bc" else None, out,
          tiny_config(variant=variant, max_steps=4, eval_interval=4), progress=False)
    policy = load_policy(out / "last.pt")
    assert policy.variant == variant
    calibration = load_checkpoint(out / "last.pt")["style_calibration"]
    expected = {"bc": "none", "cvae": "none", "cvae-discrete": "discrete", "bc-pref": "continuous"}[variant]
    assert calibration["kind"] == expected
    if variant == "cvae-discrete":
        low, high = calibration["score_thresholds"]
        assert low < high
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    val = [r for r in records if r["split"] == "val"][-1]
    assert (val["pref_accuracy"] is None) == (variant in ("bc", "cvae"))
    assert (val["kl"] is None) == (variant in ("bc", "bc-pref"))
