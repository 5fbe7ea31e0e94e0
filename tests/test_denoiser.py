"""Tests for kinetween.model.denoiser: shapes, masking, parameterisations, caching, bf16, size, learning."""

import dataclasses

import pytest
import torch

from kinetween.errors import ConfigError
from kinetween.model.denoiser import MODEL_PRESETS, Denoiser, ModelConfig

D_PAPER = 3 + 22 * 6  # root position + 22 joints in 6D

# paper-shaped (direct, step in context, no baseline) but small enough to run in milliseconds
MINI_PAPER = dataclasses.replace(MODEL_PRESETS["paper"], d_model=64, ff_dim=128, num_heads=4,
                                 context_layers=2, denoiser_layers=2)
RESIDUAL_CACHED = dataclasses.replace(MODEL_PRESETS["small"], d_model=64, ff_dim=128, num_heads=4,
                                      context_layers=1, denoiser_layers=1, step_in_context=False)


def make_model(cfg: ModelConfig, D: int = D_PAPER, seed: int = 0) -> Denoiser:
    torch.manual_seed(seed)
    return Denoiser(dataclasses.replace(cfg, feature_dim=D)).eval()


def make_inputs(B=3, T=75, D=D_PAPER, seed=1):
    g = torch.Generator().manual_seed(seed)
    x_t = torch.randn(B, T, D, generator=g)
    t = torch.randint(0, 300, (B,), generator=g)
    keyframe_mask = torch.rand(B, T, generator=g) < 0.2
    keyframe_mask[:, 0] = True
    keyframes = torch.randn(B, T, D, generator=g) * keyframe_mask[..., None]
    baseline = torch.randn(B, T, D, generator=g)
    return x_t, t, keyframes, keyframe_mask, baseline


def scramble_direct_output(model: Denoiser):
    """Give a residual model a non-zero output layer so its outputs say something."""
    with torch.no_grad():
        torch.nn.init.normal_(model.out.weight, std=0.1)
        torch.nn.init.normal_(model.out.bias, std=0.1)


@pytest.mark.parametrize("cfg", [MODEL_PRESETS["tiny"], MINI_PAPER, RESIDUAL_CACHED], ids=["tiny", "mini_paper",
                                                                                         "residual_cached"])
def test_output_shape(cfg):
    model = make_model(cfg)
    x_t, t, kf, km, base = make_inputs(B=2, T=40)
    out = model(x_t, t, kf, km, base)
    assert out.shape == (2, 40, D_PAPER)
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("cfg", [MINI_PAPER, RESIDUAL_CACHED], ids=["mini_paper", "residual_cached"])
def test_padded_frames_do_not_influence_unpadded_outputs(cfg):
    model = make_model(cfg)
    if model.residual:
        scramble_direct_output(model)
    x_t, t, kf, km, base = make_inputs(B=2, T=30)
    pad_mask = torch.zeros(2, 30, dtype=torch.bool)
    pad_mask[0, 20:] = True
    pad_mask[1, 25:] = True
    x_other, kf_other, base_other = x_t.clone(), kf.clone(), base.clone()
    x_other[pad_mask] += 5.0 * torch.randn(int(pad_mask.sum()), D_PAPER)
    kf_other[pad_mask] += 3.0
    base_other[pad_mask] -= 3.0
    km_other = km | pad_mask
    with torch.no_grad():
        a = model(x_t, t, kf, km, base, pad_mask=pad_mask)
        b = model(x_other, t, kf_other, km_other, base_other, pad_mask=pad_mask)
        unmasked = model(x_other, t, kf_other, km_other, base_other)
    keep = ~pad_mask
    torch.testing.assert_close(a[keep], b[keep], atol=1e-5, rtol=1e-5)
    # and the check is sensitive: without the mask the same change does reach the real frames
    assert (a[keep] - unmasked[keep]).abs().max() > 1e-3


