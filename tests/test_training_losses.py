"""The STAGE loss terms on hand-worked numbers (every expected value is computed here by hand)."""

from __future__ import annotations

import math

import pytest
import torch

from training.losses import (
    LossTargets, LossTerms, kl_to_standard_normal, masked_trajectory_error_sum, preference_correct, preference_logit,
    preference_loss_sum, stage_loss,
)
from training.modeling import ModelOutput


def t(values) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float32)


def test_kl_is_zero_at_the_prior_and_sums_over_latent_dimensions():
    assert kl_to_standard_normal(t([[0.0, 0.0]]), t([[0.0, 0.0]])).tolist() == [0.0]
    # 0.5 * [(1 + 1 - 1 - 0) + (4 + 2 - 1 - ln 2)] for mean (1, 2), variance (1, 2).
    kl = kl_to_standard_normal(t([[1.0, 2.0], [0.0, 0.0]]), t([[0.0, math.log(2.0)], [0.0, 0.0]]))
    assert kl.tolist() == pytest.approx([0.5 * (6.0 - math.log(2.0)), 0.0], rel=1e-6)


def test_preference_logit_is_va_minus_vb():
    assert preference_logit(t([2.0, -1.0]), t([0.5, 1.0])).tolist() == pytest.approx([1.5, -2.0])


def test_preference_loss_is_minus_log_probability_of_the_label():
    a, b = t([2.0]), t([0.0])
    p_a = 1.0 / (1.0 + math.exp(-2.0))  # P(a more aggressive) = sigmoid(Va - Vb)
    assert preference_loss_sum(a, b, t([1.0])).item() == pytest.approx(-math.log(p_a), rel=1e-6)
    assert preference_loss_sum(a, b, t([0.0])).item() == pytest.approx(-math.log(1.0 - p_a), rel=1e-6)
    assert preference_loss_sum(a, b, t([0.5])).item() == pytest.approx(
        -0.5 * math.log(p_a) - 0.5 * math.log(1.0 - p_a), rel=1e-6)
    # A sum over pairs, not a mean.
    both = preference_loss_sum(t([2.0, 2.0]), t([0.0, 0.0]), t([1.0, 0.0])).item()
    assert both == pytest.approx(-math.log(p_a) - math.log(1.0 - p_a), rel=1e-6)


def test_preference_correct_counts_pairs_ordered_as_labelled():
    style_a = t([1.0, 0.0, 0.0, 1.0, 1.0])
    style_b = t([0.0, 1.0, 1.0, 0.0, 0.0])
    label = t([1.0, 1.0, 0.0, 0.0, 0.5])
    assert preference_correct(style_a, style_b, label).tolist() == [1.0, 0.0, 1.0, 0.0, 0.0]


def test_masked_trajectory_error_counts_only_real_future_points():
    predicted = torch.zeros(2, 3, 2)
    target = torch.ones(2, 3, 2)
    target[1] = 2.0
    # Sample 0: 2 real points x 2 coordinates x |0 - 1|; sample 1: 3 points x 2 x |0 - 2|.
    assert masked_trajectory_error_sum(predicted, target, torch.tensor([2, 3])).item() == pytest.approx(4 + 12)
    assert masked_trajectory_error_sum(predicted, target, torch.tensor([0, 1])).item() == pytest.approx(4)


def _loss(*, global_samples, global_trajectory_points, pref_weight, kl_weight, latent_mean=None, latent_logvar=None,
          style_a=None, style_b=None, pair_label=None, global_pairs=0, style_logits=None, style_class=None):
    """Two samples: predictions zero / controls as below; the pair's styles are the samples' style values."""
    output = ModelOutput(trajectory=torch.zeros(2, 3, 2), controls=t([[0.0, 0.5, 0.0], [0.1, 0.0, 1.0]]),
                          style_value=torch.cat([style_a, style_b]) if style_a is not None else None,
                          style_logits=style_logits, latent_mean=latent_mean, latent_logvar=latent_logvar)
    targets = LossTargets(trajectory=torch.ones(2, 3, 2), trajectory_valid=torch.tensor([3, 1]),
                          controls=t([[0.2, 0.5, 0.0], [0.1, 0.3, 0.0]]), global_samples=global_samples,
                          global_trajectory_points=global_trajectory_points, pair_label=pair_label,
                          global_pairs=global_pairs, style_class=style_class)
    return stage_loss(output, targets, pref_weight, kl_weight)


