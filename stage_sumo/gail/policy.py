"""stable-baselines3 glue: PPO's policy is the BC network (actor) plus a small critic.

The networks are torch modules of `training.adversarial`; this module only adapts them to
SB3's ActorCriticPolicy: the features extractor returns [actor features | critic features],
and the "MLP extractor" splits them, so the actor's head reads the BC trunk's control query
and the value head reads the critic's MLP (PPO's value loss never reaches the actor's trunk).
SB3's orthogonal re-initialisation is off: it would overwrite a BC warm start.
"""

from __future__ import annotations

import torch
from stable_baselines3.common.policies import MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from training.adversarial import ActorCriticFeatures


class StageFeaturesExtractor(BaseFeaturesExtractor):
    """SB3's view of `ActorCriticFeatures` (observations arrive as float tensors, BEV unscaled)."""

    def __init__(self, observation_space, features: ActorCriticFeatures):
        super().__init__(observation_space, features.features_dim)
        self.features = features

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.features(observations)


class SplitLatent(nn.Module):
    """The first `actor_dim` features go to the action head, the rest to the value head."""

    def __init__(self, actor_dim: int, critic_dim: int):
        super().__init__()
        self.latent_dim_pi, self.latent_dim_vf = actor_dim, critic_dim

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        return features[:, : self.latent_dim_pi]

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        return features[:, self.latent_dim_pi:]


class StageActorCriticPolicy(MultiInputActorCriticPolicy):
    """MultiInputActorCriticPolicy with the split latent (no extra MLP layers)."""

    def _build_mlp_extractor(self) -> None:
        features = self.features_extractor.features
        self.mlp_extractor = SplitLatent(features.actor_dim, features.critic_dim)


def policy_kwargs(features: ActorCriticFeatures, log_std_init: float) -> dict:
    """PPO(policy_kwargs=...) for StageActorCriticPolicy around `features`."""
    return dict(features_extractor_class=StageFeaturesExtractor, features_extractor_kwargs={"features": features},
                share_features_extractor=True, normalize_images=False, ortho_init=False, log_std_init=log_std_init)
