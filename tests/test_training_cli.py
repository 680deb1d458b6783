"""`stage-sumo train` on bad input: one line on stderr naming the culprit, exit status 2, no traceback."""

from __future__ import annotations

import json
import shutil

import pandas as pd
import pytest

from training_fixtures import damage_column_body, synthetic_data  # noqa: F401  (pytest fixture)

from training.cli import main


def _train(capsys, *args):
    code = main([str(a) for a in args], prog="stage-sumo train")
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _one_line_error(capsys, *args) -> str:
    code, _, err = _train(capsys, *args)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("stage-sumo train: error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture()
def data_copy(synthetic_data, tmp_path):
    target = tmp_path / "data"
    shutil.copytree(synthetic_data.data_dir, target)
    return target


def test_cli_trains_with_the_tiny_preset(synthetic_data, tmp_path, capsys):
    out = tmp_path / "ckpt"
    code, stdout, _ = _train(capsys, synthetic_data.data_dir, "--pairs", synthetic_data.pairs_path, "--out", out,
                             "--config", "tiny", "--max-steps", "3", "--no-progress")
    assert code == 0 and "trained stage to step 3" in stdout
    assert (out / "best.pt").is_file()
    message = _one_line_error(capsys, synthetic_data.data_dir, "--pairs", synthetic_data.pairs_path, "--out", out,
                              "--config", "tiny", "--max-steps", "3")
    assert "--resume" in message and "--overwrite" in message
    code, stdout, _ = _train(capsys, synthetic_data.data_dir, "--pairs", synthetic_data.pairs_path, "--out", out,
                             "--resume", "--max-steps", "5", "--no-progress")
    assert code == 0 and "step 5" in stdout


def test_no_episodes(data_copy, synthetic_data, tmp_path, capsys):
    manifest = json.loads((data_copy / "manifest.json").read_text())
    manifest["episodes"] = []
    (data_copy / "manifest.json").write_text(json.dumps(manifest))
    message = _one_line_error(capsys, data_copy, "--pairs", synthetic_data.pairs_path, "--out", tmp_path / "o",
                              "--config", "tiny")
    assert "manifest.json" in message and "no episodes" in message


def test_missing_data_directory(tmp_path, capsys):
    message = _one_line_error(capsys, tmp_path / "nowhere", "--out", tmp_path / "o", "--config", "tiny")
    assert "nowhere" in message


def test_incompatible_dataset_format_version(data_copy, synthetic_data, tmp_path, capsys):
    manifest = json.loads((data_copy / "manifest.json").read_text())
    manifest["format_version"] = 99
    (data_copy / "manifest.json").write_text(json.dumps(manifest))
    message = _one_line_error(capsys, data_copy, "--pairs", synthetic_data.pairs_path, "--out", tmp_path / "o",
                              "--config", "tiny")
    assert "manifest.json" in message and "format_version" in message and "99" in message


@pytest.mark.parametrize("version", [1, 2])
def test_both_dataset_format_versions_are_read(data_copy, version):
    """Version 2 added per-step safety columns the trainer does not use: both versions load the same samples."""
    from training.data import load_episode_dataset

    manifest = json.loads((data_copy / "manifest.json").read_text())
    manifest["format_version"] = version
    (data_copy / "manifest.json").write_text(json.dumps(manifest))
    dataset = load_episode_dataset(data_copy)
    assert dataset.num_samples == sum(e["steps"] for e in manifest["episodes"])


def test_pairs_referring_to_missing_samples(synthetic_data, tmp_path, capsys):
    frame = pd.read_parquet(synthetic_data.pairs_path)
    frame.loc[3, "b_step"] = 100000
    path = tmp_path / "pairs.parquet"
    frame.to_parquet(path)
    message = _one_line_error(capsys, synthetic_data.data_dir, "--pairs", path, "--out", tmp_path / "o",
                              "--config", "tiny")
    assert "pairs.parquet" in message and "not in" in message and "row 3" in message


def test_pairs_with_only_ties(synthetic_data, tmp_path, capsys):
    frame = pd.read_parquet(synthetic_data.pairs_path)
    frame["label"] = 0.5
    path = tmp_path / "pairs.parquet"
    frame.to_parquet(path)
    message = _one_line_error(capsys, synthetic_data.data_dir, "--pairs", path, "--out", tmp_path / "o",
                              "--config", "tiny")
    assert "pairs.parquet" in message and "tie" in message


def test_style_variant_without_pairs(synthetic_data, tmp_path, capsys):
    message = _one_line_error(capsys, synthetic_data.data_dir, "--out", tmp_path / "o", "--config", "tiny")
    assert "--pairs" in message


def test_config_with_an_unknown_field(synthetic_data, tmp_path, capsys):
    path = tmp_path / "mine.yaml"
    path.write_text("preset: tiny\nhiden_dim: 64\n")
    message = _one_line_error(capsys, synthetic_data.data_dir, "--pairs", synthetic_data.pairs_path,
                              "--out", tmp_path / "o", "--config", path)
    assert "mine.yaml" in message and "hiden_dim" in message
    path.write_text("preset: tiny\nhidden_dim: -3\n")
    message = _one_line_error(capsys, synthetic_data.data_dir, "--pairs", synthetic_data.pairs_path,
                              "--out", tmp_path / "o", "--config", path)
    assert "hidden_dim" in message


@pytest.mark.parametrize("damage", ["truncated", "corrupted", "not_a_checkpoint"])
def test_damaged_checkpoint(damage, synthetic_data, tmp_path, capsys):
    out = tmp_path / "ckpt"
    assert _train(capsys, synthetic_data.data_dir, "--pairs", synthetic_data.pairs_path, "--out", out,
                  "--config", "tiny", "--max-steps", "2", "--no-progress")[0] == 0
    path = out / "last.pt"
    data = path.read_bytes()
    if damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "corrupted":
        middle = len(data) // 2
        path.write_bytes(data[:middle] + bytes(b ^ 0x5A for b in data[middle: middle + 64]) + data[middle + 64:])
    else:
        path.write_bytes(b"hello, not a torch file\n" * 10)
    message = _one_line_error(capsys, synthetic_data.data_dir, "--pairs", synthetic_data.pairs_path, "--out", out,
                              "--resume", "--max-steps", "4")
    assert "last.pt" in message

    from training.errors import CheckpointError
    from training.inference import load_policy

    with pytest.raises(CheckpointError, match="last.pt"):
        load_policy(path)


def test_resume_without_a_checkpoint(synthetic_data, tmp_path, capsys):
    message = _one_line_error(capsys, synthetic_data.data_dir, "--pairs", synthetic_data.pairs_path,
                              "--out", tmp_path / "empty", "--resume")
    assert "last.pt" in message


def test_training_never_imports_the_simulator():
    import subprocess
    import sys

    from training_fixtures import REPO_ROOT

    code = ("import sys; import training.cli, training.train, training.inference, training.bench; "
            "bad = [m for m in ('libsumo', 'traci', 'sumolib', 'stage_sumo') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True,
                            env={"PYTHONPATH": str(REPO_ROOT), "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
    assert result.returncode == 0, result.stdout + result.stderr


def test_recalibrate_switches_a_checkpoint_between_calibration_units(tmp_path, synthetic_data):
    from training.checkpoint import load_checkpoint
    from training.recalibrate import main as recalibrate_main

    from training.cli import main as train_main

    out = tmp_path / "ckpt"
    assert train_main([str(synthetic_data.data_dir), "--pairs", str(synthetic_data.pairs_path), "--out", str(out),
                       "--config", "tiny", "--max-steps", "2"]) == 0
    ckpt = out / "last.pt"
    assert load_checkpoint(ckpt)["style_calibration"]["unit"] == "episode"
    per_sample = tmp_path / "per_sample.pt"
    assert recalibrate_main([str(ckpt), str(synthetic_data.data_dir), "--unit", "sample", "--out", str(per_sample)]) == 0
    a, b = load_checkpoint(ckpt), load_checkpoint(per_sample)
    assert b["style_calibration"]["unit"] == "sample" and b["config"]["calibration_unit"] == "sample"
    # single samples spread wider than per-driver means
    assert b["style_calibration"]["raw_high"] - b["style_calibration"]["raw_low"] > \
        a["style_calibration"]["raw_high"] - a["style_calibration"]["raw_low"]
    for key in a["model_state"]:  # the weights are untouched
        assert (a["model_state"][key] == b["model_state"][key]).all()


def test_episode_with_a_corrupted_body(data_copy, synthetic_data, tmp_path, capsys):
    """An episode file whose schema still reads but whose data pages do not: one line naming the file, no traceback."""
    import pyarrow.parquet as pq

    episode = sorted((data_copy / "episodes").glob("*.parquet"))[1]
    damage_column_body(episode, "obs_lidar")
    pq.read_schema(episode)  # the damage is invisible to a schema-only check
    message = _one_line_error(capsys, data_copy, "--pairs", synthetic_data.pairs_path, "--out", tmp_path / "o",
                              "--config", "tiny", "--max-steps", "2")
    assert episode.name in message and "damaged" in message and "stage-sumo collect" in message


def test_cvae_discrete_reads_scores_from_the_named_file(synthetic_data, tmp_path, capsys):
    """--scores makes the scores file explicit; without it the sibling of --pairs is required, up front."""
    pairs = tmp_path / "pairs_alone" / "pairs.parquet"
    pairs.parent.mkdir()
    shutil.copy(synthetic_data.pairs_path, pairs)
    message = _one_line_error(capsys, synthetic_data.data_dir, "--pairs", pairs, "--out", tmp_path / "o",
                              "--config", "tiny", "--variant", "cvae-discrete", "--max-steps", "2")
    assert str(pairs.parent / "scores.parquet") in message and "--scores" in message
    assert not (tmp_path / "o").exists()
    code, stdout, _ = _train(capsys, synthetic_data.data_dir, "--pairs", pairs, "--scores", synthetic_data.scores_path,
                             "--out", tmp_path / "o", "--config", "tiny", "--variant", "cvae-discrete",
                             "--max-steps", "2", "--no-progress")
    assert code == 0 and "trained cvae-discrete to step 2" in stdout
