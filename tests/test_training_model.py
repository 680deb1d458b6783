"""The network, the losses, the calibration and the inference API of `training`."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from training_fixtures import dataset, pairs, synthetic_data, tiny_config  # noqa: F401  (pytest fixtures)

from training.configuration import VARIANTS, StageConfig, load_config
from training.data import BatchSampler, load_episode_dataset, split_dataset
from training.errors import ConfigError
from training.inference import Policy
from training.losses import kl_to_standard_normal, preference_correct, preference_loss_sum
from training.modeling import StagePolicyModel
from training.processing import Normalizer
from training.train import batch_tensors, forward_and_loss, style_calibration


def _normalizer(dataset, config):
    arrays = dataset.gather(np.arange(dataset.num_samples))
    return Normalizer.fit(arrays["observation"], dataset.observation_spec, arrays["trajectory"],
                          arrays["trajectory_valid"], config.min_std)


def _plan(dataset, pairs, config, step=0):
    split = split_dataset(dataset, config.val_fraction, config.seed, pairs)
    sampler = BatchSampler(dataset, split.train_samples, split.train_pairs, config.batch_size,
                           config.pairs_per_batch(True), config.latent_dim, config.seed)
    return sampler.plan(step)


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_output_has_its_shape_for_every_variant(variant, dataset, pairs):
    config = tiny_config(variant=variant)
    torch.manual_seed(0)
    model = StagePolicyModel(config, dataset.observation_spec)
    normalizer = _normalizer(dataset, config)
    batch = batch_tensors(dataset, np.arange(8), torch.device("cpu"), style_class=np.ones(dataset.num_samples, int))
    observation = normalizer.normalize_observation(batch["observation"])
    action = {"trajectory": normalizer.normalize_trajectory(batch["trajectory"]), "controls": batch["control_window"]}
    noise = torch.randn(8, config.latent_dim)
    output = model(observation, action=action if variant != "bc" else None, latent_noise=noise,
                   style_class=batch["style_class"])
    assert output.trajectory.shape == (8, 10, 2)
    assert output.controls.shape == (8, 3)
    if not config.normalize_controls:  # standardised controls are unbounded until the Policy clips them
        assert output.controls[:, 0].abs().max() <= 1 and output.controls[:, 1:].min() >= 0
    assert (output.style_value is not None) == (variant in ("stage", "bc-pref"))
    if output.style_value is not None:
        assert output.style_value.shape == (8,)
    assert (output.style_logits is not None) == (variant == "cvae-discrete")
    if output.style_logits is not None:
        assert output.style_logits.shape == (8, 3)
    assert (output.latent_mean is not None) == (variant in ("stage", "cvae", "cvae-discrete"))
    if output.latent_mean is not None:
        assert output.latent_mean.shape == output.latent_logvar.shape == (8, config.latent_dim)

    plan = _plan(dataset, pairs, config)
    terms = forward_and_loss(model, normalizer, batch_tensors(dataset, plan.samples, torch.device("cpu"),
                                                              np.ones(dataset.num_samples, int)), plan, config)
    assert terms.total.shape == () and torch.isfinite(terms.total)
    terms.total.backward()

    calibration = style_calibration(model, normalizer, dataset, np.arange(dataset.num_samples), config,
                                    (0.0, 1.0), torch.device("cpu"))
    policy = Policy(model, normalizer, calibration, config, dataset.observation_spec)
    one = {name: values[0] for name, values in dataset.observations.items()}
    step = policy.act(one, style=0.3)
    assert step.trajectory.shape == (10, 2) and step.trajectory.dtype == np.float32
    assert isinstance(step.steer, float) and -1 <= step.steer <= 1 and 0 <= step.throttle <= 1 and 0 <= step.brake <= 1
    many = policy.act_batch({name: values[:5] for name, values in dataset.observations.items()}, np.linspace(-1, 1, 5))
    assert many.trajectory.shape == (5, 10, 2) and many.steer.shape == many.throttle.shape == many.brake.shape == (5,)
    assert policy.variant == variant and policy.observation_spec == dataset.observation_spec
    if variant in ("stage", "bc-pref", "cvae-discrete"):
        styles = policy.encode_style({n: v[:6] for n, v in dataset.observations.items()},
                                     {"trajectory": dataset.trajectory[:6], "controls": dataset.control_window[:6]})
        assert styles.shape == (6,)
        if variant == "cvae-discrete":
            assert set(np.unique(styles)) <= {-1.0, 0.0, 1.0}


def test_kl_is_zero_at_the_prior_and_positive_elsewhere():
    mean, logvar = torch.zeros(4, 8), torch.zeros(4, 8)
    assert torch.equal(kl_to_standard_normal(mean, logvar), torch.zeros(4))
    assert (kl_to_standard_normal(mean + 0.5, logvar) > 0).all()
    assert (kl_to_standard_normal(mean, logvar - 1.0) > 0).all()
    # closed form for one dimension: 0.5 * (mu^2 + sigma^2 - 1 - log sigma^2)
    value = kl_to_standard_normal(torch.tensor([[1.0]]), torch.tensor([[np.log(2.0)]]))
    assert value.item() == pytest.approx(0.5 * (1 + 2 - 1 - np.log(2.0)))


def test_preference_loss_orders_style_values_on_synthetic_pairs(dataset, pairs):
    """Training the style encoder on the pairs alone drives pair accuracy to ~1."""
    config = tiny_config(variant="bc-pref")
    torch.manual_seed(0)
    model = StagePolicyModel(config, dataset.observation_spec)
    normalizer = _normalizer(dataset, config)
    batch_a = batch_tensors(dataset, pairs.a, torch.device("cpu"))
    batch_b = batch_tensors(dataset, pairs.b, torch.device("cpu"))
    label = torch.from_numpy(pairs.label)

    def style(batch):
        observation = normalizer.normalize_observation(batch["observation"])
        action = {"trajectory": normalizer.normalize_trajectory(batch["trajectory"]),
                  "controls": batch["control_window"]}
        return model.encode_modality(observation, action).style_value

    optimizer = torch.optim.Adam(model.modality_encoder.parameters(), lr=3e-3)
    start = preference_correct(style(batch_a), style(batch_b), label).mean().item()
    for _ in range(150):
        loss = preference_loss_sum(style(batch_a), style(batch_b), label) / len(label)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        accuracy = preference_correct(style(batch_a), style(batch_b), label).mean().item()
    assert accuracy >= 0.97, (start, accuracy)


def test_tiny_preset_overfits_a_small_batch(dataset, pairs):
    config = tiny_config(variant="stage")
    torch.manual_seed(0)
    model = StagePolicyModel(config, dataset.observation_spec)
    normalizer = _normalizer(dataset, config)
    plan = _plan(dataset, pairs, config)
    plan.latent_noise[:] = 0.0  # one fixed batch, no sampling noise: pure fitting capacity
    batch = batch_tensors(dataset, plan.samples, torch.device("cpu"))
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    first = None
    for _ in range(400):
        terms = forward_and_loss(model, normalizer, batch, plan, config)
        first = first if first is not None else terms.mae.item()
        optimizer.zero_grad()
        terms.total.backward()
        optimizer.step()
    assert terms.mae.item() <= first / 10, (first, terms.mae.item())


@pytest.mark.parametrize("unit", ["sample", "episode"])
def test_style_calibration_maps_the_percentiles_to_plus_minus_one(dataset, unit):
    config = dataclasses.replace(tiny_config(variant="stage"), calibration_unit=unit)
    torch.manual_seed(0)
    model = StagePolicyModel(config, dataset.observation_spec)
    normalizer = _normalizer(dataset, config)
    samples = np.arange(dataset.num_samples)
    calibration = style_calibration(model, normalizer, dataset, samples, config, None, torch.device("cpu"))
    assert calibration["kind"] == "continuous" and calibration["raw_low"] < calibration["raw_high"]
    policy = Policy(model, normalizer, calibration, config, dataset.observation_spec)
    styles = policy.encode_style(dataset.observations, {"trajectory": dataset.trajectory,
                                                        "controls": dataset.control_window})
    assert calibration["unit"] == unit
    if unit == "episode":  # the percentiles are over drivers (per-episode means), not single samples
        episode = dataset.sample_episode()
        styles = np.bincount(episode, weights=styles) / np.bincount(episode)
    low, high = np.percentile(styles, config.calibration_percentiles)
    assert low == pytest.approx(-1.0, abs=1e-4) and high == pytest.approx(1.0, abs=1e-4)
    assert policy.raw_style_value(np.array([-1.0, 1.0])) == pytest.approx(
        [calibration["raw_low"], calibration["raw_high"]])
    assert policy.calibrated_style(policy.raw_style_value(np.array([0.25]))) == pytest.approx([0.25])
    assert list(Policy.style_class(np.array([-1.0, -0.34, -1 / 3, 0.0, 1 / 3, 0.34, 1.0]))) == [0, 0, 1, 1, 1, 2, 2]


def test_inference_feeds_z_zero_and_never_runs_the_modality_encoder(dataset):
    config = tiny_config(variant="stage")
    torch.manual_seed(0)
    model = StagePolicyModel(config, dataset.observation_spec)
    normalizer = _normalizer(dataset, config)
    calibration = {"kind": "continuous", "raw_low": -2.0, "raw_high": 2.0, "percentiles": [5.0, 95.0]}
    policy = Policy(model, normalizer, calibration, config, dataset.observation_spec)

    def refuse(*args, **kwargs):
        raise AssertionError("the modality encoder ran at inference")

    model.modality_encoder.forward = refuse
    seen = []
    handle = model.modality_projection.register_forward_hook(lambda module, inputs, output: seen.append(inputs[0]))
    policy.act({name: values[0] for name, values in dataset.observations.items()}, style=0.5)
    handle.remove()
    token_input = seen[0]
    assert token_input.shape == (1, 1 + config.latent_dim)
    assert token_input[0, 0].item() == pytest.approx(1.0)  # raw V = -2 + (0.5 + 1) / 2 * 4
    assert torch.equal(token_input[0, 1:], torch.zeros(config.latent_dim))


def test_style_changes_the_output_of_a_style_variant(dataset):
    config = tiny_config(variant="bc-pref")
    torch.manual_seed(0)
    model = StagePolicyModel(config, dataset.observation_spec)
    calibration = {"kind": "continuous", "raw_low": -5.0, "raw_high": 5.0, "percentiles": [5.0, 95.0]}
    policy = Policy(model, _normalizer(dataset, config), calibration, config, dataset.observation_spec)
    one = {name: values[0] for name, values in dataset.observations.items()}
    assert not np.allclose(policy.act(one, -1.0).trajectory, policy.act(one, 1.0).trajectory)


def test_config_validates_fields_and_rejects_unknown_ones(tmp_path):
    assert load_config("paper").hidden_dim == 512 and load_config("paper").image_encoder == "resnet18"
    assert load_config(None) == StageConfig()
    with pytest.raises(ConfigError, match="num_heads"):
        StageConfig(hidden_dim=30, num_heads=4)
    with pytest.raises(ConfigError, match="variant"):
        StageConfig(variant="dagger")
    with pytest.raises(ConfigError, match="lr_schedule"):
        StageConfig(lr_schedule="linear")
    with pytest.raises(ConfigError, match="final_lr_fraction"):
        StageConfig(lr_schedule="cosine", final_lr_fraction=1.5)
    path = tmp_path / "bad.yaml"
    path.write_text("preset: tiny\nhidden_dim: 64\nlearning_rat: 0.1\n")
    with pytest.raises(ConfigError, match="learning_rat"):
        load_config(path)
    path.write_text("preset: tiny\nhidden_dim: 64\n")
    assert load_config(path).hidden_dim == 64 and load_config(path).batch_size == 16


def test_paper_preset_builds_a_resnet18_sized_model():
    from training.synthetic import observation_spec

    model = StagePolicyModel(load_config("paper"), observation_spec())
    image_parameters = sum(p.numel() for p in model.image_encoder.parameters())
    assert 10.5e6 < image_parameters < 11.5e6  # ResNet-18's convolutional body (~11.2 M)
    assert model.config.feedforward_dim == 3200 and len(model.encoder.layers) == 4 and len(model.decoder.layers) == 1


# --- what a variant has: config properties, and the network and checkpoints built from them ----------------
@pytest.mark.parametrize("variant", VARIANTS)
def test_variant_capabilities_decide_the_network_parts(variant, synthetic_data):
    config = StageConfig.preset("tiny", variant=variant)
    model = StagePolicyModel(config, load_episode_dataset(synthetic_data.data_dir).observation_spec)
    encoder = model.modality_encoder
    assert (encoder is not None) == config.uses_modality == (variant not in ("bc", "gail"))
    assert (encoder is not None and encoder.style_head is not None) == config.uses_style_value
    assert (encoder is not None and encoder.class_head is not None) == config.uses_discrete_style
    assert (encoder is not None and encoder.latent_head is not None) == config.uses_latent
    assert config.needs_pairs == (config.uses_style_value or config.uses_discrete_style)
    assert not {"uses_style_value", "uses_latent", "needs_pairs", "standardises_controls"} & set(config.to_dict())


def test_the_bundled_model_loads_into_the_network_its_config_describes():
    """The shipped checkpoint (written by the trainer before the capabilities were config properties) loads
    strictly, has exactly the parts its variant's properties name, and drives and encodes deterministically."""
    from stage_sumo.checkpoints import BUNDLED_MODEL
    from training.checkpoint import checkpoint_config_values, load_checkpoint
    from training.inference import load_policy

    payload = load_checkpoint(BUNDLED_MODEL)
    config = StageConfig.from_dict(checkpoint_config_values(payload))
    assert config.variant == "stage" and config.uses_style_value and config.uses_latent and config.uses_modality
    assert not config.uses_discrete_style and config.standardises_controls  # trained with normalised controls
    assert "controls" in payload["normalization"]
    names = set(payload["model_state"])
    assert {"modality_encoder.style_head.weight", "modality_encoder.latent_head.weight"} <= names
    assert not any(n.startswith("modality_encoder.class_head") for n in names)
    assert set(StagePolicyModel(config, payload["observation_spec"]).state_dict()) == names
    policy = load_policy(BUNDLED_MODEL)
    spec = policy.observation_spec
    rng = np.random.default_rng(0)
    observation = {name: rng.uniform(0, 1, [4, *e["shape"]]).astype(e["dtype"]) for name, e in spec.items()}
    first, again = policy.act_batch(observation, 0.5), policy.act_batch(observation, 0.5)
    np.testing.assert_array_equal(first.trajectory, again.trajectory)
    assert np.all(np.isfinite(first.trajectory)) and first.trajectory.shape == (4, policy.chunk_size, 2)
    action = {"trajectory": first.trajectory.astype(np.float64),
              "controls": np.stack([first.steer, first.throttle, first.brake], axis=-1)}
    assert np.all(np.isfinite(policy.encode_style(observation, action)))


