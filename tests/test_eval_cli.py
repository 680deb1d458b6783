"""`stage-sumo eval` end to end on tiny checkpoints (real SUMO), workers = serial, resume, bad input,
and `--train-baselines`."""

from __future__ import annotations

import json
import shutil

import pytest

from drive_fixtures import tiny_checkpoint
from stage_sumo.cli import main
from stage_sumo.errors import UserError
from stage_sumo.evaluation import pipeline, plots

VARIANTS = ("stage", "bc", "cvae", "cvae-discrete", "bc-pref")
PNGS = ("style_behaviour.png", "style_response.png", "imitation.png", "scripted_encoding.png", "throttle_brake.png",
        "completion.png")


@pytest.fixture(scope="module")
def baselines(tmp_path_factory, gail_run):
    """DIR/<variant>/last.pt for all five variants (tiny preset, synthetic data: seeds 0-5, never eval seeds)
    and DIR/gail/last.pt (the tiny real GAIL run of conftest.py)."""
    root = tmp_path_factory.mktemp("eval_ckpt")
    directory = root / "baselines"
    for variant in VARIANTS:
        (directory / variant).mkdir(parents=True)
        shutil.copy(tiny_checkpoint(root / "work", variant), directory / variant / "last.pt")
    (directory / "gail").mkdir()
    shutil.copy(gail_run.checkpoint, directory / "gail" / "last.pt")
    return directory


def _eval(*args: str) -> int:
    return main(["eval", "--no-progress", *args])


def _strip(results: dict) -> dict:
    return {k: v for k, v in results.items() if k not in ("run", "config")}


def test_tiny_end_to_end_report_with_every_variant(baselines, tmp_path, capsys):
    out = tmp_path / "report"
    code = _eval("--baselines", str(baselines), "--variants", ",".join(VARIANTS + ("gail",)), "--out", str(out),
                 "--seeds", "1",
                 "--styles", "-1", "0", "1", "--max-steps", "25", "--imitation-episodes", "1")
    assert code == 0, capsys.readouterr().err
    for name in ("report.md", "results.json", "episodes.jsonl", *PNGS):
        assert (out / name).is_file(), name
    for name in PNGS:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / ".report.partial").exists()

    results = json.loads((out / "results.json").read_text())
    assert results["format"] == "stage-sumo-eval" and results["scenarios"] == ["left_turn", "right_turn", "straight"]
    assert results["seeds"] == [100000]
    for method in results["methods"]:  # no absolute paths of the machine it ran on
        assert not method["checkpoint"].startswith("/")
        assert (out / method["checkpoint"]).resolve() == (baselines / method["name"] / "last.pt").resolve()
        assert f"`{method['checkpoint']}`" in (out / "report.md").read_text()
    table = {row["method"]: row for row in results["table"]}
    assert list(table) == ["bc", "gail", "cvae", "cvae-discrete", "bc-pref", "stage", "expert"]
    for name in VARIANTS + ("gail",):
        row = table[name]
        assert row["status"] == "measured" and 0.0 <= row["completion_mean_pct"] <= 100.0
        # Strict stops at the first conflict or wrong way as well, so it never exceeds lenient.
        assert row["completion_mean_pct"] <= row["lenient_mean_pct"] + 1e-9 and 0.0 <= row["conflict_pct"] <= 100.0
        assert row["controllability"] in (True, False) and row["continuity"] in (True, False)
    # No style input: crossed without measurement. One seed x 3 styles cannot show significance either.
    for name in ("bc", "gail"):
        assert table[name]["controllability"] is False and table[name]["controllability_reason"] == "no style input"
        assert table[name]["continuity"] is False
    assert table["stage"]["controllability"] is False
    safety = results["safety"]
    assert safety["methods"]["stage"]["overall"]["episodes"] == 9            # 3 scenarios x 3 styles
    assert safety["methods"]["cvae-discrete"]["overall"]["episodes"] == 9    # its classes -1/0/1
    assert safety["methods"]["bc"]["overall"]["episodes"] == 3               # once per scenario
    assert safety["methods"]["gail"]["overall"]["episodes"] == 3             # the same: no style input
    assert set(safety["scripted"]) == {"conservative", "normal", "aggressive"}
    for preset in safety["scripted"].values():  # the expert and its presets carry both rates too
        assert preset["overall"]["lenient_mean_pct"] is not None and preset["overall"]["conflict_pct"] is not None
    assert table["expert"]["lenient_mean_pct"] is not None
    assert sum(safety["expert"]["throttle_brake"]["fractions"]) == pytest.approx(1.0)
    assert set(results["behaviour"]) == {"left_turn", "right_turn", "straight"}
    assert set(results["behaviour"]["left_turn"]) == {"-1.00", "+0.00", "+1.00"}
    imitation = results["alignment"]["imitation"]
    assert len(imitation["episodes"]) == 3
    assert {m for e in imitation["episodes"] for m in e["methods"]} == {"stage", "cvae-discrete"}
    encoding = results["alignment"]["scripted_encoding"]
    assert set(encoding) == {"stage", "cvae-discrete", "bc-pref"}
    assert encoding["stage"]["pooled"]["n"] == 15  # 5 aggressiveness values x 3 scenarios
    assert len(results["targets"]) == 3

    episodes = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(episodes) == results["run"]["episodes"]
    replays = [e for e in episodes if e["tag"] == "imitation-replay"]
    assert replays and all(len(e["styles_applied"]) == e["summary"]["steps"] for e in replays)
    assert all(-1.0 <= s <= 1.0 for e in replays for s in e["styles_applied"])
    scripted = [e for e in episodes if e["tag"] == "scripted"]
    assert all(len(e["encoded"]["stage"]) == e["summary"]["steps"] for e in scripted)
    discrete = {v for e in scripted for v in e["encoded"]["cvae-discrete"]}
    assert discrete <= {-1.0, 0.0, 1.0}

    report = (out / "report.md").read_text()
    assert ("| Method | Style Controllability | Style Continuity | Average Completion Rate / % (strict) | "
            "ACR / % (lenient) | episodes with a conflict / % |") in report
    assert "| GAIL | ✘ | ✘ |" in report and "![style behaviour](style_behaviour.png)" in report

    # An existing report is not replaced without --overwrite.
    assert _eval("--checkpoint", str(baselines / "stage" / "last.pt"), "--out", str(out), "--seeds", "1") == 2
    err = capsys.readouterr().err.strip()
    assert "already holds a report" in err and "--overwrite" in err and len(err.splitlines()) == 1


