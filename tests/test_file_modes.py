"""Files the project writes get the user's umask, like any other file (mkstemp's 0600 used to leak through)."""

from __future__ import annotations

import os
import stat

import pytest

from stage_sumo.files import write_json_atomic


@pytest.fixture()
def umask_027():
    previous = os.umask(0o027)
    yield 0o640
    os.umask(previous)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_checkpoint_report_and_network_follow_the_umask(tmp_path, monkeypatch, umask_027):
    import torch

    from stage_sumo.sim.netbuild import build_network
    from stage_sumo.sim.scenario import load_scenario
    from training.checkpoint import save_checkpoint

    checkpoint = save_checkpoint(tmp_path / "best.pt", {"weights": torch.zeros(2)})
    report = tmp_path / "run.json"
    write_json_atomic(report, {"episodes": []})
    monkeypatch.setenv("STAGE_SUMO_CACHE", str(tmp_path / "cache"))
    network = build_network(load_scenario("straight"))
    assert network.is_relative_to(tmp_path / "cache")
    for path in (checkpoint, report, network):
        assert _mode(path) == umask_027, f"{path.name}: {oct(_mode(path))}"
    assert not [p for p in tmp_path.rglob("*") if ".tmp-" in p.name]  # no temporary file left