def _random_observation(spec, batch, generator):
    return {name: (torch.randint(0, 2, (batch, *entry["shape"]), generator=generator).float()
                   if entry["dtype"] == "uint8" else torch.randn(batch, *entry["shape"], generator=generator))
            for name, entry in spec.items()}


@pytest.mark.parametrize("signals", [False, True])
def test_hide_ego_motion_removes_exactly_the_ego_motion_from_what_the_policy_sees(signals):
    """The copycat fix: the ego's accel, yaw rate and past cannot move the policy's output; its speed,
    its current history entry, the other vehicles' past and the modality encoder's inputs still can."""
    from stage_sumo.observations.spec import ObservationConfig, observation_spec

    spec = observation_spec(ObservationConfig(traffic_signals=signals))
    names = [name.strip() for name in spec["ego"]["description"].split(":", 1)[1].split(",")]
    accel, yaw, speed = (names.index(name) for name in ("accel_mps2", "yaw_rate_radps", "speed_mps"))
    generator = torch.Generator().manual_seed(0)
    base = _random_observation(spec, 4, generator)

    def changed(observation, edit):
        edited = {k: v.clone() for k, v in observation.items()}
        edit(edited)
        return edited

    edits = {
        "accel": lambda o: o["ego"].__setitem__((slice(None), accel), 5.0),
        "yaw rate": lambda o: o["ego"].__setitem__((slice(None), yaw), -5.0),
        "ego past": lambda o: o["history"].__setitem__((slice(None), 0, slice(0, -1)), 4.0),
        "speed": lambda o: o["ego"].__setitem__((slice(None), speed), 5.0),
        "ego now": lambda o: o["history"].__setitem__((slice(None), 0, -1), 4.0),
        "vehicle past": lambda o: o["history"].__setitem__((slice(None), 1, slice(0, -1)), 4.0),
    }
    hidden = {"accel", "yaw rate", "ego past"}
    for hide in (False, True):
        config = tiny_config(variant="bc", hide_ego_motion=hide)
        torch.manual_seed(0)
        model = StagePolicyModel(config, spec).eval()
        with torch.no_grad():
            reference = model(base)
            for what, edit in edits.items():
                output = model(changed(base, edit))
                same = torch.equal(output.controls, reference.controls) and \
                    torch.equal(output.trajectory, reference.trajectory)
                assert same == (hide and what in hidden), (hide, what)
    # the style encoder (training mode only) still reads the ego's accel
    config = tiny_config(variant="stage", hide_ego_motion=True)
    model = StagePolicyModel(config, spec).eval()
    action = {"trajectory": torch.randn(4, config.chunk_size, 2, generator=generator),
              "controls": torch.randn(4, config.chunk_size, 3, generator=generator)}
    with torch.no_grad():
        style = model(base, action=action).style_value
        assert not torch.equal(model(changed(base, edits["accel"]), action=action).style_value, style)


def test_hide_ego_motion_refuses_a_spec_that_does_not_name_the_ego_motion(dataset):
    with pytest.raises(ValueError, match="accel_mps2"):
        StagePolicyModel(tiny_config(hide_ego_motion=True), dataset.observation_spec)


def test_hide_ego_motion_is_validated_and_round_trips_through_the_config():
    config = StageConfig.from_dict({**load_config("cpu").to_dict(), "hide_ego_motion": True}, source="test")
    assert StageConfig.from_dict(config.to_dict(), source="round trip").hide_ego_motion is True
    with pytest.raises(ConfigError, match="hide_ego_motion"):
        StageConfig.from_dict({**config.to_dict(), "hide_ego_motion": "yes"}, source="test")
