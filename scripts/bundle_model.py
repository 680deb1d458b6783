"""Copy a trained checkpoint into the package as the bundled default model, with a summary.

    python scripts/bundle_model.py RUN_DIR [CKPT_DIR [PAIRS_DIR]]

RUN_DIR holds data/ (stage-sumo collect), pairs/ (stage-sumo score) and ckpt/ (stage-sumo train);
CKPT_DIR / PAIRS_DIR name other ones (the last DAgger round's). CKPT_DIR/selection.json, when
`stage-sumo select` wrote it, goes into the summary.
The optimiser state is dropped (it is only needed to resume), which keeps the package small; the
episode ids it was trained and validated on are kept, so `stage-sumo eval` can refuse seeds the
model has seen. stage_cpu.json records what the model was trained on and how well it did.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from training.checkpoint import DIGEST_KEY, SEEN_EPISODE_KEYS, load_checkpoint, save_checkpoint

MODELS = Path(__file__).resolve().parent.parent / "stage_sumo" / "models"
KEPT_TRAINING_STATE = ("step", *SEEN_EPISODE_KEYS, "interpolated_from")
"""What the bundled model keeps of `training_state`: its step, the episodes it saw (the seed guard's input) and,
for weights interpolated between two checkpoints (`training.interpolate`), which two and how."""


def main(run_dir: str, ckpt_dir: str | None = None, pairs_dir: str | None = None) -> None:
    run = Path(run_dir)
    ckpt = Path(ckpt_dir) if ckpt_dir else run / "ckpt"
    pairs = Path(pairs_dir) if pairs_dir else run / "pairs"
    payload = load_checkpoint(ckpt / "best.pt")
    payload.pop(DIGEST_KEY)
    state = payload["training_state"]
    payload["training_state"] = {key: state[key] for key in KEPT_TRAINING_STATE if key in state}
    save_checkpoint(MODELS / "stage_cpu.pt", payload)
    manifest = _trained_on(json.loads((run / "data" / "manifest.json").read_text()), payload["training_state"])
    metrics = [json.loads(line) for line in (ckpt / "metrics.jsonl").read_text().splitlines() if line]
    summary = {
        "checkpoint": "stage_cpu.pt",
        "variant": payload["variant"],
        "training_step": payload["training_state"]["step"],
        "validation_metrics": payload.get("metrics"),
        "data": {k: manifest.get(k) for k in ("scenarios", "drivers", "counts")},
        "seeds": [min(manifest["seeds"]), max(manifest["seeds"])],
        "pairs_file_rows": None,
        "last_logged": metrics[-1] if metrics else None,
        "reproduce": "scripts/train_bundled_model.sh",
        "executed_actions": _executed_counts(manifest),
    }
    if "interpolated_from" in payload["training_state"]:
        summary["interpolated_from"] = payload["training_state"]["interpolated_from"]
    selection = ckpt / "selection.json"
    if selection.is_file():
        report = json.loads(selection.read_text())
        summary["closed_loop_selection"] = {k: report.get(k) for k in ("criterion", "seeds", "styles", "best")}
    final = run / "final" / "selection.json"  # the rounds compared with one another (train_bundled_model.sh)
    if final.is_file():
        report = json.loads(final.read_text())
        summary["rounds_compared"] = {k: report.get(k) for k in ("criterion", "seeds", "styles", "scenarios")}
        summary["rounds_compared"]["candidates"] = [
            {k: row[k] for k in ("checkpoint", "acr_pct", "by_scenario_pct", "outcomes", "episodes")}
            for row in report["candidates"]]
    try:
        import pandas as pd

        summary["pairs_file_rows"] = int(len(pd.read_parquet(pairs / "pairs.parquet", columns=["label"])))
    except Exception:  # the summary is informative; the model is what matters
        pass
    (MODELS / "stage_cpu.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"bundled {ckpt / 'best.pt'} -> {MODELS / 'stage_cpu.pt'}")


def _trained_on(manifest: dict, state: dict) -> dict:
    """The manifest restricted to the episodes the checkpoint was trained and validated on.

    A later DAgger round may have added episodes to the dataset after this checkpoint was trained
    (bundling an earlier round's best.pt): the summary must describe the model, not the folder.
    """
    seen = set(state["train_episodes"]) | set(state["val_episodes"])
    episodes = [entry for entry in manifest["episodes"] if entry["episode_id"] in seen]
    outcomes: dict[str, int] = {}
    for entry in episodes:
        outcomes[entry["outcome"]] = outcomes.get(entry["outcome"], 0) + 1
    counts = {"episodes": len(episodes), "steps": sum(int(entry["steps"]) for entry in episodes), "outcomes": outcomes}
    return {**manifest, "episodes": episodes, "counts": counts,
            "drivers": sorted({entry["driver"] for entry in episodes}),
            "scenarios": sorted({entry["scenario"] for entry in episodes}),
            "seeds": [entry["seed"] for entry in episodes]}


def _executed_counts(manifest: dict) -> dict:
    """Rows per executed-action kind (label / perturbed / policy) over the training data."""
    counts: dict[str, int] = {}
    for entry in manifest["episodes"]:
        for kind, n in (entry.get("executed_actions") or {"label": entry["steps"]}).items():
            counts[kind] = counts.get(kind, 0) + int(n)
    return counts


if __name__ == "__main__":
    main(*(sys.argv[1:4] if len(sys.argv) > 1 else ["runs/bundled"]))
