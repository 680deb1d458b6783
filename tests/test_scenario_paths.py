"""Every command takes a scenario YAML path (any file name) wherever it takes a scenario name: one test per command,
on a ready `.net.xml` scenario with its own signal program and route file (real SUMO, few steps)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from network_fixtures import city_scenario
from stage_sumo.cli import main


@pytest.fixture(scope="module")
def city_yaml(tmp_path_factory) -> Path:
    """The city scenario's YAML under a name of its own (`evening.yaml`), beside `scenario.yaml`'s folder."""
    folder = city_scenario(tmp_path_factory.mktemp("paths") / "city")
    path = folder / "evening.yaml"
    shutil.move(folder / "scenario.yaml", path)
    text = path.read_text().replace("name: city", "name: city_evening")
    path.write_text(text)
    return path


def test_demo(city_yaml, capsys):
    assert main(["demo", "--scenario", str(city_yaml), "--episodes", "1", "--driver", "normal"]) == 0
    assert "city_evening" in capsys.readouterr().out


def test_bench(city_yaml, capsys):
    assert main(["bench", "--scenario", str(city_yaml), "--steps", "20"]) == 0
    assert "city_evening" in capsys.readouterr().out


def test_collect(city_yaml, tmp_path):
    out = tmp_path / "data"
    assert main(["collect", "--driver", "normal", "--scenario", str(city_yaml), "--episodes", "1", "--out", str(out),
                 "--no-progress"]) == 0
    (entry,) = json.loads((out / "manifest.json").read_text())["episodes"]
    assert entry["scenario"] == "city_evening" and entry["steps"] > 0


def test_drive(city_yaml, tiny_checkpoint_path, tmp_path):
    report = tmp_path / "drive.json"
    assert main(["drive", "--scenario", str(city_yaml), "--checkpoint", str(tiny_checkpoint_path), "--headless",
                 "--episodes", "1", "--report", str(report)]) == 0
    (episode,) = json.loads(report.read_text())["episodes"]
    assert episode["scenario"] == "city_evening" and episode["steps"] > 0


def test_eval(city_yaml, tiny_checkpoint_path, tmp_path):
    out = tmp_path / "report"
    assert main(["eval", "--no-progress", "--checkpoint", str(tiny_checkpoint_path), "--scenario", str(city_yaml),
                 "--seeds", "1", "--styles", "-1", "1", "--aggressiveness", "0.5", "--imitation-episodes", "0",
                 "--max-steps", "10", "--out", str(out)]) == 0
    assert json.loads((out / "results.json").read_text())["scenarios"] == ["city_evening"]


def test_scenarios_show_and_check(city_yaml, tmp_path, capsys):
    png = tmp_path / "city.png"
    assert main(["scenarios", "show", str(city_yaml), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["scenarios", "check", str(city_yaml)]) == 0
    assert "city_evening" in capsys.readouterr().out
