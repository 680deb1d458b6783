"""The methods under comparison: which checkpoint each is, checked before any episode runs.

Everything that can make an evaluation fail late (a missing file, a checkpoint of the wrong
variant, an observation spec this simulator cannot produce, seeds that were training data)
is found here, up front, as a one-line UserError.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

from stage_sumo.collect.format import EPISODE_ID_RE
from stage_sumo.errors import UserError

BASELINE_VARIANTS = ("bc", "cvae", "cvae-discrete", "bc-pref")
"""What `--baselines DIR` evaluates by default; `stage` may be named too (then DIR/stage is the STAGE row)."""

ONLINE_VARIANTS = ("gail",)
"""Variants trained online in the simulator (`stage-sumo gail`): named explicitly in --variants."""

ALL_VARIANTS = ("stage", *BASELINE_VARIANTS, *ONLINE_VARIANTS)

LABELS = {
    "bc": "BC (DETR-style)",
    "gail": "GAIL",
    "cvae": "CVAE",
    "cvae-discrete": "CVAE+Discrete Style",
    "bc-pref": "BC+Preference Style",
    "stage": "STAGE",
    "expert": "Expert driver (scripted `normal`)",
}
"""The paper's row names (Table I)."""

TABLE_ORDER = ("bc", "gail", "cvae", "cvae-discrete", "bc-pref", "stage", "expert")


@dataclass(frozen=True)
class Method:
    """One policy to evaluate.

    name: the variant name, the key everywhere in results.json.
    checkpoint: the file it is loaded from (in every worker process).
    sha256: the checkpoint's content digest: cached episodes are reused only for the same weights.
    style_kind: "continuous", "discrete" or "none" (from the checkpoint's style calibration).
    observation_shapes: the observation spec's shapes, to build observations for it.
    """

    name: str
    checkpoint: str
    sha256: str
    style_kind: str
    observation_shapes: tuple[tuple[str, tuple[int, ...]], ...]

    @property
    def has_style(self) -> bool:
        return self.style_kind != "none"

    @property
    def has_encoder(self) -> bool:
        return self.style_kind in ("continuous", "discrete")

    @property
    def label(self) -> str:
        return LABELS.get(self.name, self.name)


def portable_checkpoint_path(checkpoint: str | Path, report_dir: Path) -> str:
    """How a report names a checkpoint: `bundled:stage_cpu.pt`, or the path relative to the report directory.

    Never the absolute path: a committed report must not carry the machine it ran on (the sha256
    beside it identifies the weights).
    """
    from stage_sumo.checkpoints import BUNDLED_MODEL

    path = Path(checkpoint).resolve()
    if path == BUNDLED_MODEL.resolve():
        return f"bundled:{BUNDLED_MODEL.name}"
    return Path(os.path.relpath(path, Path(report_dir).resolve())).as_posix()


def file_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def training_episodes(path: Path) -> set[tuple[str, int]]:
    """(scenario, seed) of every episode the checkpoint was trained or validated on (from its episode ids).

    Every checkpoint records its episode ids (`training.checkpoint.SEEN_EPISODE_KEYS`, a warm start's
    inherited ones among them; kept by scripts/bundle_model.py too); one that does not cannot be checked,
    so it is refused rather than trusted.
    """
    from training.checkpoint import load_checkpoint

    state = load_checkpoint(path).get("training_state", {}) or {}
    if "train_episodes" not in state:
        raise UserError(f"{path} does not record the episodes it was trained on, so its evaluation seeds cannot be "
                        "checked as unseen; re-bundle it with scripts/bundle_model.py or retrain it")
    return _episode_keys(state)


def rollout_seed_range(path: Path) -> tuple[int, int] | None:
    """[low, high) of the seeds an online method (GAIL) drove its own training episodes with, or None."""
    from training.checkpoint import load_checkpoint

    value = (load_checkpoint(path).get("training_state", {}) or {}).get("rollout_seed_range")
    return (int(value[0]), int(value[1])) if value else None


def _episode_keys(state: dict) -> set[tuple[str, int]]:
    from training.checkpoint import seen_episode_ids

    seen = set()
    for episode_id in seen_episode_ids(state):
        match = EPISODE_ID_RE.match(episode_id)
        if match:
            seen.add((match["scenario"], int(match["seed"])))
    return seen


