"""The GAIL loop: rollouts in SUMO, a discriminator step, a PPO step; checkpoints the policy driver loads.

`train_gail()` reads top to bottom: checks, demonstrations, the network (warm-started from BC,
or fresh), the discriminator, the simulators, PPO; then one loop per rollout:

  1. PPO collects `rollout_steps` x `num_envs` steps; the wrapper pays the discriminator's reward
     (training/adversarial.py: r = logit, absorbing states at episode ends);
  2. the discriminator is measured on that fresh rollout against expert samples (its accuracy
     in metrics.jsonl and the summary), then trained on it (`disc_updates_per_rollout` steps);
  3. PPO updates the policy on the rollout;
  4. a metrics line, and every `checkpoint_interval_rollouts` rollouts last.pt.

last.pt is an ordinary `stage-sumo-checkpoint` (variant `gail`, the BC network's weights with
PPO's action head as its control head, style kind "none"), so `stage-sumo drive --checkpoint`
and `stage-sumo eval --baselines` load it like any other; its `training_state` also holds PPO's
and the discriminator's weights and optimisers, for `--resume`.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from stage_sumo.errors import UserError
from stage_sumo.files import write_json_atomic
from stage_sumo.gail.config import RESUMABLE_FIELDS, GailConfig

LAST_CHECKPOINT = "last.pt"
METRICS_FILE = "metrics.jsonl"
SUMMARY_FILE = "summary.json"
WARM_START_DIR = "warm_start"
"""OUT/warm_start/: the BC run `stage-sumo gail` trains itself when no --warm-start is given."""


def _fail(err: Exception) -> UserError:
    return UserError(str(err).strip().splitlines()[0])


def _check_out_dir(out_dir: Path, resume: bool, overwrite: bool) -> dict | None:
    """The checkpoint to resume (or None); refuses to overwrite a run or resume another variant's checkpoint."""
    from training.checkpoint import load_checkpoint
    from training.errors import TrainingError

    path = out_dir / LAST_CHECKPOINT
    if resume and overwrite:
        raise UserError("--resume and --overwrite contradict each other; pick one")
    if not resume:
        if path.exists() and not overwrite:
            raise UserError(f"{out_dir}: already holds {LAST_CHECKPOINT}; pass --resume to continue it or "
                            "--overwrite to start again")
        return None
    if not path.is_file():
        raise UserError(f"{path}: nothing to resume (run without --resume first)")
    try:
        saved = load_checkpoint(path)
    except TrainingError as err:
        raise _fail(err) from None
    if saved.get("variant") != "gail" or "gail_config" not in (saved.get("training_state") or {}):
        raise UserError(f"{path} is a '{saved.get('variant')}' checkpoint, not a GAIL run; --resume continues "
                        "a run of `stage-sumo gail` (train the others with `stage-sumo train`)")
    return saved


def _resumed_config(saved: dict, config: GailConfig, path: Path) -> GailConfig:
    previous = GailConfig.from_dict(saved["training_state"]["gail_config"])
    for name, value in config.to_dict().items():
        if name not in RESUMABLE_FIELDS and name != "bc_warm_start" and previous.to_dict()[name] != value:
            raise UserError(f"{path}: GAIL field '{name}' is {previous.to_dict()[name]!r} in the checkpoint but "
                            f"{value!r} now; resume with the same settings")
    return GailConfig.from_dict({**previous.to_dict(), **{k: getattr(config, k) for k in RESUMABLE_FIELDS}})


