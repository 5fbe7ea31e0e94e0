"""The one conditioning path (diffusion/conditioning.py), the task's loss frames and the LaFAN1 training masks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from kinetween.config import get_preset
from kinetween.data.features import Normalizer
from kinetween.diffusion.conditioning import (fit_residual_scale, key_envelope, make_condition, predict_target,
                                             target_from_x0, x0_from_target)
from kinetween.diffusion.keyframes import lafan_masks
from kinetween.errors import ConfigError
from kinetween.model.denoiser import Denoiser
from kinetween.training.losses import frame_weights

F = 3 + 6 * 2


def _known(B=2, T=20, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, T, F, generator=g)
    x[..., 3:] = torch.tensor([1.0, 0, 0, 1, 0, 0]).repeat(2) + 0.1 * x[..., 3:]
    return x


def _cfg(**kw):
    import dataclasses

    m = get_preset("tiny").model
    return dataclasses.replace(m, feature_dim=F, window=20, **kw)


def test_residual_target_round_trips_and_is_zero_at_keys():
    known = _known()
    mask = torch.zeros(2, 20, dtype=torch.bool)
    mask[:, [0, 1, 12]] = True
    norm = Normalizer(np.zeros(F, np.float32), np.full(F, 2.0, np.float32))
    scale = np.linspace(0.5, 1.5, F).astype(np.float32)
    cond = make_condition(_cfg(), norm, known, mask, None, scale)
    x0 = norm.normalize(known)
    z = target_from_x0(cond, x0)
    assert torch.allclose(x0_from_target(cond, z), x0, atol=1e-5)
    assert z[mask].abs().max() < 1e-5  # the residual over interpolation vanishes at key frames
    assert torch.allclose(z, (x0 - cond.baseline) / torch.as_tensor(scale), atol=1e-5)  # unit-std scaling applied


def test_key_envelope_is_zero_at_keys_and_grows_with_distance():
    mask = torch.zeros(1, 12, dtype=torch.bool)
    mask[0, [0, 11]] = True
    e = key_envelope(mask, 2.0)[0, :, 0]
    assert e[0] == 0 and e[11] == 0
    assert torch.all(e[1:6].diff() > 0) and torch.allclose(e[1], torch.tensor(1 - np.exp(-0.5), dtype=e.dtype))
    assert torch.allclose(e, e.flip(0))  # symmetric between two keys


def test_gauss_envelope_is_flat_at_the_key_and_meets_exp_far_away():
    mask = torch.zeros(1, 30, dtype=torch.bool)
    mask[0, [0, 29]] = True
    exp, gauss = key_envelope(mask, 2.0)[0, :, 0], key_envelope(mask, 2.0, "gauss")[0, :, 0]
    assert gauss[0] == 0 and gauss[29] == 0
    assert torch.allclose(gauss[1], torch.tensor(1 - np.exp(-0.25), dtype=gauss.dtype))
    assert gauss[1] < 0.6 * exp[1]  # the first frame off a key moves less: a smaller velocity jump
    assert torch.all(gauss[1:8].diff() > 0) and torch.all(gauss[1:15].diff() >= 0)
    assert abs(float(gauss[10]) - 1) < 1e-6 and abs(float(exp[14]) - 1) < 1e-3
    with pytest.raises(ConfigError, match="key_envelope_shape"):
        _cfg(key_envelope=2.0, key_envelope_shape="cosine")


def test_prediction_with_envelope_meets_keys_whatever_the_network_says():
    torch.manual_seed(0)
    cfg = _cfg(key_envelope=2.0)
    den = Denoiser(cfg)
    torch.nn.init.normal_(den.out.weight)  # a network that outputs large corrections everywhere
    known = _known()
    mask = torch.zeros(2, 20, dtype=torch.bool)
    mask[:, [0, 9, 19]] = True
    norm = Normalizer(np.zeros(F, np.float32), np.ones(F, np.float32))
    cond = make_condition(cfg, norm, known, mask)
    z = predict_target(den, cond, torch.randn(2, 20, F), torch.tensor([5, 40]))
    assert z[mask].abs().max() == 0 and z[~mask].abs().min() >= 0 and z[~mask].abs().max() > 0.1
    x0 = x0_from_target(cond, z)
    assert torch.allclose(x0[mask], norm.normalize(known)[mask], atol=1e-5)


def test_task_frame_weights():
    mask = torch.zeros(2, 10, dtype=torch.bool)
    mask[:, [2, 6]] = True
    valid = torch.ones(2, 10, dtype=torch.bool)
    valid[1, 8:] = False
    w = frame_weights(mask, valid, "task", torch.tensor([0.1, 0.0]))
    assert w[0].tolist() == pytest.approx([0.1, 0.1, 0, 1, 1, 1, 0, 0.1, 0.1, 0.1])
    assert w[1].tolist() == [0, 0, 0, 1, 1, 1, 0, 0, 0, 0]  # no extrapolation asked, padding never counts
    assert frame_weights(mask, valid, "all").tolist() == valid.float().tolist()  # the paper's


def test_lafan_masks_match_the_benchmark_set_up():
    rng = np.random.default_rng(0)
    keys, pad = lafan_masks([41] * 500 + [20] * 10, 10, 30, rng)
    assert keys.shape == (510, 41)
    assert keys[:, :10].all() and keys.sum(1).eq(11).all()
    target = keys[:, 10:].float().argmax(1) + 10
    assert torch.equal(pad.sum(1), 40 - target)  # nothing after the target
    gaps = target - 10
    assert gaps[:500].min() == 1 and gaps[:500].max() == 30 and gaps[500:].max() <= 9  # fits short windows


def test_residual_scale_is_the_weighted_std_floored():
    r = torch.zeros(4, 5, 3)
    r[..., 0] = torch.randn(4, 5) * 2.0
    r[..., 1] = 1e-4
    w = torch.ones(4, 5)
    w[:, 0] = 0
    s = fit_residual_scale(r, w)
    assert s[0] == pytest.approx(float(r[:, 1:, 0].pow(2).mean().sqrt()), rel=1e-5)
    assert s[1] == pytest.approx(0.05) and s[2] == pytest.approx(0.05)


def test_hermite_baseline_meets_keys_follows_a_straight_path_and_has_no_kink(real_clips):
    """Catmull-Rom reproduces motion at constant velocity; on real motion its kink at isolated key poses is
    smaller than linear interpolation's (the pop a residual model would otherwise have to cancel)."""
    from kinetween.data.bvh import load_bvh
    from kinetween.data.features import make_layout, motion_to_features
    from kinetween.data.interpolation import hermite_interpolation, interpolation, key_tangents

    T = 30
    keys = torch.zeros(1, T, dtype=torch.bool)
    keys[0, [0, 7, 15, 29]] = True
    x = _known(1, T)
    x[..., :3] = torch.arange(T, dtype=torch.float32)[None, :, None] * torch.tensor([1.0, 0.2, -3.0])
    h = hermite_interpolation(x, keys)
    assert torch.equal(h[keys], x[keys])
    assert torch.allclose(h[..., :3], x[..., :3], atol=1e-4)  # the root at constant velocity, exactly
    assert torch.allclose(key_tangents(x, keys)[0, 7, :3], torch.tensor([1.0, 0.2, -3.0]))
    lone = torch.zeros(1, T, dtype=torch.bool)
    lone[0, 12] = True
    assert torch.allclose(hermite_interpolation(x, lone), interpolation(x, lone))  # one key pose: held
    motion = load_bvh(real_clips[0]).resample(15)
    layout = make_layout([motion])
    feats = torch.as_tensor(motion_to_features(motion, layout)[:40], dtype=torch.float32)[None]
    keys = torch.zeros(1, 40, dtype=torch.bool)
    keys[0, ::6] = True

    def kink(y):  # second difference of the root and rotation features at the inner key frames
        d2 = y[:, 2:] - 2 * y[:, 1:-1] + y[:, :-2]
        return d2[keys[:, 1:-1]].norm(dim=-1).mean()
    assert kink(hermite_interpolation(feats, keys)) < 0.8 * kink(interpolation(feats, keys))