def test_workers_give_the_same_results_as_serial(baselines, tmp_path):
    common = ["--baselines", str(baselines), "--variants", "stage,cvae-discrete", "--scenario", "straight",
              "--seeds", "2", "--styles", "-1", "1", "--max-steps", "15", "--imitation-episodes", "1"]
    assert _eval(*common, "--out", str(tmp_path / "serial")) == 0
    assert _eval(*common, "--out", str(tmp_path / "parallel"), "--workers", "2") == 0
    serial = json.loads((tmp_path / "serial" / "results.json").read_text())
    parallel = json.loads((tmp_path / "parallel" / "results.json").read_text())
    assert parallel["run"]["workers"] == 2
    assert _strip(serial) == _strip(parallel)
    lines = lambda name: [{k: v for k, v in json.loads(line).items() if k != "wall_s"}  # noqa: E731
                          for line in (tmp_path / name / "episodes.jsonl").read_text().splitlines()]
    assert lines("serial") == lines("parallel")


def test_failure_leaves_no_report_and_a_rerun_resumes(baselines, tmp_path, monkeypatch, capsys):
    out = tmp_path / "report"
    args = ["--checkpoint", str(baselines / "stage" / "last.pt"), "--out", str(out), "--scenario", "left_turn",
            "--seeds", "1", "--styles", "-1", "1", "--max-steps", "12", "--imitation-episodes", "1"]

    def broken(*_args, **_kwargs):
        raise RuntimeError("disk full while plotting")

    monkeypatch.setattr(plots, "throttle_brake", broken)
    with pytest.raises(RuntimeError):
        _eval(*args)
    assert not out.exists()  # nothing that looks like a finished report
    cached = list((tmp_path / ".report.partial" / "episodes").glob("*.json"))
    assert cached
    monkeypatch.undo()
    assert _eval(*args) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["run"]["episodes_cached"] == results["run"]["episodes"] == len(cached)
    assert not (tmp_path / ".report.partial").exists()
    # --overwrite replaces it (and only a directory that is a report).
    assert _eval(*args, "--overwrite") == 0
    assert (out / "report.md").is_file()


@pytest.mark.parametrize("case", ["missing_variant", "missing_checkpoint", "not_a_checkpoint", "wrong_variant",
                                  "unwritable_out", "foreign_out", "variants_without_dir", "bad_style",
                                  "unknown_scenario"])
