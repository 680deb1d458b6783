"""Shared test settings: headless pygame, and SUMO networks built once into the user cache."""

import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


@pytest.fixture(scope="session")
def tiny_checkpoint_path(tmp_path_factory):
    """One small real checkpoint (the trainer's tiny preset, 2 steps) shared by the closed-loop tests."""
    from drive_fixtures import tiny_checkpoint

    return tiny_checkpoint(tmp_path_factory.mktemp("tiny_checkpoint"))
