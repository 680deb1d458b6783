"""`stage-sumo score` end to end on real files: outputs, exit codes, --overwrite, seeds, merge, isolation."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from scoring_fixtures import random_dataset, subprocess_env

from scoring import PAIR_COLUMNS, Rules, read_pairs, read_scores
from scoring.cli import main

OUTPUTS = {"scores.parquet", "pairs.parquet", "rules.yaml"}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return random_dataset(tmp_path_factory.mktemp("data"), n_per_scenario=(2, 2, 1), steps=50)


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_score_writes_scores_pairs_and_rules(data, tmp_path, capsys):
    out = tmp_path / "out"
    code, stdout, err = run([data, "--pairs", 400, "--out", out, "--seed", 3], capsys)
    assert code == 0, err
    assert {p.name for p in out.iterdir()} == OUTPUTS
    assert "scored 205 samples from 5 episodes" in stdout and "400 pairs" in stdout
    scores = read_scores(out / "scores.parquet")
    assert list(scores.columns[:7]) == ["episode_id", "step", "score", "speed_term", "throttle_term",
                                        "gap_term", "lane_term"]
    assert len(scores) == 5 * 41
    pairs = read_pairs(out / "pairs.parquet")
    assert list(pairs.columns) == list(PAIR_COLUMNS) and len(pairs) == 400
    assert set(pairs["label"]) <= {0.0, 0.5, 1.0}
    assert Rules.from_yaml(out / "rules.yaml") == Rules.default()
    assert "--seed 3" in (out / "rules.yaml").read_text().splitlines()[0]
    meta = json.loads(pq.read_schema(out / "pairs.parquet").metadata[b"stage-sumo"])
    assert meta["format"] == "stage-sumo-pairs" and meta["format_version"] == 1 and meta["seed"] == 3


def test_same_seed_same_pairs(data, tmp_path, capsys):
    runs = {}
    for name, seed in (("a", 9), ("b", 9), ("c", 10)):
        assert run([data, "--pairs", 300, "--out", tmp_path / name, "--seed", seed], capsys)[0] == 0
        runs[name] = pq.read_table(tmp_path / name / "pairs.parquet").to_pandas()
    pd.testing.assert_frame_equal(runs["a"], runs["b"])
    assert not runs["a"].equals(runs["c"])


def test_existing_outputs_are_kept_without_overwrite(data, tmp_path, capsys):
    out = tmp_path / "out"
    assert run([data, "--pairs", 50, "--out", out], capsys)[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, _, err = run([data, "--pairs", 60, "--out", out, "--seed", 1], capsys)
    assert code == 2
    assert err.count("\n") == 1 and "already exists" in err and "--overwrite" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    code, _, _ = run([data, "--pairs", 60, "--out", out, "--seed", 1, "--overwrite"], capsys)
    assert code == 0 and len(read_pairs(out / "pairs.parquet")) == 60
    assert {p.name for p in out.iterdir()} == OUTPUTS  # no temp files left behind


def test_custom_rules_and_scenario_options(data, tmp_path, capsys):
    rules = tmp_path / "rules.yaml"
    rules.write_text("weights:\n  speed: 0.0\n  throttle: 0.0\ntie_margin: 0.0\n")
    out = tmp_path / "out"
    code, _, err = run([data, "--pairs", 600, "--out", out, "--rules", rules, "--within-scenario",
                        "--balance-scenarios"], capsys)
    assert code == 0, err
    assert Rules.from_yaml(out / "rules.yaml").weights.speed == 0.0
    scores = read_scores(out / "scores.parquet")
    assert np.allclose(scores["score"], scores["gap_term"] + scores["lane_term"])
    pairs = read_pairs(out / "pairs.parquet")
    scen = lambda s: s.str.split("__").str[0]  # noqa: E731
    assert (scen(pairs["a_episode_id"]) == scen(pairs["b_episode_id"])).all()
    assert scen(pairs["a_episode_id"]).value_counts().tolist() == [200, 200, 200]


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--rules", "{tmp}/bad.yaml"], "unknown key 'weight'"),
        (["--rules", "{tmp}/none.yaml"], "rules file not found"),
        (["--pairs", "0"], "--pairs"),
    ],
)
def test_user_errors_are_one_line_exit_2_and_write_nothing(data, tmp_path, capsys, extra, words):
    (tmp_path / "bad.yaml").write_text("weight: {speed: 1}\n")
    out = tmp_path / "out"
    argv = [data, "--pairs", 10, "--out", out] + [e.format(tmp=tmp_path) for e in extra]
    code, _, err = run(argv, capsys)
    assert code == 2 and words in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())


def test_bad_dataset_is_reported_with_the_file(tmp_path, capsys):
    data = random_dataset(tmp_path / "data", n_per_scenario=(1, 0, 0), steps=20)
    (data / "episodes/left_turn__conservative__s000000.parquet").write_bytes(b"garbage")
    code, _, err = run([data, "--pairs", 10, "--out", tmp_path / "out"], capsys)
    assert code == 2 and "left_turn__conservative__s000000.parquet: not a readable Parquet file" in err
    assert not (tmp_path / "out" / "pairs.parquet").exists()


def test_a_dataset_without_episodes_says_what_to_do(tmp_path, capsys):
    data = random_dataset(tmp_path / "data", n_per_scenario=(1, 0, 0), steps=20)
    manifest = json.loads((data / "manifest.json").read_text())
    (data / "manifest.json").write_text(json.dumps({**manifest, "episodes": []}))
    code, _, err = run([data, "--pairs", 10, "--out", tmp_path / "out"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "manifest.json: the dataset has no episodes; collect some with `stage-sumo collect`" in err


def test_a_failed_write_leaves_nothing_behind(data, tmp_path, capsys, monkeypatch):
    import scoring.io

    calls = []
    real = scoring.io.pq.write_table

    def failing(table, path, *a, **kw):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(28, "No space left on device", str(path))
        return real(table, path, *a, **kw)

    monkeypatch.setattr(scoring.io.pq, "write_table", failing)
    out = tmp_path / "out"
    code, _, err = run([data, "--pairs", 10, "--out", out], capsys)
    assert code == 2 and "pairs.parquet: cannot write (No space left on device)" in err
    assert list(out.iterdir()) == []


def test_usage_errors_and_help(capsys):
    code, _, err = run(["--pairs", 5], capsys)
    assert code == 2 and "DATA_DIR" in err and err.count("\n") == 1
    for argv in (["--help"], ["merge", "--help"], ["serve", "--help"]):
        code, out, _ = run(argv, capsys)
        assert code == 0 and "example" in out, argv


def test_merge_human_labels_win(data, tmp_path, capsys):
    out = tmp_path / "out"
    assert run([data, "--pairs", 100, "--out", out, "--seed", 4], capsys)[0] == 0
    rule = read_pairs(out / "pairs.parquet")
    first = rule.iloc[0]
    human = tmp_path / "alice.csv"
    # the same comparison as rule row 0, written the other way round, and one new pair
    human.write_text(
        "a_episode_id,a_step,b_episode_id,b_step,label,annotator\n"
        f"{first.b_episode_id},{first.b_step},{first.a_episode_id},{first.a_step},1,alice\n"
        f"{first.a_episode_id},{first.a_step},{rule.iloc[1].b_episode_id},{rule.iloc[1].b_step},0.5,alice\n"
    )
    merged_path = tmp_path / "merged.parquet"
    duplicates = int(((rule["a_episode_id"] == first.a_episode_id) & (rule["a_step"] == first.a_step)
                      & (rule["b_episode_id"] == first.b_episode_id) & (rule["b_step"] == first.b_step)).sum())
    code, stdout, err = run(["merge", out / "pairs.parquet", human, "--out", merged_path], capsys)
    assert code == 0, err
    merged = read_pairs(merged_path)
    assert (merged["source"] == "human").sum() == 2
    assert (merged["source"] == "rule").sum() == 100 - duplicates
    assert f"{duplicates} replaced by human labels" in stdout
    row = merged[merged["source"] == "human"].iloc[0]
    assert (row.a_episode_id, row.a_step, row.label, row.annotator) == (first.b_episode_id, first.b_step, 1.0, "alice")
    code, _, err = run(["merge", out / "pairs.parquet", human, "--out", merged_path], capsys)
    assert code == 2 and "--overwrite" in err
    (tmp_path / "broken.csv").write_text("a_episode_id,a_step\nx,1\n")
    code, _, err = run(["merge", out / "pairs.parquet", tmp_path / "broken.csv", "--out", tmp_path / "m2.parquet"],
                       capsys)
    assert code == 2 and "broken.csv: missing column 'b_episode_id'" in err


def test_top_level_stage_sumo_command_delegates(data, tmp_path, capsys):
    from stage_sumo.cli import main as stage_sumo_main

    assert stage_sumo_main(["score", str(data), "--pairs", "20", "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "pairs.parquet").exists()
    assert stage_sumo_main(["score", "--help"]) == 0
    assert "stage-sumo score merge" in capsys.readouterr().out


BLOCKER = textwrap.dedent(
    """
    import sys

    BLOCKED = {"libsumo", "traci", "sumolib", "torch", "stage_sumo", "training"}

    class Blocker:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{name} is blocked for this test")
            return None

    sys.meta_path.insert(0, Blocker())
    """
)


def test_scoring_and_its_cli_work_without_sumo_or_torch(data, tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(BLOCKER)
    env = subprocess_env([site])
    probe = textwrap.dedent(
        """
        import json, sys
        for name in ("torch", "libsumo", "traci"):
            try:
                __import__(name)
            except ImportError:
                pass
            else:
                raise SystemExit(f"{name} was importable: the blocker does not work")
        import scoring
        from scoring.cli import main
        web = [m for m in ("fastapi", "uvicorn", "pydantic") if m in sys.modules]
        code = main([sys.argv[1], "--pairs", "10", "--out", sys.argv[2]])
        print(json.dumps({"code": code, "web_loaded": web}))
        """
    )
    result = subprocess.run([sys.executable, "-c", probe, str(data), str(tmp_path / "a")], env=env,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout.strip().splitlines()[-1]) == {"code": 0, "web_loaded": []}
    result = subprocess.run([sys.executable, "-m", "scoring", str(data), "--pairs", "10", "--out",
                             str(tmp_path / "b")], env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "b" / "pairs.parquet").exists()
    result = subprocess.run([sys.executable, "-m", "scoring", str(tmp_path / "nowhere"), "--pairs", "1", "--out",
                             str(tmp_path / "c")], env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and result.stderr.startswith("python -m scoring: error:")
    assert "Traceback" not in result.stderr
