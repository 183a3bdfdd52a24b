"""The PI-GCNN (hil.model.network): size, shapes, the closed gate, the speed input."""

from __future__ import annotations

import io
import math

import pytest
import torch
from torch import nn

from hil.model.network import N_OUTPUTS, PIGCNN, NetworkConfig, parameter_count

S, T = 60, 32  # the feature map: scales × columns (FeatureConfig defaults)


pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _model(seed: int = 0, **overrides) -> PIGCNN:
    torch.manual_seed(seed)
    return PIGCNN(NetworkConfig(**overrides)).eval()


def _inputs(batch: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(batch, 3, S, T, generator=g),
            torch.rand(batch, generator=g) * 30.0,
            torch.rand(batch, 3, generator=g))


def test_size_is_about_a_tenth_of_a_million_parameters():
    model = _model()
    n = parameter_count(model)
    assert 50_000 < n < 150_000, n  # 89 149 with the default widths
    # By hand: three conv blocks (3x3, no bias, BN), regressor on 96 + speed, gate 3-16-1.
    conv = 9 * (3 * 32 + 32 * 64 + 64 * 96) + 2 * (32 + 64 + 96)
    regressor = (96 + 1) * 128 + 128 + 128 * 12 + 12
    gate = 3 * 16 + 16 + 16 + 1
    assert n == conv + regressor + gate
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    assert len(buf.getvalue()) < 1_000_000  # ~0.37 MB


def test_architecture_three_conv_blocks_and_global_pooling():
    model = _model()
    convs = [m for m in model.modules() if isinstance(m, nn.Conv2d)]
    assert len(convs) == 3
    assert all(c.kernel_size == (3, 3) for c in convs)
    assert [c.out_channels for c in convs] == [32, 64, 96]
    assert isinstance(model.pool, nn.AdaptiveAvgPool2d)
    assert model.regressor[0].in_features == 96 + 1  # GAP features + scaled speed


@pytest.mark.parametrize("batch", [1, 7])
def test_output_shape_and_non_negative(batch):
    model = _model()
    maps, speed, energy = _inputs(batch)
    with torch.no_grad():
        out = model(maps, speed, energy)
        extreme = model(-50.0 * maps.abs(), speed, 10.0 * energy)
    assert out.shape == (batch, N_OUTPUTS) == (batch, 12)
    assert out.dtype == torch.float32 and torch.isfinite(out).all()
    assert (out >= 0).all() and (extreme >= 0).all()


def test_gate_starts_closed():
    assert 1 / (1 + math.exp(4.0)) == pytest.approx(0.018, abs=5e-4)
    for seed in range(2):
        model = _model(seed)
        assert model.gate[-1].bias.item() == -4.0
        maps, speed, _ = _inputs(4, seed=seed + 10)
        with torch.no_grad():
            # Flat road: no input energy -> the output unit sees (almost) only its bias.
            g, y = model.parts(maps, speed, torch.zeros(4, 3))
            out = model(maps, speed, torch.zeros(4, 3))
        assert g.shape == (4, 1)
        # sigmoid(-4 ± 0.5): the hidden layer adds at most a few tenths at init
        assert ((g > 0.011) & (g < 0.03)).all(), g
        torch.testing.assert_close(out, g * y, rtol=0, atol=0)
        assert (out <= 0.03 * y).all()
        assert (y > 0.1).all()  # the regression itself is not what is small


def test_use_gate_false_passes_the_regression_through():
    gated, ungated = _model(0), _model(0, use_gate=False)
    maps, speed, energy = _inputs(4)
    with torch.no_grad():
        g, y = ungated.parts(maps, speed, energy)
        g_on, y_on = gated.parts(maps, speed, energy)
        out = ungated(maps, speed, energy)
    assert (g == 1.0).all() and g.shape == (4, 1)
    torch.testing.assert_close(out, y, rtol=0, atol=0)
    torch.testing.assert_close(y, y_on)  # same seed, same regressor weights
    assert (g_on < 0.1).all()


def test_speed_enters_the_regressor():
    model = _model()
    maps, _, energy = _inputs(3)
    with torch.no_grad():
        slow = model.parts(maps, torch.full((3,), 5.0), energy)[1]
        fast = model.parts(maps, torch.full((3,), 30.0), energy)[1]
    assert (fast - slow).abs().max() > 1e-4 * slow.abs().max()
    speed = torch.full((3,), 12.0, requires_grad=True)
    model.parts(maps, speed, energy)[1].sum().backward()
    assert speed.grad is not None and speed.grad.abs().min() > 0
    # Scaled by 1/30 before it joins the 96 pooled features.
    assert model.config.speed_scale_mps == 30.0


def test_batch_rows_are_independent_in_eval_mode():
    model = _model()
    maps, speed, energy = _inputs(7)
    with torch.no_grad():
        batch = model(maps, speed, energy)
        single = torch.cat([model(maps[i : i + 1], speed[i : i + 1], energy[i : i + 1])
                            for i in range(7)])
    torch.testing.assert_close(single, batch, rtol=1e-5, atol=1e-6)


def test_energy_reaches_the_regressor_only_when_asked() -> None:
    torch.manual_seed(0)
    maps, speed = torch.randn(4, 3, 60, 32), torch.full((4,), 15.0)
    low, high = torch.zeros(4, 3), torch.full((4, 3), 3.0)
    plain = _model(use_gate=False)
    with torch.no_grad():
        assert torch.equal(plain(maps, speed, low), plain(maps, speed, high))
    levelled = _model(use_gate=False, energy_to_regressor=True)
    assert parameter_count(levelled) == parameter_count(plain) + 3 * 128
    with torch.no_grad():
        assert not torch.allclose(levelled(maps, speed, low), levelled(maps, speed, high))