def test_stage_loss_terms_are_means_over_the_global_batch():
    terms = _loss(global_samples=2, global_trajectory_points=4, pref_weight=0.5, kl_weight=10.0,
                       latent_mean=t([[1.0], [0.0]]), latent_logvar=t([[0.0], [0.0]]),
                       style_a=t([2.0]), style_b=t([0.0]), pair_label=t([1.0]), global_pairs=1)
    assert isinstance(terms, LossTerms)
    # 4 real points x 2 coordinates, each |0 - 1|, over 2 x 4 global coordinates.
    assert terms.trajectory_mae.item() == pytest.approx(8 / 8)
    # |errors| 0.2 + 0.3 + 1.0 over 2 samples x 3 controls.
    assert terms.control_mae.item() == pytest.approx(1.5 / 6, rel=1e-6)
    assert terms.mae.item() == pytest.approx(1.0 + 0.25, rel=1e-6)
    # KL of mean 1 (0.5) and of the prior (0), over 2 samples.
    assert terms.kl.item() == pytest.approx(0.25, rel=1e-6)
    pref = math.log(1.0 + math.exp(-2.0))
    assert terms.pref_loss.item() == pytest.approx(pref, rel=1e-6)
    assert terms.pref_accuracy.item() == 1.0
    assert terms.total.item() == pytest.approx(1.25 + 0.5 * pref + 10.0 * 0.25, rel=1e-6)
    assert terms.as_vector().tolist() == pytest.approx(
        [terms.total.item(), 1.25, 1.0, 0.25, 0.25, pref, 1.0], rel=1e-6)
    assert LossTerms.NAMES[0] == "loss" and len(LossTerms.NAMES) == 7


def test_stage_loss_divides_by_global_counts_so_ddp_shares_add_up():
    """A process holding half the batch divides by the global counts: its share is half the mean."""
    terms = _loss(global_samples=4, global_trajectory_points=8, pref_weight=1.0, kl_weight=1.0,
                       style_a=t([2.0]), style_b=t([0.0]), pair_label=t([0.0]), global_pairs=2)
    assert terms.trajectory_mae.item() == pytest.approx(8 / 16)
    assert terms.control_mae.item() == pytest.approx(1.5 / 12, rel=1e-6)
    assert terms.kl.item() == 0.0  # no latent (bc variants)
    assert terms.pref_loss.item() == pytest.approx((2.0 + math.log(1.0 + math.exp(-2.0))) / 2, rel=1e-6)
    assert terms.pref_accuracy.item() == 0.0


def test_stage_loss_without_pairs_or_with_the_discrete_style_head():
    plain = _loss(global_samples=2, global_trajectory_points=4, pref_weight=1.0, kl_weight=1.0,
                       style_a=t([2.0]), style_b=t([0.0]), pair_label=t([1.0]), global_pairs=0)
    assert plain.pref_loss.item() == 0.0 and plain.pref_accuracy.item() == 0.0
    assert plain.total.item() == pytest.approx(1.25, rel=1e-6)
    # cvae-discrete: cross-entropy of the style classes; logits (0, ln 3) give P(class 1) = 3/4.
    logits = t([[0.0, math.log(3.0)], [0.0, math.log(3.0)]])
    discrete = _loss(global_samples=2, global_trajectory_points=4, pref_weight=2.0, kl_weight=1.0,
                          style_logits=logits, style_class=torch.tensor([1, 0]))
    expected = (-math.log(0.75) - math.log(0.25)) / 2
    assert discrete.pref_loss.item() == pytest.approx(expected, rel=1e-6)
    assert discrete.pref_accuracy.item() == pytest.approx(0.5)
    assert discrete.total.item() == pytest.approx(1.25 + 2.0 * expected, rel=1e-6)
