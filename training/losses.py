"""The STAGE loss: L = L_mae + lambda_1 * L_pref + lambda_2 * L_kl (and what each term means).

Every term is a sum over this process's samples divided by a count over the *global* batch,
so that, summed over DDP processes (which is what averaging gradients over processes and
multiplying by the process count does), each term is exactly the mean over the global batch,
however the batch was split.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F


def kl_to_standard_normal(mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """[B] KL(N(mean, exp(logvar)) || N(0, I)), summed over latent dimensions; 0 at the prior."""
    return 0.5 * (mean.pow(2) + logvar.exp() - 1.0 - logvar).sum(dim=1)


def preference_logit(style_a: torch.Tensor, style_b: torch.Tensor) -> torch.Tensor:
    """log-odds that a is the more aggressive: P(a > b) = e^Va / (e^Va + e^Vb) = sigmoid(Va - Vb)."""
    return style_a - style_b


def preference_loss_sum(style_a: torch.Tensor, style_b: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Sum over pairs of -log P(preferred > other) (label 1: a preferred, 0: b; 0.5 a soft tie)."""
    return F.binary_cross_entropy_with_logits(preference_logit(style_a, style_b), label, reduction="sum")


def preference_correct(style_a: torch.Tensor, style_b: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """[P] 1 where V orders the pair as labelled (ties count as wrong; they are left out by default)."""
    return ((style_a > style_b) == (label > 0.5)).float() * (label != 0.5).float()


def masked_trajectory_error_sum(predicted: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Sum of |predicted - target| over the real future points (index < target_valid), both coordinates."""
    steps = predicted.shape[1]
    mask = (torch.arange(steps, device=predicted.device)[None, :] < valid[:, None]).to(predicted.dtype)
    return ((predicted - target).abs() * mask[:, :, None]).sum()


@dataclass
class LossTerms:
    """This process's share of each term (summing shares over processes gives the global mean)."""

    total: torch.Tensor
    mae: torch.Tensor
    trajectory_mae: torch.Tensor
    control_mae: torch.Tensor
    kl: torch.Tensor
    pref_loss: torch.Tensor
    pref_accuracy: torch.Tensor

    def as_vector(self) -> torch.Tensor:
        return torch.stack([self.total, self.mae, self.trajectory_mae, self.control_mae, self.kl,
                            self.pref_loss, self.pref_accuracy]).detach()

    NAMES = ("loss", "mae", "trajectory_mae", "control_mae", "kl", "pref_loss", "pref_accuracy")


@dataclass(frozen=True)
class LossTargets:
    """What one forward pass is scored against (normalised units), and the global batch's counts that make
    each term this process's share of a global mean.

    trajectory [B, T, 2], trajectory_valid [B] (real future points), controls [B, 3].
    pair_label [P] (1: a preferred, 0: b, 0.5 a soft tie): pair k compares samples k and P + k (a BatchPlan's
    order); None without pairs. style_class [B]: cvae-discrete's score tercile, else None.
    """

    trajectory: torch.Tensor
    trajectory_valid: torch.Tensor
    controls: torch.Tensor
    global_samples: int
    global_trajectory_points: int
    pair_label: torch.Tensor | None = None
    global_pairs: int = 0
    style_class: torch.Tensor | None = None


def stage_loss(output, targets: LossTargets, pref_weight: float, kl_weight: float) -> LossTerms:
    """The loss of one forward pass (`output`: a modeling.ModelOutput, the modality fields None where the
    variant has none).

    L_mae = mean |trajectory error| over real points (normalised units) + mean |control error|:
    two means added, so the three controls weigh as much as the 10-point trajectory (the
    closed-loop driver executes the controls).
    L_pref = -log sigmoid(V(a+) - V(a-)) over the batch's pairs (stage, bc-pref); for
    cvae-discrete the cross-entropy of its discrete style encoder against the score tercile.
    L_kl = KL(q(z | x, a) || N(0, I)), summed over latent dims, mean over samples.
    """
    trajectory, controls, global_samples = output.trajectory, output.controls, targets.global_samples
    zero = trajectory.new_zeros(())
    trajectory_mae = masked_trajectory_error_sum(trajectory, targets.trajectory, targets.trajectory_valid) / max(
        2 * targets.global_trajectory_points, 1)
    control_mae = (controls - targets.controls).abs().sum() / (global_samples * controls.shape[1])
    mae = trajectory_mae + control_mae
    kl = zero
    if output.latent_mean is not None:
        kl = kl_to_standard_normal(output.latent_mean, output.latent_logvar).sum() / global_samples
    pref_loss = zero
    pref_accuracy = zero
    if output.style_value is not None and targets.pair_label is not None and targets.global_pairs > 0:
        pairs = len(targets.pair_label)
        style_a, style_b = output.style_value[:pairs], output.style_value[pairs: 2 * pairs]
        pref_loss = preference_loss_sum(style_a, style_b, targets.pair_label) / targets.global_pairs
        pref_accuracy = preference_correct(style_a, style_b, targets.pair_label).sum() / targets.global_pairs
    elif output.style_logits is not None:
        pref_loss = F.cross_entropy(output.style_logits, targets.style_class, reduction="sum") / global_samples
        pref_accuracy = (output.style_logits.argmax(dim=1) == targets.style_class).float().sum() / global_samples
    total = mae + pref_weight * pref_loss + kl_weight * kl
    return LossTerms(total, mae, trajectory_mae, control_mae, kl, pref_loss, pref_accuracy)
