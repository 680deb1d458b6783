"""`python -m training.interpolate`: weights between a warm-started run and its start, an ordinary checkpoint."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from training_fixtures import grown_copy, synthetic_data, tiny_config  # noqa: F401  (pytest fixture)

from training.checkpoint import load_checkpoint, save_checkpoint, seen_episode_ids
from training.data import load_episode_dataset
from training.inference import load_policy
from training.interpolate import main
from training.train import train


@pytest.fixture()
def base_and_tuned(synthetic_data, tmp_path):
    """A run, and a warm start of it whose start names one episode the data never held (the guard must keep it)."""
    first = tmp_path / "base"
    train(synthetic_data.data_dir, synthetic_data.pairs_path, first, tiny_config(max_steps=6), progress=False)
    base = load_checkpoint(first / "last.pt")
    base["training_state"]["train_episodes"] = base["training_state"]["train_episodes"] + ["straight__mixed__s424242"]
    save_checkpoint(tmp_path / "base.pt", base)
    tuned = tmp_path / "tuned"
    train(synthetic_data.data_dir, synthetic_data.pairs_path, tuned,
          tiny_config(max_steps=6, learning_rate=3e-3, correction_weight=2.0), progress=False,
          init_from=tmp_path / "base.pt")
    return tmp_path / "base.pt", tuned / "last.pt"


def _interpolate(capsys, base, tuned, data, alpha, out):
    code = main([str(base), str(tuned), str(data.data_dir), "--pairs", str(data.pairs_path), "--alpha", str(alpha),
                 "--out", str(out)])
    return code, capsys.readouterr()


def test_the_weights_lie_on_the_line_and_the_result_drives(base_and_tuned, synthetic_data, tmp_path, capsys):
    base_path, tuned_path = base_and_tuned
    base, tuned = load_checkpoint(base_path), load_checkpoint(tuned_path)
    moved = [k for k in tuned["model_state"] if tuned["model_state"][k].is_floating_point()
             and not torch.equal(base["model_state"][k], tuned["model_state"][k])]
    assert moved, "the warm start must have moved some weights for the test to mean anything"
    outs = {}
    for alpha in (0.0, 0.5, 1.0):
        outs[alpha] = tmp_path / f"alpha_{alpha}.pt"
        code, captured = _interpolate(capsys, base_path, tuned_path, synthetic_data, alpha, outs[alpha])
        assert code == 0, captured.err
    at = {alpha: load_checkpoint(path) for alpha, path in outs.items()}
    for name in moved:
        torch.testing.assert_close(at[0.0]["model_state"][name], base["model_state"][name], rtol=0, atol=0)
        torch.testing.assert_close(at[1.0]["model_state"][name], tuned["model_state"][name], rtol=0, atol=0)
        torch.testing.assert_close(at[0.5]["model_state"][name],
                                   (base["model_state"][name] + tuned["model_state"][name]) / 2, rtol=1e-6, atol=1e-7)
    # the calibration belongs to the interpolated style encoder: at alpha 1 it is the tuned run's own
    for key in ("raw_low", "raw_high"):
        assert at[1.0]["style_calibration"][key] == pytest.approx(tuned["style_calibration"][key], rel=1e-5, abs=1e-6)
    assert at[0.5]["style_calibration"]["raw_low"] != tuned["style_calibration"]["raw_low"]
    # and so do the validation metrics train reports: at alpha 1, the tuned run's own at its last step
    for key in ("control_mae", "trajectory_mae", "pref_accuracy"):
        assert at[1.0]["metrics"][key] == pytest.approx(tuned["metrics"][key], rel=1e-4), key
    assert at[0.5]["metrics"]["pref_accuracy"] is not None and at[0.5]["metrics"]["control_mae"] != tuned["metrics"]["control_mae"]
    state = at[0.5]["training_state"]
    assert "optimizer" not in state and state["interpolated_from"]["alpha"] == 0.5
    assert seen_episode_ids(state) == seen_episode_ids(base["training_state"]) | seen_episode_ids(tuned["training_state"])
    assert "straight__mixed__s424242" in state["inherited_episodes"]
    policies = [load_policy(path) for path in (base_path, outs[0.5], tuned_path)]
    spec = policies[1].observation_spec
    observation = {name: np.full([2, *entry["shape"]], 0.3, dtype=entry["dtype"]) for name, entry in spec.items()}
    throttle = [p.act_batch(observation, 0.5).throttle for p in policies]
    assert np.all(np.isfinite(throttle[1])) and not np.array_equal(throttle[1], throttle[0])


def test_two_different_networks_are_refused_in_one_line(synthetic_data, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    train(synthetic_data.data_dir, synthetic_data.pairs_path, a, tiny_config(max_steps=2), progress=False)
    train(synthetic_data.data_dir, synthetic_data.pairs_path, b,
          tiny_config(max_steps=2, latent_dim=tiny_config().latent_dim * 2), progress=False)
    out = tmp_path / "mixed.pt"
    code, captured = _interpolate(capsys, a / "last.pt", b / "last.pt", synthetic_data, 0.5, out)
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and "latent_dim" in lines[0] and "Traceback" not in captured.err
    assert not out.exists() and not list(tmp_path.glob(".mixed.pt*"))


@pytest.mark.parametrize("alpha", [-0.1, 1.5])
def test_alpha_outside_the_segment_is_refused(base_and_tuned, synthetic_data, tmp_path, capsys, alpha):
    base_path, tuned_path = base_and_tuned
    code, captured = _interpolate(capsys, base_path, tuned_path, synthetic_data, alpha, tmp_path / "x.pt")
    assert code == 2 and "--alpha" in captured.err and not (tmp_path / "x.pt").exists()


def test_a_warm_start_across_a_widening_interpolates_from_the_widened_base(synthetic_data, tmp_path, capsys):
    """TUNED warm-started from BASE onto an ego vector with 2 more elements (as spec 6 onto the spec-5 bundled
    model): alpha 0 drives as BASE does on its own inputs, alpha 1 is TUNED, alpha 0.5 gives the new inputs half
    of TUNED's weights (BASE had none); a dataset cut short, not grown, is still refused."""
    first = tmp_path / "base"
    train(synthetic_data.data_dir, synthetic_data.pairs_path, first, tiny_config(max_steps=6), progress=False)
    grown = grown_copy(synthetic_data.data_dir, tmp_path / "grown", {"ego": 2})
    tuned = tmp_path / "tuned"
    train(grown, synthetic_data.pairs_path, tuned, tiny_config(max_steps=6, learning_rate=3e-3), progress=False,
          init_from=first / "last.pt")
    data = dataclasses.replace(synthetic_data, data_dir=grown)
    outs = {}
    for alpha in (0.0, 0.5, 1.0):
        outs[alpha] = tmp_path / f"alpha_{alpha}.pt"
        code, captured = _interpolate(capsys, first / "last.pt", tuned / "last.pt", data, alpha, outs[alpha])
        assert code == 0, captured.err
    key = "vector_projections.ego.0.weight"
    tuned_weight = load_checkpoint(tuned / "last.pt")["model_state"][key]
    assert float(tuned_weight[:, -2:].abs().max()) > 1e-4  # the warm start learnt weights for the new inputs
    torch.testing.assert_close(load_checkpoint(outs[0.5])["model_state"][key][:, -2:], tuned_weight[:, -2:] / 2,
                               rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(load_checkpoint(outs[1.0])["model_state"][key], tuned_weight, rtol=0, atol=0)
    base_policy, at_zero = load_policy(first / "last.pt"), load_policy(outs[0.0])
    wide = {name: values[:32] for name, values in load_episode_dataset(grown).observations.items()}
    narrow = dict(wide, ego=wide["ego"][:, :-2])
    for style in (-1.0, 1.0):
        a, b = base_policy.act_batch(narrow, style), at_zero.act_batch(wide, style)
        for field in ("steer", "throttle", "brake"):
            np.testing.assert_allclose(getattr(a, field), getattr(b, field), atol=1e-5)

    shrunk = grown_copy(synthetic_data.data_dir, tmp_path / "shrunk", {"ego": -2})
    other = tmp_path / "other"
    train(shrunk, synthetic_data.pairs_path, other, tiny_config(max_steps=2), progress=False)
    code, captured = _interpolate(capsys, first / "last.pt", other / "last.pt",
                                  dataclasses.replace(synthetic_data, data_dir=shrunk), 0.5,
                                  tmp_path / "no.pt")
    assert code == 2 and "observation specs differ" in captured.err and not (tmp_path / "no.pt").exists()