def test_residual_mode_outputs_zero_at_init():
    model = make_model(MODEL_PRESETS["tiny"])
    assert model.residual
    out = model(*make_inputs())
    assert torch.equal(out, torch.zeros_like(out))


def test_direct_mode_outputs_nonzero_at_init():
    model = make_model(MINI_PAPER)
    out = model(*make_inputs()[:4])
    assert out.abs().mean() > 0.05


def test_missing_baseline_is_an_error():
    model = make_model(MODEL_PRESETS["tiny"])
    x_t, t, kf, km, _ = make_inputs()
    with pytest.raises(ValueError, match="baseline"):
        model(x_t, t, kf, km)


@pytest.mark.parametrize("cfg", [MINI_PAPER, RESIDUAL_CACHED], ids=["mini_paper", "residual_cached"])
def test_encode_context_then_denoise_equals_forward(cfg):
    model = make_model(cfg)
    scramble_direct_output(model)
    x_t, t, kf, km, base = make_inputs()
    with torch.no_grad():
        full = model(x_t, t, kf, km, base)
        context = model.encode_context(t if cfg.step_in_context else None, kf, km, base)
        split = model.denoise(x_t, t, context)
    torch.testing.assert_close(split, full, atol=1e-6, rtol=1e-6)


def test_context_depends_on_step_only_when_configured():
    x_t, t, kf, km, base = make_inputs()
    with torch.no_grad():
        paper = make_model(MINI_PAPER)
        c1, c2 = paper.encode_context(t, kf, km), paper.encode_context(t + 7, kf, km)
        assert (c1 - c2).abs().max() > 1e-3
        cached = make_model(RESIDUAL_CACHED)
        torch.testing.assert_close(cached.encode_context(t, kf, km, base), cached.encode_context(None, kf, km, base))


def test_bf16_autocast_close_to_fp32():
    model = make_model(MINI_PAPER)
    inputs = make_inputs()
    with torch.no_grad():
        ref = model(*inputs[:4])
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = model(*inputs[:4])
    assert low.dtype == torch.bfloat16  # autocast really was in effect
    err = (low.float() - ref).abs()
    assert err.max() < 0.03 * ref.abs().max()
    assert err.mean() < 0.02 * ref.abs().mean()


def test_paper_preset_size_matches_reference():
    # docs/reference.md section 4: the paper-size model (2 x 6 layers, d 512) has about 38.6 M parameters
    model = Denoiser(dataclasses.replace(MODEL_PRESETS["paper"], feature_dim=D_PAPER))
    assert model.num_parameters() == pytest.approx(38.6e6, rel=0.005)
    # analytic FLOPs: dominated by 12 layers x 75 frames x 2 x (4 d^2 + 2 d ff) multiply-adds
    approx = 2 * 75 * 12 * (4 * 512**2 + 2 * 512 * 2048)
    assert model.flops_per_forward(1, 75) == pytest.approx(approx, rel=0.05)
    assert model.flops_per_forward(4, 75) == 4 * model.flops_per_forward(1, 75)


def test_bad_config_is_a_config_error():
    with pytest.raises(ConfigError, match="parameterization"):
        ModelConfig(parameterization="epsilon")
    with pytest.raises(ConfigError, match="num_heads"):
        ModelConfig(d_model=100, num_heads=8)
    with pytest.raises(ConfigError, match="feature_dim"):
        Denoiser(MODEL_PRESETS["tiny"])


def test_tiny_model_overfits_fixed_mapping():
    # D below d_model: the output layer spans at most d_model + 1 directions, so random targets need D <= d
    D, T = 12, 24
    model = make_model(MODEL_PRESETS["tiny"], D=D, seed=0).train()
    x_t, t, kf, km, base = make_inputs(B=4, T=T, D=D, seed=3)
    target = torch.randn(4, T, D, generator=torch.Generator().manual_seed(4))
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(40):  # about 0.15 s; the loss falls about 30x in these steps, 10x is asserted
        loss = torch.nn.functional.mse_loss(model(x_t, t, kf, km, base), target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])