def _network(data_dir: Path, dataset, out_dir: Path, config: GailConfig, network_spec: str | None,
             warm_start: str | None, saved: dict | None, progress: bool):
    """(StageConfig, Normalizer, model weights or None, warm-start path or None)."""
    from training.checkpoint import checkpoint_config_values, load_checkpoint
    from training.configuration import StageConfig, load_config
    from training.processing import Normalizer
    from training.train import BEST_CHECKPOINT, LAST_CHECKPOINT as BC_LAST, train

    if saved is not None:
        state = saved["training_state"]
        return (StageConfig.from_dict(checkpoint_config_values(saved), source="checkpoint"),
                Normalizer.from_state_dict(saved["normalization"]), None, state.get("warm_start"))
    if config.bc_warm_start and warm_start is None:
        bc_dir = out_dir / WARM_START_DIR
        # GAIL's actor squashes the control head (training.modeling.squash_controls): its BC start must too
        bc_config = StageConfig.from_dict({**load_config(network_spec).to_dict(), "variant": "bc",
                                           "normalize_controls": False,
                                           "max_steps": config.bc_steps, "seed": config.seed,
                                           "num_threads": max(torch.get_num_threads(), 1)}, source="warm start")
        done = (bc_dir / BC_LAST).is_file() and int(load_checkpoint(bc_dir / BC_LAST)["training_state"]["step"]) \
            >= config.bc_steps
        if not done:
            print(f"warm start: training BC for {config.bc_steps} steps in {bc_dir}", flush=True)
            train(data_dir, None, bc_dir, bc_config, resume=(bc_dir / BC_LAST).is_file(), progress=progress)
        warm_start = str(bc_dir / (BEST_CHECKPOINT if (bc_dir / BEST_CHECKPOINT).is_file() else BC_LAST))
    if config.bc_warm_start:
        payload = load_checkpoint(warm_start)
        if payload.get("variant") != "bc":
            raise UserError(f"--warm-start {warm_start} is a '{payload.get('variant')}' checkpoint; GAIL starts "
                            "from a 'bc' one (`stage-sumo train DATA --variant bc`)")
        if "controls" in payload["normalization"]:
            raise UserError(f"--warm-start {warm_start} learnt standardised controls; GAIL's actor needs bounded "
                            "ones: train the bc checkpoint with `normalize_controls: false` in its --config")
        if payload["observation_spec"] != dataset.observation_spec:
            raise UserError(f"--warm-start {warm_start} was trained on other observations than {data_dir}")
        network = StageConfig.from_dict({**checkpoint_config_values(payload), "variant": "gail", "dropout": 0.0},
                                        source=warm_start)
        return network, Normalizer.from_state_dict(payload["normalization"]), payload["model_state"], warm_start
    # dropout 0: PPO's probability ratios must compare the same function in rollouts and updates
    network = StageConfig.from_dict({**load_config(network_spec).to_dict(), "variant": "gail", "dropout": 0.0,
                                     "normalize_controls": False, "seed": config.seed}, source="network config")
    arrays = dataset.gather(np.arange(dataset.num_samples), images=False)
    normalizer = Normalizer.fit(arrays["observation"], dataset.observation_spec, arrays["trajectory"],
                                arrays["trajectory_valid"], network.min_std)
    return network, normalizer, None, None


def _expert_absorbing_share(dataset) -> np.ndarray:
    """Share of the expert's samples (transitions + one absorbing state per ended episode) per absorbing kind."""
    from stage_sumo.gail.envs import absorbing_kind
    from training.adversarial import ABSORBING_KINDS

    counts = np.zeros(len(ABSORBING_KINDS))
    for entry in dataset.manifest["episodes"]:
        kind = absorbing_kind(entry.get("outcome"))
        if kind is not None and str(entry["episode_id"]) in dataset.episode_ids:
            counts[ABSORBING_KINDS.index(kind)] += 1
    return counts / (dataset.num_samples + counts.sum())


def _scenarios(config: GailConfig, dataset) -> list[str]:
    from stage_sumo.scenarios import resolve_scenario

    names = list(config.scenarios) or sorted({str(e.get("scenario")) for e in dataset.manifest["episodes"]
                                              if e.get("scenario")})
    if not names:
        raise UserError("the demonstrations name no scenario; pass --scenario")
    for name in names:
        resolve_scenario(name)  # a one-line UserError for an unknown one (labels of generated maps resolve)
    return names


def _export_model_state(policy) -> dict[str, torch.Tensor]:
    """The BC-layout weights the inference API loads: PPO's action head becomes the control head."""
    model = policy.features_extractor.features.model
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    state["control_head.weight"] = policy.action_net.weight.detach().cpu().clone()
    state["control_head.bias"] = policy.action_net.bias.detach().cpu().clone()
    return state


