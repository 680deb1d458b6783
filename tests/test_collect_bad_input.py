"""Bad `stage-sumo collect` input: one line on stderr, exit code 2, nothing written."""

from __future__ import annotations

import os

import pytest

from stage_sumo.cli import main


def run(capsys, *args):
    code = main(["collect", *args])
    err = capsys.readouterr().err.strip()
    return code, err


def assert_one_line_error(code, err, needle):
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("stage-sumo collect: error:") and needle in err, err


@pytest.mark.parametrize("args, needle", [
    (["--driver", "reckless"], "unknown driver 'reckless'"),
    (["--driver", "normal", "--scenario", "roundabout"], "unknown scenario 'roundabout'"),
    (["--driver", "normal", "--aggressiveness", "nan"], "finite"),
    (["--driver", "normal", "--aggressiveness", "1.5"], "in [0, 1]"),
    (["--driver", "normal", "--aggressiveness", "-0.1"], "in [0, 1]"),
    (["--driver", "normal", "--aggressiveness", "high"], "must be a number"),
    (["--driver", "mixed", "--aggressiveness", "0.5"], "applies to the scripted presets"),
    (["--driver", "keyboard", "--aggressiveness", "0.5"], "applies to the scripted presets"),
    (["--driver", "normal", "--episodes", "0"], "--episodes must be >= 1"),
    (["--driver", "normal", "--episodes", "many"], "--episodes must be an integer"),
    (["--driver", "normal", "--workers", "0"], "--workers must be >= 1"),
    (["--driver", "keyboard", "--workers", "2"], "--workers > 1"),
    (["--driver", "normal", "--wheel-profile", "x.yaml"], "--wheel-profile applies to --driver wheel"),
])
def test_bad_arguments(tmp_path, capsys, args, needle):
    out = tmp_path / "data"
    code, err = run(capsys, *args, "--out", str(out))
    assert_one_line_error(code, err, needle)
    assert not out.exists()


def test_missing_required_argument_is_one_line(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["collect", "--scenario", "straight"])
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2 and len(err.splitlines()) == 1 and "--driver" in err


def test_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "data"
    f.write_text("not a directory")
    code, err = run(capsys, "--driver", "normal", "--out", str(f))
    assert_one_line_error(code, err, "is a file")
    assert f.read_text() == "not a directory"


def test_out_not_writable(tmp_path, capsys):
    if os.geteuid() == 0:  # root writes anywhere on a normal file system: use one that refuses everyone
        target = "/proc/stage-sumo-test/data"
    else:
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        target = str(locked / "data")
    code, err = run(capsys, "--driver", "normal", "--out", target)
    assert_one_line_error(code, err, "--out")
    assert not os.path.exists(target)


def test_out_holds_something_else(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    code, err = run(capsys, "--driver", "normal", "--out", str(tmp_path))
    assert_one_line_error(code, err, "not empty")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_out_with_a_broken_manifest(tmp_path, capsys):
    (tmp_path / "manifest.json").write_text("{not json")
    code, err = run(capsys, "--driver", "normal", "--out", str(tmp_path))
    assert_one_line_error(code, err, "manifest")
    assert (tmp_path / "manifest.json").read_text() == "{not json"


def test_keyboard_without_a_display(tmp_path, capsys, monkeypatch):
    for var in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    out = tmp_path / "human"
    code, err = run(capsys, "--driver", "keyboard", "--out", str(out))
    assert_one_line_error(code, err, "no display")
    assert not out.exists()


def test_gui_without_a_display(tmp_path, capsys, monkeypatch):
    for var in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    code, err = run(capsys, "--driver", "normal", "--gui", "--out", str(tmp_path / "d"))
    assert_one_line_error(code, err, "display")


def test_wheel_with_a_broken_profile(tmp_path, capsys):
    profile = tmp_path / "wheel.yaml"
    profile.write_text("steer: {axis: 0}\nthrottle: [1, 2\n")
    out = tmp_path / "human"
    code, err = run(capsys, "--driver", "wheel", "--wheel-profile", str(profile), "--out", str(out))
    assert_one_line_error(code, err, "not valid YAML")
    assert not out.exists()


def test_wheel_without_a_wheel(tmp_path, capsys):
    import pygame

    pygame.joystick.init()
    if pygame.joystick.get_count():
        pytest.skip("a joystick is connected")
    out = tmp_path / "human"
    code, err = run(capsys, "--driver", "wheel", "--out", str(out))  # the shipped G923 profile, no device here
    assert_one_line_error(code, err, "no steering wheel or joystick found")
    assert not out.exists()
