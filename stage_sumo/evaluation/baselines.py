"""`stage-sumo eval --train-baselines`: every variant on the same data, config, budget and seed.

The comparison table is only fair when the variants differ in nothing but the variant: one
dataset, one pairs file, one config (only `variant` overridden), the same number of optimiser
steps and the same seed. Each variant goes to DIR/<variant>/ (best.pt, last.pt, metrics.jsonl),
the layout `stage-sumo eval --baselines DIR` reads. A variant already trained to the budget is
skipped, one trained part-way is resumed (`--resume` semantics: bit-exact continuation), so an
interrupted run is simply run again.

`gail` (named in --variants; it is not a default: it drives the simulator for its whole budget)
is trained by `stage-sumo gail` on the same data and seed into DIR/gail/, warm-started from
DIR/bc/ when that variant is in the same directory (else it trains its own BC warm start), with
`gail_env_steps` simulator steps.
"""

from __future__ import annotations

import json
from pathlib import Path

from stage_sumo.files import write_json_atomic
from stage_sumo.errors import UserError
from stage_sumo.evaluation.methods import ALL_VARIANTS, ONLINE_VARIANTS

MANIFEST = "baselines.json"
"""DIR/baselines.json: what was trained, from what, with which config (written after every variant)."""


def _config(spec: str | None, variant: str, max_steps: int | None, seed: int | None):
    from training.configuration import StageConfig, load_config

    config = load_config(spec)
    overrides = {"variant": variant}
    if max_steps is not None:
        overrides["max_steps"] = max_steps
    if seed is not None:
        overrides["seed"] = seed
    return StageConfig.from_dict({**config.to_dict(), **overrides}, source="command line")


def _trained_step(path: Path, variant: str) -> int | None:
    """The step of an existing last.pt (None when absent); an error if it is another variant."""
    from training.checkpoint import load_checkpoint

    if not path.is_file():
        return None
    payload = load_checkpoint(path)
    if payload.get("variant") != variant:
        raise UserError(f"{path} holds a '{payload.get('variant')}' checkpoint, not '{variant}'; "
                        "move it away or pass --overwrite")
    return int(payload["training_state"]["step"])


def _train_gail(data_dir: str, out: Path, config_spec: str | None, seed: int | None, env_steps: int | None,
                overwrite: bool, progress: bool) -> dict:
    from stage_sumo.gail.config import GailConfig
    from stage_sumo.gail.train import LAST_CHECKPOINT as GAIL_LAST, train_gail
    from training.train import BEST_CHECKPOINT

    values = GailConfig().to_dict()
    if env_steps is not None:
        values["total_env_steps"] = env_steps
    if seed is not None:
        values["seed"] = seed
    config = GailConfig.from_dict(values)
    target = out / "gail"
    warm_start = out / "bc" / BEST_CHECKPOINT
    if not warm_start.is_file():
        warm_start = out / "bc" / "last.pt"
    step = None if overwrite else _trained_step(target / GAIL_LAST, "gail")
    if step is not None and step >= config.total_env_steps:
        print(f"gail: already trained to {step} env steps, skipped", flush=True)
    else:
        print(f"gail: {'resuming' if step is not None else 'training'} to {config.total_env_steps} env steps "
              f"({target})", flush=True)
        train_gail(data_dir, target, config, network_spec=config_spec,
                   warm_start=str(warm_start) if warm_start.is_file() else None, resume=step is not None,
                   overwrite=overwrite, progress=progress)
    return {"dir": "gail", "gail_config": config.to_dict()}


def train_baselines(data_dir: str, pairs: str, out_dir: str, config_spec: str | None = None,
                    max_steps: int | None = None, seed: int | None = None, variants: list[str] | None = None,
                    overwrite: bool = False, progress: bool = True, gail_env_steps: int | None = None) -> dict:
    from training.data import load_episode_dataset
    from training.errors import TrainingError
    from training.train import LAST_CHECKPOINT, train

    variants = list(variants or [v for v in ALL_VARIANTS if v not in ONLINE_VARIANTS])
    unknown = [v for v in variants if v not in ALL_VARIANTS]
    if unknown:
        raise UserError(f"unknown variant '{unknown[0]}' (choose from {', '.join(ALL_VARIANTS)})")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"cannot create '{out}': {err.strerror or err}") from None
    manifest_path = out / MANIFEST
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() and not overwrite else {}
    manifest.update({"data_dir": str(Path(data_dir).resolve()), "pairs": str(Path(pairs).resolve()),
                     "config": config_spec or "cpu"})
    manifest.setdefault("variants", {})
    dataset = None  # read on the first variant that trains, then shared: every variant sees the same episodes
    try:
        for variant in sorted(variants, key=lambda v: v in ONLINE_VARIANTS):  # gail after bc, its warm start
            if variant in ONLINE_VARIANTS:
                manifest["variants"][variant] = _train_gail(data_dir, out, config_spec, seed, gail_env_steps,
                                                            overwrite, progress)
                write_json_atomic(manifest_path, manifest)
                continue
            config = _config(config_spec, variant, max_steps, seed)
            target = out / variant
            step = None if overwrite else _trained_step(target / LAST_CHECKPOINT, variant)
            if step is not None and step >= config.max_steps:
                print(f"{variant}: already trained to step {step}, skipped", flush=True)
            else:
                action = "resuming from step %d" % step if step is not None else "training"
                print(f"{variant}: {action} to step {config.max_steps} ({target})", flush=True)
                if dataset is None:
                    dataset = load_episode_dataset(data_dir)
                train(data_dir, pairs, target, config, resume=step is not None, overwrite=overwrite,
                      progress=progress, dataset=dataset)
            manifest["variants"][variant] = {"dir": variant, "config": config.to_dict()}
            write_json_atomic(manifest_path, manifest)
    except TrainingError as err:
        raise UserError(str(err).strip().splitlines()[0]) from None
    return manifest