def train_gail(data_dir: str | Path, out_dir: str | Path, config: GailConfig, *, network_spec: str | None = None,
               warm_start: str | None = None, resume: bool = False, overwrite: bool = False,
               progress: bool = True, max_wall_time_s: float | None = None) -> dict[str, Any]:
    """Train (or continue) a GAIL policy; writes OUT/last.pt, OUT/metrics.jsonl, OUT/summary.json."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import set_random_seed

    from stage_sumo.gail.envs import ROLLOUT_SEED_HIGH, ROLLOUT_SEED_LOW, GailRewardVecEnv, make_vec_env
    from stage_sumo.gail.policy import StageActorCriticPolicy, policy_kwargs
    from training.adversarial import ActorCriticFeatures, Discriminator, gail_reward, normalize, train_discriminator
    from training.checkpoint import save_checkpoint
    from training.data import load_episode_dataset
    from training.errors import TrainingError
    from training.modeling import StagePolicyModel

    data_dir, out_dir = Path(data_dir), Path(out_dir)
    saved = _check_out_dir(out_dir, resume, overwrite)
    if saved is not None:
        config = _resumed_config(saved, config, out_dir / LAST_CHECKPOINT)
    state = saved["training_state"] if saved is not None else {}
    if max_wall_time_s is not None and not max_wall_time_s > 0:
        raise UserError(f"--max-wall-time must be > 0 seconds, got {max_wall_time_s}")
    try:
        dataset = load_episode_dataset(data_dir)
        network, normalizer, weights, warm_start = _network(data_dir, dataset, out_dir, config, network_spec,
                                                            warm_start, saved, progress)
    except TrainingError as err:
        raise _fail(err) from None
    if saved is not None and sorted(state["train_episodes"]) != sorted(dataset.episode_ids):
        raise UserError(f"{data_dir}: not the demonstrations the checkpoint was trained on; resume with the same data")
    scenarios = _scenarios(config, dataset)
    set_random_seed(config.seed)

    # --- expert samples for the discriminator (vector observations, normalised once; controls)
    model = StagePolicyModel(network, dataset.observation_spec)
    if weights is not None:
        model.load_state_dict(weights)
    discriminator = Discriminator(model.vector_shapes, config.disc_hidden_dim, config.disc_layers)
    disc_optimizer = torch.optim.Adam(discriminator.parameters(), lr=config.disc_learning_rate)
    expert_observation = normalize(normalizer, {name: torch.from_numpy(dataset.observations[name])
                                                for name in discriminator.vector_features})
    expert_controls = torch.from_numpy(dataset.controls)
    expert_absorbing = torch.from_numpy(_expert_absorbing_share(dataset)).float()

    # --- generator: PPO over the simulators, acting in raw control space
    features = ActorCriticFeatures(model, normalizer, config.value_hidden_dim)
    venv = GailRewardVecEnv(make_vec_env(scenarios, config.num_envs, config.seed, state.get("episodes_started"),
                                         dataset.observation_spec),
                            discriminator, normalizer, config.gamma, config.raw_action_limit, config.reward_clip)
    try:
        ppo = PPO(StageActorCriticPolicy, venv, learning_rate=config.learning_rate, n_steps=config.rollout_steps,
                  batch_size=config.ppo_batch_size, n_epochs=config.ppo_epochs, gamma=config.gamma,
                  gae_lambda=config.gae_lambda, clip_range=config.clip_range, ent_coef=config.entropy_coef,
                  vf_coef=config.value_coef, max_grad_norm=config.max_grad_norm, target_kl=config.target_kl,
                  device="cpu", verbose=0,
                  policy_kwargs=policy_kwargs(features, math.log(config.initial_action_std)))
        with torch.no_grad():  # the action head starts as the network's control head (BC's, when warm-started)
            ppo.policy.action_net.load_state_dict(model.control_head.state_dict())
        env_steps, rollout, wall_time_s = 0, 0, 0.0
        if saved is not None:
            ppo.policy.load_state_dict(state["ppo_policy"])
            ppo.policy.optimizer.load_state_dict(state["ppo_optimizer"])
            discriminator.load_state_dict(state["discriminator"])
            disc_optimizer.load_state_dict(state["discriminator_optimizer"])
            torch.set_rng_state(state["torch_rng"])
            env_steps, rollout, wall_time_s = int(state["env_steps"]), int(state["rollouts"]), float(state["wall_time_s"])
        ppo.num_timesteps = env_steps
        _, callback = ppo._setup_learn(config.total_env_steps, None, reset_num_timesteps=False)
        out_dir.mkdir(parents=True, exist_ok=True)
        metrics_path = out_dir / METRICS_FILE
        _restart_metrics(metrics_path, rollout if saved is not None else None)
        last_record: dict[str, Any] = dict(saved["metrics"]) if saved is not None else {}
        bar = tqdm(total=config.total_env_steps, initial=min(env_steps, config.total_env_steps), unit="step",
                   desc="gail", disable=not progress, dynamic_ncols=True)
        session_start = time.perf_counter()
        session_wall_start = wall_time_s
        expert_count = expert_controls.shape[0]
        written = False

        def payload() -> dict[str, Any]:
            return {
                "variant": "gail",
                "config": network.to_dict(),
                "observation_spec": dataset.observation_spec,
                "chunk_size": network.chunk_size,
                "normalization": normalizer.state_dict(),
                "style_calibration": {"kind": "none"},
                "model_state": _export_model_state(ppo.policy),
                "training_state": {
                    "step": env_steps, "env_steps": env_steps, "rollouts": rollout, "wall_time_s": wall_time_s,
                    "gail_config": config.to_dict(),
                    "ppo_policy": {k: v.detach().cpu().clone() for k, v in ppo.policy.state_dict().items()},
                    "ppo_optimizer": ppo.policy.optimizer.state_dict(),
                    "discriminator": {k: v.detach().cpu().clone() for k, v in discriminator.state_dict().items()},
                    "discriminator_optimizer": disc_optimizer.state_dict(),
                    "episodes_started": [int(v) for v in venv.get_attr("episode")],
                    "torch_rng": torch.get_rng_state(),
                    "train_episodes": list(dataset.episode_ids), "val_episodes": [],
                    "data_dir": str(data_dir), "pairs_path": None, "warm_start": warm_start,
                    "rollout_seed_range": [ROLLOUT_SEED_LOW, ROLLOUT_SEED_HIGH], "world_size": 1,
                },
                "metrics": last_record,
            }

        while env_steps < config.total_env_steps:
            if max_wall_time_s is not None and wall_time_s - session_wall_start >= max_wall_time_s:
                break
            rollout_start = time.perf_counter()
            venv.clear()
            ppo.collect_rollouts(ppo.env, callback, ppo.rollout_buffer, n_rollout_steps=config.rollout_steps)
            collect_s = time.perf_counter() - rollout_start
            rollout += 1
            env_steps = int(ppo.num_timesteps)

            # --- discriminator: measured on the fresh rollout, then trained on it
            observation, controls = venv.rollout_transitions()
            generator_observation = normalize(venv.normalizer, {k: torch.from_numpy(v) for k, v in observation.items()})
            generator_controls = torch.from_numpy(controls)
            generator_count = generator_controls.shape[0]
            ended = venv.absorbing_counts
            generator_absorbing = torch.from_numpy(ended / (generator_count + ended.sum())).float()
            disc = train_discriminator(discriminator, disc_optimizer, (expert_observation, expert_controls),
                                       (generator_observation, generator_controls), expert_absorbing,
                                       generator_absorbing, config.disc_updates_per_rollout, config.disc_batch_size,
                                       np.random.default_rng([config.seed, rollout]))

            # --- generator: PPO on the rollout (the critic alone during its warm-up)
            ppo._update_current_progress_remaining(ppo.num_timesteps, config.total_env_steps)
            _freeze_actor(ppo.policy, frozen=rollout <= config.value_warmup_rollouts)
            ppo.train()
            _freeze_actor(ppo.policy, frozen=False)
            wall_time_s += time.perf_counter() - rollout_start
            logged = ppo.logger.name_to_value
            finished = venv.finished
            record = {
                "split": "train", "step": rollout, "env_steps": env_steps, "wall_time_s": wall_time_s,
                "env_steps_per_s": config.rollout_size / max(collect_s, 1e-9),
                "disc_loss": disc["loss"], "disc_accuracy": disc["fresh_accuracy"],
                "disc_expert_accuracy": disc["fresh_expert_accuracy"],
                "disc_generator_accuracy": disc["fresh_generator_accuracy"],
                "absorbing_logits": [float(v) for v in discriminator.absorbing_logits.detach()],
                "gail_reward_mean": float(gail_reward(disc["generator_logits"], config.reward_clip).mean()),
                "episodes": len(finished),
                "episode_return_mean": _mean([f["env_return"] for f in finished]),
                "gail_return_mean": _mean([f["gail_return"] for f in finished]),
                "completion_rate": _mean([float(f["outcome"] == "completed") for f in finished]),
                "route_completion_mean": _mean([f["route_completion"] for f in finished]),
                "outcomes": {o: sum(f["outcome"] == o for f in finished) for o in sorted({f["outcome"] for f in finished})},
                "policy_loss": _number(logged.get("train/policy_gradient_loss")),
                "value_loss": _number(logged.get("train/value_loss")), "approx_kl": _number(logged.get("train/approx_kl")),
                "action_std": float(ppo.policy.log_std.detach().exp().mean()),
            }
            last_record = record
            with metrics_path.open("a") as stream:
                stream.write(json.dumps(record) + "\n")
            bar.update(min(env_steps, config.total_env_steps) - bar.n)
            bar.set_postfix(disc_acc=f"{record['disc_accuracy']:.2f}", done=f"{record['completion_rate'] or 0:.2f}")
            written = rollout % config.checkpoint_interval_rollouts == 0 or env_steps >= config.total_env_steps
            if written:
                save_checkpoint(out_dir / LAST_CHECKPOINT, payload())
        bar.close()
        if not written:  # stopped by the wall-time limit between checkpoints, or nothing left to do
            save_checkpoint(out_dir / LAST_CHECKPOINT, payload())
        summary = {"variant": "gail", "checkpoint": str(out_dir / LAST_CHECKPOINT), "env_steps": env_steps,
                   "rollouts": rollout, "wall_time_s": wall_time_s, "budget_env_steps": config.total_env_steps,
                   "warm_start": warm_start, "demonstrations": str(data_dir),
                   "demonstration_samples": int(expert_count),
                   "disc_accuracy": last_record.get("disc_accuracy"),
                   "rollout_completion_rate": last_record.get("completion_rate"),
                   "env_steps_per_s": last_record.get("env_steps_per_s"),
                   "session_wall_time_s": time.perf_counter() - session_start, "config": config.to_dict()}
        write_json_atomic(out_dir / SUMMARY_FILE, summary)
        return summary

    finally:
        venv.close()


def _actor_parameters(policy) -> list[torch.nn.Parameter]:
    features = policy.features_extractor.features
    return [*features.model.parameters(), *policy.action_net.parameters(), policy.log_std]


def _freeze_actor(policy, frozen: bool) -> None:
    """Frozen: PPO's update reaches only the critic (parameters without a gradient are skipped by Adam)."""
    for parameter in _actor_parameters(policy):
        parameter.requires_grad_(not frozen)


def _number(value) -> float | None:
    return None if value is None else float(value)


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _restart_metrics(path: Path, resume_rollout: int | None) -> None:
    """Keep the lines up to the resumed rollout (later ones came after the last checkpoint); else start empty."""
    kept = []
    if resume_rollout is not None and path.exists():
        for line in path.read_text().splitlines():
            try:
                if json.loads(line).get("step", 0) <= resume_rollout:
                    kept.append(line)
            except json.JSONDecodeError:
                continue
    path.write_text("".join(line + "\n" for line in kept))