def load_method(path: Path, expected_variant: str) -> Method:
    """Check that `path` is a usable checkpoint of `expected_variant` and describe it."""
    from stage_sumo.checkpoints import load_policy_or_fail
    from stage_sumo.observations import observation_config_for

    policy = load_policy_or_fail(str(path))
    if policy.variant != expected_variant:
        raise UserError(f"{path} is a '{policy.variant}' checkpoint, expected '{expected_variant}'")
    observation_config_for(policy.observation_spec)  # raises if this simulator cannot produce its inputs
    kind = str(policy.style_calibration.get("kind", "none"))
    shapes = tuple((name, tuple(int(v) for v in entry["shape"])) for name, entry in policy.observation_spec.items())
    return Method(expected_variant, str(Path(path).resolve()), file_digest(Path(path)), kind, shapes)


def baseline_checkpoint(directory: Path, variant: str) -> Path:
    """DIR/<variant>/best.pt, else DIR/<variant>/last.pt (as `--train-baselines` writes them)."""
    for name in ("best.pt", "last.pt"):
        path = directory / variant / name
        if path.is_file():
            return path
    raise UserError(f"baseline directory '{directory}' has no {variant}/best.pt or {variant}/last.pt "
                    f"(train it with `stage-sumo eval --train-baselines`, or leave '{variant}' out of --variants)")


def resolve_methods(checkpoint: str | None, baselines: str | None, variants: list[str] | None) -> list[Method]:
    """The STAGE checkpoint (or the bundled model) plus the named baselines, all checked."""
    if variants is not None and baselines is None:
        raise UserError("--variants names baselines; give their directory with --baselines DIR")
    names = list(variants) if variants is not None else (list(BASELINE_VARIANTS) if baselines else [])
    unknown = [v for v in names if v not in ALL_VARIANTS]
    if unknown:
        raise UserError(f"unknown variant '{unknown[0]}' in --variants (choose from {', '.join(ALL_VARIANTS)})")
    if len(set(names)) != len(names):
        raise UserError(f"--variants repeats a variant: {','.join(names)}")
    if "stage" in names and checkpoint:
        raise UserError("STAGE is given twice: --checkpoint and 'stage' in --variants; keep one")
    # Every file is located before any is loaded: a missing one is reported without waiting for the others.
    paths = {}
    if baselines:
        directory = Path(baselines)
        if not directory.is_dir():
            raise UserError(f"baseline directory '{directory}' does not exist")
        paths = {variant: baseline_checkpoint(directory, variant) for variant in names}
    methods = []
    if "stage" not in names:
        methods.append(load_method(Path(checkpoint), "stage") if checkpoint else _bundled())
    methods += [load_method(path, variant) for variant, path in paths.items()]
    order = {name: k for k, name in enumerate(ALL_VARIANTS)}
    return sorted(methods, key=lambda m: order[m.name])


def _bundled() -> Method:
    from stage_sumo.checkpoints import BUNDLED_MODEL, load_policy_or_fail

    load_policy_or_fail(None)  # the one-line "no bundled model, pass --checkpoint" error
    return load_method(BUNDLED_MODEL, "stage")


def check_unseen(methods: list[Method], scenarios: list[str], seeds: list[int]) -> None:
    """Fail if an evaluation seed of a scenario was in a checkpoint's training or validation data, or if a
    generated map the evaluation drives (`<family>_random`) was (as `<family>_random` or as a map folder).

    The one guard against evaluating on training data: episode seeds are hashed into 0-999,999
    (`collect.format.episode_seed`), so no seed range is safe by itself; the checkpoint's own
    episode ids decide.
    """
    from stage_sumo.scenarios.resolve import RANDOM, map_identity

    wanted = {(s, seed) for s in scenarios for seed in seeds}
    wanted_maps = {map_identity(s, seed) for s in scenarios if s.endswith(f"_{RANDOM}") for seed in seeds}
    for method in methods:
        seed_range = rollout_seed_range(Path(method.checkpoint))
        inside = [seed for seed in seeds if seed_range and seed_range[0] <= seed < seed_range[1]]
        if inside:
            raise UserError(f"seed {inside[0]} is in the range of {method.checkpoint}'s own training rollouts "
                            f"[{seed_range[0]}, {seed_range[1]}); choose another --first-seed")
        trained = training_episodes(Path(method.checkpoint))
        overlap = sorted(wanted & trained)
        if overlap:
            scenario, seed = overlap[0]
            raise UserError(f"seed {seed} of '{scenario}' is in the training data of {method.checkpoint} "
                            f"({len(overlap)} overlapping episodes); choose another --first-seed")
        maps = sorted(wanted_maps & {map_identity(s, seed) for s, seed in trained})
        if maps:
            raise UserError(f"generated map '{maps[0]}' is in the training data of {method.checkpoint} "
                            f"({len(maps)} overlapping maps); choose another --first-seed")