def test_bad_input_is_one_line_and_writes_nothing(baselines, tmp_path, capsys, case):
    out = tmp_path / "report"
    partial = baselines.parent / "partial"
    if case == "missing_variant":
        partial.mkdir(exist_ok=True)
        if not (partial / "bc").exists():
            shutil.copytree(baselines / "bc", partial / "bc")
        args = ["--baselines", str(partial), "--variants", "bc,cvae"]
        expect = "has no cvae/best.pt or cvae/last.pt"
    elif case == "missing_checkpoint":
        args = ["--checkpoint", str(tmp_path / "nope.pt")]
        expect = "does not exist"
    elif case == "not_a_checkpoint":
        (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
        args = ["--checkpoint", str(tmp_path / "junk.pt")]
        expect = "junk.pt"
    elif case == "wrong_variant":
        args = ["--checkpoint", str(baselines / "bc" / "last.pt")]
        expect = "is a 'bc' checkpoint, expected 'stage'"
    elif case == "unwritable_out":
        (tmp_path / "a_file").write_text("x")
        out = tmp_path / "a_file" / "report"
        args = ["--checkpoint", str(baselines / "stage" / "last.pt")]
        expect = "cannot write the report"
    elif case == "foreign_out":
        out.mkdir()
        (out / "thesis.tex").write_text("precious")
        args = ["--checkpoint", str(baselines / "stage" / "last.pt"), "--overwrite"]
        expect = "not a stage-sumo eval report"
    elif case == "variants_without_dir":
        args = ["--variants", "bc"]
        expect = "--baselines"
    elif case == "bad_style":
        args = ["--checkpoint", str(baselines / "stage" / "last.pt"), "--styles", "-1", "3"]
        expect = "[-1, 1]"
    else:
        args = ["--checkpoint", str(baselines / "stage" / "last.pt"), "--scenario", "roundabout"]
        expect = "unknown scenario 'roundabout'"
    code = _eval(*args, "--out", str(out), "--seeds", "1", "--max-steps", "5")
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and expect in err, err
    if case == "foreign_out":
        assert (out / "thesis.tex").read_text() == "precious"
    elif case != "unwritable_out":
        assert not out.exists()


def test_training_seed_overlap_is_refused(baselines, capsys):
    """The tiny checkpoints were trained on synthetic episodes with seeds 0-5: evaluating seed 0 is refused."""
    from stage_sumo.evaluation import methods

    stage = methods.resolve_methods(str(baselines / "stage" / "last.pt"), None, None)
    with pytest.raises(UserError, match="seed 0 of 'left_turn' is in the training data"):
        methods.check_unseen(stage, ["left_turn"], [0, 100000])
    methods.check_unseen(stage, ["left_turn"], [100000])
    out = baselines.parent / "report_on_training_seeds"
    assert _eval("--checkpoint", str(baselines / "stage" / "last.pt"), "--out", str(out), "--seeds", "2",
                 "--first-seed", "0", "--max-steps", "5", "--scenario", "left_turn") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "in the training data" in err, err
    assert not out.exists()


def test_bundled_model_records_its_training_episodes():
    """The seed guard has teeth for the bundled model: its episodes (seeds hashed into 0-999,999) are recorded."""
    from stage_sumo.collect.runner import CollectConfig, plan_jobs
    from stage_sumo.checkpoints import BUNDLED_MODEL
    from stage_sumo.evaluation import methods

    seen = methods.training_episodes(BUNDLED_MODEL)
    summary = json.loads(BUNDLED_MODEL.with_suffix(".json").read_text())
    assert summary["data"]["counts"]["episodes"] == 2880  # the episodes it was trained/validated on...
    # ...and the 420 that only its warm starts' data held (training_state.inherited_episodes), as (scenario, seed):
    # one seed of a generated left turn was driven both by a scripted driver and by a policy (2,880 + 420 - 1)
    assert len(seen) == 3299
    first = plan_jobs(CollectConfig(driver="mixed", scenarios=("straight",), episodes=1, seed=0, out=BUNDLED_MODEL))[0]
    assert ("straight", first.seed) in seen  # the first episode of scripts/train_bundled_model.sh
    bundled = methods.resolve_methods(None, None, None)
    with pytest.raises(UserError, match="in the training data"):
        methods.check_unseen(bundled, ["straight"], [first.seed])
    methods.check_unseen(bundled, ["left_turn", "right_turn", "straight"], list(range(100000, 100020)))


def test_checkpoint_without_episode_record_is_refused(baselines, tmp_path):
    from stage_sumo.evaluation import methods
    from training.checkpoint import DIGEST_KEY, load_checkpoint, save_checkpoint

    payload = load_checkpoint(baselines / "stage" / "last.pt")
    payload.pop(DIGEST_KEY)
    payload["training_state"] = {"step": payload["training_state"]["step"]}
    stripped = save_checkpoint(tmp_path / "stripped.pt", payload)
    stage = methods.resolve_methods(str(stripped), None, None)
    with pytest.raises(UserError, match="does not record the episodes"):
        methods.check_unseen(stage, ["left_turn"], [100000])


def test_prepare_output_checks(tmp_path):
    staging = pipeline.prepare_output(tmp_path / "new", overwrite=False, fresh=False)
    assert staging == tmp_path / ".new.partial" and staging.is_dir()
    (tmp_path / "file").write_text("x")
    with pytest.raises(UserError, match="is a file"):
        pipeline.prepare_output(tmp_path / "file", overwrite=True, fresh=False)
    empty = tmp_path / "empty"
    empty.mkdir()
    pipeline.prepare_output(empty, overwrite=False, fresh=False)  # an empty directory is fine


def test_train_baselines_reads_the_dataset_once_and_trains_as_a_lone_run(tmp_path, monkeypatch):
    """Every variant trains on one in-memory copy of the episodes, and gets the weights a lone
    `stage-sumo train` of that variant gets (the shared copy is not changed by a run)."""
    import torch

    import training.data
    import training.train
    from stage_sumo.evaluation.baselines import train_baselines
    from training.checkpoint import load_checkpoint
    from training.configuration import StageConfig
    from training.synthetic import write_synthetic_data
    from training.train import train

    data = write_synthetic_data(tmp_path / "synthetic", episodes=6, steps=40)
    reads = []
    real = training.data.load_episode_dataset
    for module in (training.data, training.train):  # wherever it is called from
        monkeypatch.setattr(module, "load_episode_dataset", lambda d: reads.append(d) or real(d))
    train_baselines(str(data.data_dir), str(data.pairs_path), str(tmp_path / "baselines"), "tiny", max_steps=2,
                    variants=["stage", "bc", "cvae-discrete"], progress=False)
    assert len(reads) == 1
    monkeypatch.undo()
    config = StageConfig.from_dict({**StageConfig.preset("tiny").to_dict(), "variant": "cvae-discrete",
                                    "max_steps": 2})
    train(data.data_dir, data.pairs_path, tmp_path / "alone", config, progress=False)
    shared = load_checkpoint(tmp_path / "baselines" / "cvae-discrete" / "last.pt")["model_state"]
    alone = load_checkpoint(tmp_path / "alone" / "last.pt")["model_state"]
    assert shared.keys() == alone.keys()
    assert all(torch.equal(shared[k], alone[k]) for k in shared)


def test_train_baselines_trains_skips_and_resumes(tmp_path, capsys):
    from training.checkpoint import load_checkpoint
    from training.synthetic import write_synthetic_data

    data = write_synthetic_data(tmp_path / "synthetic", episodes=6, steps=40)
    out = tmp_path / "baselines"
    args = ["--train-baselines", "--data", str(data.data_dir), "--pairs", str(data.pairs_path), "--out", str(out),
            "--config", "tiny", "--variants", "stage,bc", "--max-steps", "2"]
    assert _eval(*args) == 0
    for variant in ("stage", "bc"):
        payload = load_checkpoint(out / variant / "last.pt")
        assert payload["variant"] == variant and payload["training_state"]["step"] == 2
    manifest = json.loads((out / "baselines.json").read_text())
    assert set(manifest["variants"]) == {"stage", "bc"}
    assert manifest["variants"]["stage"]["config"]["seed"] == manifest["variants"]["bc"]["config"]["seed"]
    capsys.readouterr()
    assert _eval(*args) == 0
    assert capsys.readouterr().out.count("skipped") == 2
    assert _eval(*args[:-1], "3") == 0
    assert "resuming from step 2" in capsys.readouterr().out
    assert load_checkpoint(out / "bc" / "last.pt")["training_state"]["step"] == 3
    assert _eval("--train-baselines", "--data", str(data.data_dir), "--out", str(out)) == 2
    assert "--pairs" in capsys.readouterr().err
