"""Bad scenario input fails with one line that names the culprit; no tracebacks from the CLI."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from networks import NETWORKS_DIR
from stage_sumo.errors import UserError
from stage_sumo.sim import sumo_home as sumo_home_module
from stage_sumo.sim.netbuild import build_network
from stage_sumo.sim.scenario import load_scenario
from stage_sumo.sim.world import World


def _copy_scenario(tmp_path: Path, name: str = "straight") -> Path:
    folder = tmp_path / name
    shutil.copytree(NETWORKS_DIR / name, folder)
    return folder


def test_unknown_scenario_names_the_known_ones():
    with pytest.raises(UserError, match=r"unknown scenario 'nowhere'.*left_turn"):
        load_scenario("nowhere")


@pytest.mark.parametrize("yaml_text, culprit", [
    ("name: [unclosed\n", "not valid YAML"),
    ("- just\n- a list\n", "mapping"),
    ("network: {sources: [straight.nod.xml, straight.edg.xml]}\n", "missing key 'ego'"),
    ("network: {sources: [straight.nod.xml, straight.edg.xml]}\nego: {route: [A2B], speed: 3}\n", "unknown key 'speed'"),
    ("network: {sources: [straight.nod.xml, missing.edg.xml]}\nego: {route: [A2B]}\n", "missing.edg.xml"),
    ("network: {sources: [straight.nod.xml, straight.edg.xml]}\nego: {route: [A2B], depart_speed_mps: [9, 2]}\n",
     "depart_speed_mps"),
    ("network: {sources: [straight.nod.xml, straight.edg.xml]}\nego: {route: A2B}\n", "ego.route"),
    ("network: {sources: [straight.nod.xml, straight.edg.xml]}\nego: {route: [A2B]}\nepisode_length_s: fast\n",
     "episode_length_s"),
])
def test_malformed_scenario_yaml(tmp_path, yaml_text, culprit):
    folder = _copy_scenario(tmp_path)
    (folder / "scenario.yaml").write_text(yaml_text)
    with pytest.raises(UserError, match=culprit):
        load_scenario(folder)


_BASE = "network: {sources: [straight.nod.xml, straight.edg.xml]}\nego: {route: [A2B]}\n"


@pytest.mark.parametrize("safety_text, key", [
    ("safety: {conflict_ttc_s: soon}\n", "safety.conflict_ttc_s: expected float"),
    ("safety: {conflict_decel_margin_mps2: -1.0}\n", "safety.conflict_decel_margin_mps2: must be >= 0"),
    ("safety: {conflict_decel_mps2: -6}\n", "safety.conflict_decel_mps2: must be >= 0"),
    ("safety: {conflict_ends_episode: 0}\n", "safety.conflict_ends_episode: expected bool"),
    ("safety: {wrong_way_angle_deg: 270}\n", "safety.wrong_way_angle_deg: must be in"),
    ("safety: {ttc_horizon_s: 0}\n", "safety.ttc_horizon_s: must be > 0"),
    ("safety: {ttc_s: 1.0}\n", "safety: unknown key 'ttc_s'"),
    ("safety: [1, 2]\n", "safety: expected dict"),
])
def test_bad_safety_thresholds_name_the_file_and_key(tmp_path, safety_text, key):
    folder = _copy_scenario(tmp_path)
    (folder / "scenario.yaml").write_text(_BASE + safety_text)
    with pytest.raises(UserError) as err:
        load_scenario(folder)
    message = str(err.value)
    assert "\n" not in message and str(folder / "scenario.yaml") in message and key in message, message


def test_safety_thresholds_default_and_override(tmp_path):
    folder = _copy_scenario(tmp_path)
    (folder / "scenario.yaml").write_text(_BASE)
    default = load_scenario(folder)
    assert default.safety.conflict_decel_limit(default.traffic.idm.decel) == 6.0  # IDM decel 4.5 + 1.5
    assert default.safety.conflict_ttc_s == 1.0 and default.safety.conflict_ends_episode
    (folder / "scenario.yaml").write_text(_BASE + "safety: {conflict_decel_mps2: 7, conflict_ends_episode: false}\n")
    custom = load_scenario(folder)
    assert custom.safety.conflict_decel_limit(4.5) == 7.0 and not custom.safety.conflict_ends_episode


def test_route_through_an_unknown_edge(tmp_path, monkeypatch):
    monkeypatch.setenv("STAGE_SUMO_CACHE", str(tmp_path / "cache"))
    folder = _copy_scenario(tmp_path)
    text = (folder / "scenario.yaml").read_text().replace("route: [A2B, B2D]\n  depart_pos_m", "route: [A2B, X9]\n  depart_pos_m")
    (folder / "scenario.yaml").write_text(text)
    with pytest.raises(UserError, match="edge 'X9' is not in the network"):
        World(load_scenario(folder))


def test_malformed_network_source(tmp_path, monkeypatch):
    monkeypatch.setenv("STAGE_SUMO_CACHE", str(tmp_path / "cache"))
    folder = _copy_scenario(tmp_path)
    (folder / "straight.edg.xml").write_text('<edges><edge id="A2B" from="A" to="NOPE"/></edges>')
    with pytest.raises(UserError, match=r"netconvert failed on scenario 'straight'"):
        build_network(load_scenario(folder))
    assert not list((tmp_path / "cache").rglob("*.net.xml"))  # nothing half-written left in the cache


def test_missing_netconvert(tmp_path, monkeypatch):
    monkeypatch.setenv("STAGE_SUMO_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(sumo_home_module, "sumo_home", lambda: tmp_path / "no-sumo")
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(UserError, match="'netconvert' not found"):
        build_network(load_scenario("straight"))


def test_network_is_rebuilt_when_a_source_changes(tmp_path, monkeypatch):
    monkeypatch.setenv("STAGE_SUMO_CACHE", str(tmp_path / "cache"))
    folder = _copy_scenario(tmp_path)
    first = build_network(load_scenario(folder))
    assert build_network(load_scenario(folder)) == first  # cached
    edges = folder / "straight.edg.xml"
    edges.write_text(edges.read_text().replace('speed="16.67"', 'speed="20.00"', 1))
    second = build_network(load_scenario(folder))
    assert second != first and 'speed="20.00"' in second.read_text()


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "stage_sumo.cli", *args], capture_output=True, text=True, timeout=120)


def test_cli_unknown_scenario_is_one_line_without_traceback():
    proc = _cli("demo", "--scenario", "moon_base")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and "moon_base" in proc.stderr


def _demo_row(driver: str) -> dict:
    proc = _cli("demo", "--scenario", "straight", "--driver", driver, "--seed", "4")
    assert proc.returncode == 0, proc.stderr
    header, row = proc.stdout.splitlines()[:2]
    assert header.split()[:3] == ["scenario", "seed", "outcome"]
    name, seed, outcome, route, steps, mean_v, _gap = row.split()
    return {"scenario": name, "seed": int(seed), "outcome": outcome, "route": float(route.rstrip("%")) / 100,
            "steps": int(steps), "mean_speed": float(mean_v)}


def test_demo_drives_the_driver_it_is_asked_for():
    """Same scenario and seed: the aggressive preset drives faster than the conservative one, and the
    lane keeper (no overtaking, fixed cruise) differs from both; each completes the road."""
    rows = {driver: _demo_row(driver) for driver in ("conservative", "aggressive", "lane_keeping")}
    for driver, row in rows.items():
        assert row["scenario"] == "straight" and row["seed"] == 4, driver
        assert row["outcome"] == "completed" and row["route"] == 1.0, (driver, row)
    assert rows["aggressive"]["mean_speed"] > rows["conservative"]["mean_speed"] + 1.0
    assert rows["aggressive"]["steps"] < rows["conservative"]["steps"]
    assert len({(r["mean_speed"], r["steps"]) for r in rows.values()}) == 3


def test_bench_reports_env_and_bare_rates():
    proc = _cli("bench", "--scenario", "straight", "--steps", "50")
    assert proc.returncode == 0, proc.stderr
    line = [l for l in proc.stdout.splitlines() if l.startswith("straight")][0].split()
    env_rate, bare_rate, ratio = float(line[1]), float(line[2]), float(line[3])
    assert env_rate > 0 and bare_rate > env_rate and 0 < ratio < 1
    # The bare loop steps the env run's traffic (same seeds and steps), not a network that empties out.
    env_vehicles, bare_vehicles = float(line[5]), float(line[6])
    assert env_vehicles > 0 and bare_vehicles >= 0.5 * env_vehicles


def test_bench_policy_part_reports_median_and_p90_idle_and_busy():
    proc = _cli("bench", "--part", "policy", "--calls", "5")
    assert proc.returncode == 0, proc.stderr
    rows = [l.split() for l in proc.stdout.splitlines() if l.split() and l.split()[0].isdigit()]
    settings = {(r[0], r[1], r[-5]) for r in rows}  # (threads, "idle" | "1" of "1 core busy", path)
    assert {("1", "idle", "fast"), ("1", "1", "fast"), ("1", "idle", "eager"), ("1", "1", "eager")} <= settings
    for r in rows:
        median, p90, cpu = float(r[-4]), float(r[-3]), float(r[-1])
        assert 0 < median <= p90 and 0 < cpu


def test_bench_safety_part_times_fast_and_reference_measures():
    proc = _cli("bench", "--part", "safety", "--scenario", "left_turn", "--steps", "40", "--repeats", "2")
    assert proc.returncode == 0, proc.stderr
    line = [l for l in proc.stdout.splitlines() if l.startswith("left_turn")][0].split()
    vehicles, fast_us, reference_us, share = float(line[1]), float(line[2]), float(line[3]), float(line[6].rstrip("%"))
    assert vehicles > 0 and 0 < fast_us and 0 < reference_us and 0 < share < 100
    speedup = float(line[4].rstrip("x"))  # the ratio of the unrounded medians
    assert abs(speedup - reference_us / fast_us) <= 0.05 * speedup + 0.01


def test_bench_eval_part_times_the_same_episodes_with_1_and_k_workers():
    proc = _cli("bench", "--part", "eval", "--episodes", "2", "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    rows = {int(m[0]): (int(m[1]), int(m[2]), float(m[3])) for m in
            re.findall(r"workers (\d+): (\d+) episodes, (\d+) steps in [\d.]+ s = ([\d.]+) episodes/min", proc.stdout)}
    assert sorted(rows) == [1, 2], proc.stdout
    assert rows[1][:2] == rows[2][:2] and rows[1][0] == 2 and rows[1][1] > 0  # same episodes, same steps
    assert all(rate > 0 for _, _, rate in rows.values())


def test_bench_unknown_part_is_one_line():
    proc = _cli("bench", "--part", "gpu")
    assert proc.returncode == 2 and "--part" in proc.stderr and proc.stderr.strip().count("\n") == 0
