"""Shared test settings: headless pygame, and SUMO networks built once into the user cache."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def gail_run(tmp_path_factory):
    """A tiny real GAIL run (2 SUMO processes, 2048 env steps, tiny network) on the synthetic demonstrations.

    Shared by tests/test_gail_run.py and the eval end-to-end test (its GAIL row)."""
    from gail_fixtures import tiny_gail_run

    return tiny_gail_run(tmp_path_factory.mktemp("gail"))
