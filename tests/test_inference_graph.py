"""The traced inference path (training/inference_graph.py) gives the eager model's actions.

The reference is the same checkpoint loaded with `fast=False` (the eager model call, as before the
graph existed). Observations are recorded from a real SUMO run of the bundled model; the comparison
is bit-equal at batch 1, the step the drive window and eval take, and within 1e-6 for batches.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from training_fixtures import synthetic_data, tiny_config  # noqa: F401  (pytest fixture)

from stage_sumo.checkpoints import BUNDLED_MODEL
from stage_sumo.drivers.policy import PolicyDriver
from stage_sumo.observations import ObservationBuilder, observation_config_for
from stage_sumo.sim.world import World
from training.configuration import VARIANTS
from training.data import load_episode_dataset
from training.inference import Policy, load_policy
from training.modeling import StagePolicyModel
from training.processing import Normalizer

STYLES = (-1.0, -0.4, 0.0, 0.3, 1.0)


@pytest.fixture(scope="module")
def bundled():
    return load_policy(BUNDLED_MODEL, fast=False), load_policy(BUNDLED_MODEL)


@pytest.fixture(scope="module")
def recorded(bundled):
    """Observations of a closed-loop run of the bundled model (eager), the style changing on the way."""
    eager, _ = bundled
    builder = ObservationBuilder(observation_config_for(eager.observation_spec))
    observations = []
    with World("left_turn") as world:
        world.reset(seed=11)
        driver = PolicyDriver(eager, style=0.0)
        driver.reset(world, 11)
        for step in range(24):
            observations.append(builder.build(world))
            driver.style = STYLES[step % len(STYLES)]
            state = world.step(driver.act(world))
            if state.done:
                break
    assert len(observations) >= 10
    return observations


def _same(a, b):
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert (a.steer, a.throttle, a.brake) == (b.steer, b.throttle, b.brake)


def test_the_fast_path_acts_bit_equal_to_the_eager_model_on_recorded_observations(bundled, recorded):
    eager, fast = bundled
    # Every observation at every style: the graph's first calls (tracing, the executor's warm-up
    # runs) and the steady state all match.
    for observation in recorded:
        for style in STYLES:
            _same(fast.act(observation, style), eager.act(observation, style))
    assert fast._graph is not None and fast._graph._graph is not None  # the traced graph did run
    assert eager._graph is None


def test_the_fast_path_batches_like_the_eager_model(bundled, recorded):
    eager, fast = bundled
    for size in (1, 3, 8):
        picked = [recorded[(3 * i) % len(recorded)] for i in range(size)]
        batch = {name: np.stack([o[name] for o in picked]) for name in picked[0]}
        styles = np.linspace(-1.0, 1.0, size)
        got, want = fast.act_batch(batch, styles), eager.act_batch(batch, styles)
        np.testing.assert_allclose(got.trajectory, want.trajectory, rtol=0, atol=1e-6)
        for field in ("steer", "throttle", "brake"):
            np.testing.assert_allclose(getattr(got, field), getattr(want, field), rtol=0, atol=1e-6)
        # (a batch row is not bit-equal to that observation alone, eager or traced: the matrix
        # kernels block by batch size; differences ~5e-7 m)


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_acts_the_same_through_the_graph(variant, synthetic_data):
    dataset = load_episode_dataset(synthetic_data.data_dir)
    config = tiny_config(variant=variant)
    torch.manual_seed(1)
    model = StagePolicyModel(config, dataset.observation_spec)
    arrays = dataset.gather(np.arange(dataset.num_samples))
    normalizer = Normalizer.fit(arrays["observation"], dataset.observation_spec, arrays["trajectory"],
                                arrays["trajectory_valid"], config.min_std)
    calibration = {"raw_low": -0.5, "raw_high": 0.8}
    eager = Policy(model, normalizer, calibration, config, dataset.observation_spec, fast=False)
    fast = Policy(model, normalizer, calibration, config, dataset.observation_spec)
    for index in range(4):
        one = {name: values[index] for name, values in dataset.observations.items()}
        for style in (-1.0, 0.0, 0.6):
            _same(fast.act(one, style), eager.act(one, style))
    many = {name: values[:5] for name, values in dataset.observations.items()}
    got, want = fast.act_batch(many, np.linspace(-1, 1, 5)), eager.act_batch(many, np.linspace(-1, 1, 5))
    np.testing.assert_allclose(got.trajectory, want.trajectory, rtol=0, atol=1e-6)
    np.testing.assert_allclose(got.steer, want.steer, rtol=0, atol=1e-6)
