"""The sparse physics loss (hil.model.loss), each term by hand."""

from __future__ import annotations

import pytest
import torch

from hil.model.loss import LossConfig, level_loss, pigcnn_loss

CFG = LossConfig()


def _t(*rows: list[float]) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.float64)


def test_default_config_is_the_seed_weights():
    assert (CFG.huber_delta, CFG.lambda_sparse, CFG.lambda_phys, CFG.gamma) == (
        1.0, 0.05, 0.1, 0.6)
    assert CFG.as_dict()["gamma"] == 0.6


def test_huber_is_quadratic_below_delta_and_linear_above():
    target = torch.zeros(1, 4, dtype=torch.float64)
    pred = _t([0.5, -0.2, 3.0, -2.0])
    e_in = torch.zeros_like(pred)
    terms = pigcnn_loss(pred, target, e_in, CFG)
    # |r| <= 1: r²/2; |r| > 1: |r| - 1/2
    by_hand = (0.5 * 0.25 + 0.5 * 0.04 + (3.0 - 0.5) + (2.0 - 0.5)) / 4
    assert terms.data.item() == pytest.approx(by_hand, rel=1e-12)
    # δ = 2: 3.0 is still linear, δ·(|r| - δ/2) = 4; 2.0 is now quadratic, r²/2 = 2.
    wide = pigcnn_loss(pred, target, e_in, LossConfig(huber_delta=2.0))
    by_hand = (0.125 + 0.02 + 2.0 * (3.0 - 1.0) + 0.5 * 4.0) / 4
    assert wide.data.item() == pytest.approx(by_hand, rel=1e-12)


def test_sparse_is_the_l1_mean():
    pred = _t([0.5, 2.0, 0.0], [1.5, 0.25, 3.0])
    terms = pigcnn_loss(pred, pred.clone(), torch.zeros_like(pred), CFG)
    assert terms.data.item() == 0.0
    assert terms.sparse.item() == pytest.approx((0.5 + 2.0 + 1.5 + 0.25 + 3.0) / 6, rel=1e-12)


def test_physics_term_is_one_sided():
    e_in = _t([1.0, 2.0, 5.0, 0.0])  # γ·E_in = 0.6, 1.2, 3.0, 0
    above = _t([0.6, 1.5, 3.0, 0.1])  # at or above the bound everywhere
    assert pigcnn_loss(above, above, e_in, CFG).phys.item() == 0.0
    below = _t([0.1, 1.5, 1.0, 0.1])  # below in the first and third entries
    phys = pigcnn_loss(below, below, e_in, CFG).phys.item()
    assert phys == pytest.approx(((0.6 - 0.1) + (3.0 - 1.0)) / 4, rel=1e-12)
    # γ = 0.2: bounds 0.2, 0.4, 1.0, 0 -> only the first entry is below
    gamma = pigcnn_loss(below, below, e_in, LossConfig(gamma=0.2)).phys.item()
    assert gamma == pytest.approx((0.2 - 0.1) / 4, rel=1e-12)


def test_total_combines_the_terms_with_the_default_weights():
    g = torch.Generator().manual_seed(0)
    pred = torch.rand(8, 12, generator=g, dtype=torch.float64) * 3
    target = torch.rand(8, 12, generator=g, dtype=torch.float64) * 3
    e_in = torch.rand(8, 12, generator=g, dtype=torch.float64) * 4
    t = pigcnn_loss(pred, target, e_in, CFG)
    r = (pred - target).abs()
    data = torch.where(r <= 1.0, 0.5 * r**2, r - 0.5).mean()
    phys = torch.clamp(0.6 * e_in - pred, min=0).mean()
    assert t.data.item() == pytest.approx(data.item(), rel=1e-12)
    assert t.phys.item() == pytest.approx(phys.item(), rel=1e-12) and t.phys.item() > 0
    assert t.total.item() == pytest.approx(
        data.item() + 0.05 * pred.abs().mean().item() + 0.1 * phys.item(), rel=1e-12)


def test_physics_gradient_pushes_a_low_prediction_up():
    e_in = _t([4.0, 4.0])  # bound 2.4
    pred = _t([1.0, 3.0]).requires_grad_(True)
    t = pigcnn_loss(pred, pred.detach().clone(), e_in, CFG)
    t.phys.backward()
    # d/dpred mean(relu(γE - pred)) = -1/n below the bound, 0 above it
    torch.testing.assert_close(pred.grad, _t([-0.5, 0.0]))
    # In the total, the physics push on the low entry outweighs the L1 pull down:
    # -0.1·0.5 + 0.05·0.5 < 0 (data term is zero at the target).
    pred.grad = None
    pigcnn_loss(pred, pred.detach().clone(), e_in, CFG).total.backward()
    torch.testing.assert_close(pred.grad, _t([-0.1 * 0.5 + 0.05 * 0.5, 0.05 * 0.5]))
    assert pred.grad[0, 0] < 0


def test_the_level_loss_adds_a_log1p_term_only_when_asked():
    """lambda_log1p adds lambda × Huber of log(1 + E) on top of the log(E + floor) loss."""
    torch.manual_seed(0)
    floor = torch.full((12,), 1e-4)
    target = torch.log(torch.rand(8, 12) * 3 + floor)
    out = torch.log(torch.rand(8, 12) * 3 + floor)
    gate, e_in = torch.rand(8, 12), torch.rand(8, 12)
    base = level_loss(out, gate, target, e_in, floor, LossConfig()).total
    both = level_loss(out, gate, target, e_in, floor, LossConfig(lambda_log1p=0.5)).total
    def log1p_e(x):
        return torch.log1p(x.exp() - floor)
    extra = torch.nn.functional.huber_loss(log1p_e(out), log1p_e(target))
    assert float(extra) > 0.01
    assert torch.allclose(both, base + 0.5 * extra, atol=1e-6)
