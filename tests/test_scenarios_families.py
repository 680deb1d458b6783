"""Network families: deterministic generation, drawn parameters, the geometry check, bad input (real netconvert)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from networks import FAMILIES_DIR
from stage_sumo.cli import main
from stage_sumo.errors import UserError
from stage_sumo.scenarios import generators
from stage_sumo.scenarios.check import check_map
from stage_sumo.scenarios.family import load_family
from stage_sumo.scenarios.generate import generate_map, generate_maps
from stage_sumo.sim.netbuild import build_network
from stage_sumo.sim.scenario import load_scenario

FAMILIES = ("left_turn", "right_turn", "straight")


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _network_body(net_file: Path) -> str:
    """The built .net.xml without its comment header (it names the build's options and paths)."""
    return re.sub(r"<!--.*?-->", "", net_file.read_text(), flags=re.S)


@pytest.mark.parametrize("family", FAMILIES)
def test_same_seed_gives_identical_sources_and_network(family, tmp_path, monkeypatch):
    generate_maps(family, 2, 40, tmp_path / "a", check=False)
    generate_maps(family, 2, 40, tmp_path / "b", check=False)
    first, second = _tree(tmp_path / "a"), _tree(tmp_path / "b")
    assert first == second and len(first) >= 2 * 3  # every source byte for byte (+ scenario.yaml)
    # The built network, by two independent netconvert runs into separate caches.
    nets = []
    for side in ("a", "b"):
        monkeypatch.setenv("STAGE_SUMO_CACHE", str(tmp_path / f"cache_{side}"))
        nets.append(build_network(load_scenario(tmp_path / side / f"{family}_s000040")))
    assert nets[0] != nets[1] and _network_body(nets[0]) == _network_body(nets[1])


@pytest.mark.parametrize("family", FAMILIES)
def test_seeds_draw_every_documented_parameter_within_its_range(family):
    documented = yaml.safe_load((FAMILIES_DIR / f"{family}.yaml").read_text())["parameters"]
    maps = [generate_map(family, seed) for seed in range(30)]
    for name, spec in documented.items():
        values = [m.parameters[name] for m in maps]
        assert len(set(values)) >= 2, f"{name} never varies over 30 seeds"
        (kind, allowed), = spec.items()
        if kind == "choices":
            assert set(values) <= set(allowed)
        else:
            assert all(allowed[0] <= v <= allowed[1] for v in values), name
    # A drawn parameter reaches the sources: the ego's road has the drawn lane count in every map.
    ego_edge = {"left_turn": ("W2C", "main_lanes"), "right_turn": ("C2E", "main_lanes"),
                "straight": ("A2B", "lanes")}[family]
    for m in maps:
        edges = m.files[f"{m.name}.edg.xml"]
        assert f'id="{ego_edge[0]}"' in edges
        line = next(ln for ln in edges.splitlines() if f'id="{ego_edge[0]}"' in ln)
        assert f'numLanes="{m.parameters[ego_edge[1]]}"' in line
    assert len({m.files["scenario.yaml"] for m in maps}) == len(maps)


@pytest.mark.parametrize("family", FAMILIES)
def test_generated_maps_pass_the_geometry_check(family, tmp_path):
    folders = generate_maps(family, 4, 900, tmp_path / "maps", check=False)
    for folder in folders:
        scenario = load_scenario(folder)
        assert check_map(scenario) == [], folder.name


def test_geometry_check_finds_a_wrong_lane_width_and_a_missing_conflict(tmp_path):
    folder, = generate_maps("left_turn", 1, 3, tmp_path / "maps", check=False)
    edges = next(folder.glob("*.edg.xml"))
    text = edges.read_text()
    width = load_scenario(folder).generated["parameters"]["main_lane_width_m"]
    edges.write_text(text.replace(f'width="{width:.2f}"', 'width="4.90"'))
    assert any("width 4.90 m built" in p for p in check_map(load_scenario(folder)))
    # Without the oncoming road the ego's left turn has no conflict with it.
    edges.write_text("\n".join(ln for ln in text.splitlines() if 'id="E2C"' not in ln))
    (folder / "scenario.yaml").write_text((folder / "scenario.yaml").read_text().replace(
        "route: [E2C, C2W]", "route: [W2C, C2E]").replace("route: [E2C, C2N]", "route: [W2C, C2N]"))
    assert any("no conflict area with the priority stream from E2C" in p for p in check_map(load_scenario(folder)))


def _family_copy(tmp_path: Path, family: str, edit) -> Path:
    raw = yaml.safe_load((FAMILIES_DIR / f"{family}.yaml").read_text())
    edit(raw)
    path = tmp_path / f"my_{family}.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_bad_family_files_are_one_line_naming_file_and_key(tmp_path, capsys):
    reversed_range = _family_copy(tmp_path, "left_turn",
                                  lambda r: r["parameters"].update(turn_angle_deg={"range": [110.0, 70.0]}))
    with pytest.raises(UserError, match=r"my_left_turn.yaml:parameters.turn_angle_deg.range: low 110.0 > high 70.0"):
        load_family(reversed_range)
    too_wide = _family_copy(tmp_path, "straight", lambda r: r["parameters"].update(lanes={"integers": [0, 3]}))
    with pytest.raises(UserError, match=r"parameters.lanes.integers: \[0, 3\] leaves the generator's limits"):
        load_family(too_wide)
    missing = _family_copy(tmp_path, "right_turn", lambda r: r["parameters"].pop("corner_radius_m"))
    with pytest.raises(UserError, match=r"missing key 'corner_radius_m'"):
        load_family(missing)
    out = tmp_path / "out"
    for args, expect in (
        (["--family", str(reversed_range)], "turn_angle_deg.range: low 110.0 > high 70.0"),
        (["--family", "roundabout"], "unknown family 'roundabout'"),
    ):
        assert main(["scenarios", "generate", *args, "--count", "2", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert expect in err and len(err.splitlines()) == 1
        assert not out.exists() and not list(tmp_path.glob(".out*"))
    # The same one line when a command is handed the family with a suffix.
    assert main(["demo", "--scenario", f"{reversed_range}:random"]) == 2
    assert "low 110.0 > high 70.0" in capsys.readouterr().err


def test_a_map_netconvert_rejects_names_seed_and_parameters_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    cache = tmp_path / "cache"
    monkeypatch.setenv("STAGE_SUMO_CACHE", str(cache))
    real_build = generators.generator("right_turn").build

    def broken(p, name, traffic):  # an edge to a node that does not exist: netconvert refuses the map
        sources = real_build(p, name, traffic)
        files = dict(sources.files)
        files[f"{name}.edg.xml"] = files[f"{name}.edg.xml"].replace('to="E"', 'to="nowhere"', 1)
        return generators.MapSources(files=files, scenario=sources.scenario)

    monkeypatch.setattr(generators.generator("right_turn"), "build", broken)
    out = tmp_path / "maps"
    assert main(["scenarios", "generate", "--family", "right_turn", "--count", "3", "--seed", "12",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "right_turn map seed 12 (junction=" in err and "corner_radius_m=" in err and "netconvert" in err
    assert not out.exists() and not list(tmp_path.glob(".maps*"))
    assert not list(cache.rglob("*.net.xml")) and not list(cache.rglob("*.tmp*"))
