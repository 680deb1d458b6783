"""`stage-sumo drive`: closed loop per scenario, the live style slider, the report, bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pygame
import pytest

from drive_fixtures import RecordingPolicy
from stage_sumo.checkpoints import load_policy_or_fail
from stage_sumo.closed_loop import run_episode
from stage_sumo.drive import window_hook
from stage_sumo.drivers.policy import PolicyDriver
from stage_sumo.sim.world import OUTCOMES, World, WorldConfig
from stage_sumo.ui.drive_window import DriveWindow


@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoint_path):
    return tiny_checkpoint_path


def _cli(*args: str, env_extra: dict | None = None) -> subprocess.CompletedProcess:
    import os

    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run([sys.executable, "-m", "stage_sumo.cli", "drive", *args], capture_output=True, text=True,
                          timeout=300, env=env)


@pytest.mark.parametrize("execute", ["controls", "trajectory", "cautious"])
def test_short_closed_loop_run_per_scenario_with_report(checkpoint, tmp_path, execute):
    report = tmp_path / "report.json"
    proc = _cli("--style", "0.5", "--checkpoint", str(checkpoint), "--scenario", "all", "--headless",
                "--episodes", "1", "--execute", execute, "--report", str(report))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(report.read_text())
    assert data["execute"] == execute
    episodes = data["episodes"]
    assert [e["scenario"] for e in episodes] == ["left_turn", "right_turn", "straight"]
    keys = {"scenario", "seed", "style", "outcome", "route_completion", "mean_speed_mps", "mean_throttle",
            "brake_fraction", "min_gap_m", "lane_changes", "aggressiveness_score", "steps",
            "entry_speed", "stopped_before_junction", "accepted_gap_s", "max_decel_caused", "min_ttc_s", "conflicts"}
    for e in episodes:
        assert keys <= set(e)
        assert e["style"] == 0.5 and e["steps"] > 0
        assert e["outcome"] in OUTCOMES and e["outcome"] != "sumo_error"
        assert 0.0 <= e["route_completion"] <= 1.0
        assert e["max_decel_caused"] >= 0.0 and e["conflicts"] >= (e["outcome"] == "conflict")
        # The junction behaviour is measured on the two junction scenarios, not on the straight road.
        assert (e["stopped_before_junction"] is None) == (e["scenario"] == "straight")
        assert 0.0 <= e["brake_fraction"] <= 1.0 and e["mean_speed_mps"] >= 0.0
    summary = data["summary"]
    assert summary["episodes"] == 3 and set(summary["by_scenario"]) == {"left_turn", "right_turn", "straight"}
    assert summary["route_completion_mean"] == pytest.approx(np.mean([e["route_completion"] for e in episodes]))
    assert summary["policy_step_ms"] > 0
    for e in episodes:  # the printed table carries the same episodes
        assert any(line.startswith(e["scenario"]) and e["outcome"] in line for line in proc.stdout.splitlines())


def test_slider_events_change_the_style_used_on_the_next_step(checkpoint, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    policy = RecordingPolicy(load_policy_or_fail(str(checkpoint)))
    driver = PolicyDriver(policy, style=0.0, show_extremes=True)
    window = DriveWindow(style=0.0, realtime_factor=1000.0)
    events_at = {3: [pygame.event.Event(pygame.KEYDOWN, key=pygame.K_RIGHT)],
                 6: [pygame.event.Event(pygame.MOUSEBUTTONDOWN, button=1,
                                        pos=(window.slider.x + int(0.9 * window.slider.width), window.slider.y + 5)),
                     pygame.event.Event(pygame.MOUSEBUTTONUP, button=1, pos=(0, 0))],
                 9: [pygame.event.Event(pygame.KEYDOWN, key=pygame.K_0)]}
    hook = window_hook(window, driver)
    seen_styles = []

    def on_step(world):
        for event in events_at.get(world.state.step, []):
            pygame.event.post(event)
        hook(world)
        seen_styles.append(driver.style)

    try:
        # Safety events are recorded, not ending the episode: this test is about the 12 styles.
        with World("straight", config=WorldConfig(conflict_ends_episode=False)) as world:
            trace = run_episode(world, driver, seed=100, on_step=on_step, max_steps=12)
    finally:
        window.close()
    assert len(seen_styles) == 12, world.state.outcome
    assert seen_styles[:4] == [0.0, 0.0, 0.0, 0.1]          # the key press of step 3 acts on step 4's action
    assert seen_styles[6] == pytest.approx(0.8)              # a click at 90 % of the slider = +0.8
    assert seen_styles[9] == 0.0
    assert policy.styles[:12] == pytest.approx(seen_styles[:12])  # and those are the styles the policy was asked for
    assert trace.style[:12] == seen_styles[:12]              # ... and the trace records
    assert set(driver.extreme_trajectories) == {-1.0, 1.0}   # the faint plans for the window


def test_style_changes_the_policy_output(checkpoint):
    policy = load_policy_or_fail(str(checkpoint))
    with World("straight") as world:
        world.reset(seed=3)
        driver = PolicyDriver(policy, style=-1.0)
        obs = driver.builder.build(world)
    low = policy.act(obs, -1.0).trajectory
    high = policy.act(obs, 1.0).trajectory
    assert not np.allclose(low, high)


@pytest.mark.parametrize("style, message", [("1.5", "in [-1, 1]"), ("nan", "in [-1, 1]"), ("fast", "a number"),
                                            ("-inf", "in [-1, 1]"), ("-1.01", "in [-1, 1]")])
def test_bad_style_is_one_line(style, message):
    proc = _cli(f"--style={style}", "--headless")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert message in proc.stderr and proc.stderr.strip().count("\n") == 0


def test_bad_checkpoints_are_one_line(tmp_path, checkpoint):
    """Each way a checkpoint can be wrong gets its own complete sentence (no torch internals, no cut-off)."""
    text = tmp_path / "notes.pt"
    text.write_text("hello, not a checkpoint\n" * 5)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(checkpoint.read_bytes()[: checkpoint.stat().st_size // 2])
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "best.pt").write_bytes(checkpoint.read_bytes())
    cases = ((tmp_path / "missing.pt", "checkpoint does not exist"),
             (text, "not a checkpoint: it is not a PyTorch file"),
             (truncated, f"truncated: the archive's end is missing ({truncated.stat().st_size} bytes)"),
             (run_dir, f"is a directory, not a checkpoint file (did you mean {run_dir / 'best.pt'}?)"))
    for path, message in cases:
        proc = _cli("--checkpoint", str(path), "--headless")
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert proc.stderr.startswith(f"stage-sumo drive: error: {path}: {message}"), proc.stderr
        assert "miniz" not in proc.stderr and "(101)" not in proc.stderr
        assert proc.stderr.strip().count("\n") == 0


def test_usage_mistakes_are_one_line():
    proc = _cli("--episodes", "many")
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "--episodes" in proc.stderr


def test_unknown_scenario_is_one_line(checkpoint):
    proc = _cli("--checkpoint", str(checkpoint), "--scenario", "mars", "--headless")
    assert proc.returncode == 2 and "mars" in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0, proc.stderr


def test_without_a_display_it_runs_headless_and_says_so(checkpoint):
    proc = _cli("--checkpoint", str(checkpoint), "--scenario", "straight", "--style", "0.8",
                env_extra={"SDL_VIDEODRIVER": "", "DISPLAY": "", "WAYLAND_DISPLAY": ""})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0] == "stage-sumo drive: no display found, running headless"


def test_bad_torch_threads_is_one_line():
    proc = _cli("--torch-threads", "0", "--headless")
    assert proc.returncode == 2 and "--torch-threads" in proc.stderr and proc.stderr.strip().count("\n") == 0


def test_the_bundled_model_drives_without_a_checkpoint(tmp_path):
    """No --checkpoint: the bundled model drives, and its report is the episode SUMO ran.

    right_turn seed 100001 at style 0.8 is an episode the bundled model completes today.
    NOTE for the lead: at style 0.8 the bundled model ends seed 100000 (drive's default) in `conflict`
    on every scenario (left_turn 58 %, right_turn 43 %, straight 97 % of the route; README, "The bundled
    model"). Once a model completes them, run this on `--scenario all` with the default seeds and
    require `completed` everywhere (issue 11's target).
    """
    report = tmp_path / "bundled.json"
    proc = _cli("--style", "0.8", "--scenario", "right_turn", "--seed", "100001", "--headless",
                "--report", str(report))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(report.read_text())
    assert data["checkpoint"].endswith("stage_cpu.pt")
    episode = data["episodes"][0]
    assert episode["seed"] == 100001 and episode["style"] == 0.8
    assert episode["outcome"] == "completed" and episode["route_completion"] == pytest.approx(1.0)
    assert episode["mean_speed_mps"] > 3.0
    # The same episode in this process (same seed, same model) ends the same way, at the same step.
    from stage_sumo.checkpoints import BUNDLED_MODEL

    driver = PolicyDriver(load_policy_or_fail(str(BUNDLED_MODEL)), style=0.8)
    with World("right_turn") as world:
        run_episode(world, driver, seed=episode["seed"])
        assert world.state.outcome == episode["outcome"]
        assert world.state.step == episode["steps"]
        assert world.state.progress_fraction == pytest.approx(episode["route_completion"], abs=1e-6)


def test_the_shield_turns_the_bundled_models_left_turn_conflict_into_a_wait(tmp_path):
    """left_turn seed 160000 at style 0.5: the bundled model alone takes a 1.5 s gap (a conflict); with `--shield`
    it waits for a gap and completes, and the report says the shield drove. NOTE: if a new bundled model completes
    this episode alone, choose a seed where it still conflicts."""
    reports = {}
    for name, flags in (("alone", ()), ("shield", ("--shield",))):
        reports[name] = tmp_path / f"{name}.json"
        proc = _cli("--style", "0.5", "--scenario", "left_turn", "--seed", "160000", "--headless",
                    "--report", str(reports[name]), *flags)
        assert proc.returncode == 0, proc.stderr
    alone, shielded = (json.loads(reports[name].read_text()) for name in ("alone", "shield"))
    assert alone["shield"] is False and shielded["shield"] is True
    assert alone["episodes"][0]["outcome"] == "conflict"
    episode = shielded["episodes"][0]
    assert episode["outcome"] == "completed" and episode["conflicts"] == 0
    assert episode["shield_vetoes"] > 0 and "shield_vetoes" not in alone["episodes"][0]
    assert episode["accepted_gap_s"] >= 2.5
