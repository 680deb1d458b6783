"""Shared test settings: headless pygame, and SUMO networks built once into the user cache."""

import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


@pytest.fixture(scope="session")
def serial_dataset(tmp_path_factory) -> dict[str, bytes]:
    """The files of the parallel tests' small collection, collected serially here: what every backend must write."""
    from parallel_fixtures import collect_config, dataset_bytes
    from stage_sumo.collect.runner import collect

    out = tmp_path_factory.mktemp("serial") / "data"
    collect(collect_config(out))
    return dataset_bytes(out)


@pytest.fixture(scope="session")
def tiny_checkpoint_path(tmp_path_factory):
    """One small real checkpoint (the trainer's tiny preset, 2 steps) shared by the closed-loop tests."""
    from drive_fixtures import tiny_checkpoint

    return tiny_checkpoint(tmp_path_factory.mktemp("tiny_checkpoint"))


@pytest.fixture(scope="session")
def gail_run(tmp_path_factory):
    """A tiny real GAIL run (2 SUMO processes, 2048 env steps, tiny network) on the synthetic demonstrations.

    Shared by tests/test_gail_run.py and the eval end-to-end test (its GAIL row)."""
    from gail_fixtures import tiny_gail_run

    return tiny_gail_run(tmp_path_factory.mktemp("gail"))
