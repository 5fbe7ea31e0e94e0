"""Smoothing through the key poses (sampling/smooth_keys.py): the kink at a key goes, nothing else moves; keys,
padding and constrained dims stay exactly as generated; motion already smooth through its keys is left alone; on
the shipped model the velocity pop at random keys drops without moving the keys."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import REAL
from kinetween.api import inbetween_clip, load_bvh, load_model
from kinetween.data.kinematics import global_positions
from kinetween.evaluation.metrics import velocity_pop
from kinetween.sampling.inbetween import SampleConfig
from kinetween.sampling.smooth_keys import smooth_through_keys

T, F = 40, 9


def _kinked(seed: int = 0) -> torch.Tensor:
    """(1, T, F): smooth random curves with a kink (a change of slope) at frame 20."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None]
    x = rng.normal(size=F) + rng.normal(size=F) * t / T + rng.normal(size=F) * np.sin(t / 7.0)
    x += np.maximum(t - 20, 0) * rng.normal(size=F) * 0.5
    return torch.tensor(x[None], dtype=torch.float32)


def _kink(x: np.ndarray, k: int) -> np.ndarray:
    d2 = x[2:] - 2 * x[1:-1] + x[:-2]  # centred on frames 1 .. T-2
    return np.abs(d2[k - 1] - 0.5 * (d2[k - 2] + d2[k]))


def test_the_kink_at_a_key_goes_and_the_keys_stay():
    x = _kinked()
    keys = torch.zeros(1, T, dtype=torch.bool)
    keys[0, [0, 1, 20, 39]] = True
    y = smooth_through_keys(x, keys)
    assert torch.equal(y[keys], x[keys])  # bit-exact: key frames are not unknowns
    before, after = _kink(x[0].numpy(), 20), _kink(y[0].numpy(), 20)
    assert (after < 0.5 * before).all(), (before, after)  # the defaults: 0.47 of it left, in every dim alike
    assert (y - x).abs().max() < 2 * torch.tensor(before).max()  # a correction of the kink's size, not more
    strong = smooth_through_keys(x, keys, strength=1000.0)
    assert (_kink(strong[0].numpy(), 20) < 0.01 * before).all() and torch.equal(strong[keys], x[keys])


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_motion_already_smooth_through_its_keys_is_left_alone(degree):
    t = torch.arange(T, dtype=torch.float64)[:, None] / T
    x = (torch.randn(1, 1, F, dtype=torch.float64, generator=torch.Generator().manual_seed(degree))
         * t ** degree)
    keys = torch.zeros(1, T, dtype=torch.bool)
    keys[0, [0, 9, 25, 39]] = True
    assert (smooth_through_keys(x, keys) - x).abs().max() < 1e-9


def test_padding_and_constrained_dims_are_untouched():
    x = _kinked(1)
    keys = torch.zeros(1, T, dtype=torch.bool)
    keys[0, [0, 20]] = True
    pad = torch.zeros(1, T, dtype=torch.bool)
    pad[0, 32:] = True
    fixed = torch.zeros(1, T, F, dtype=torch.bool)
    fixed[0, 10:30, :3] = True  # a path or a partial key: these dims of these frames are imposed
    y = smooth_through_keys(x, keys, pad, fixed)
    assert torch.equal(y[pad], x[pad]) and torch.equal(y[fixed], x[fixed]) and torch.equal(y[keys], x[keys])
    assert (y[0, :, 3:] - x[0, :, 3:]).abs().max() > 1e-3  # the free dims did move
    # the fixed dims, outside their fixed frames, are smoothed with their own system (no kink left at the key
    # only where they are free: frames 10-29 hold them, so frame 20's kink stays in those dims)
    assert torch.allclose(y[0, 10:30, :3], x[0, 10:30, :3])


@pytest.fixture(scope="module")
def model(one_thread):
    return load_model()


def test_random_keys_pop_less_on_the_shipped_model(model):
    """Ten scattered key poses of the bow fixture (a nearly still body, where a hitch at each key shows most),
    in-betweened through the public path: the second difference of the joint positions at the keys (the velocity
    pop; 3.3x the clip's own without the smoothing) drops by over a quarter, and every key pose is
    exact either way."""
    clip = load_bvh(REAL / "dataset-1_bow_sad_001.bvh").resample(model.fps).slice(0, 75)
    keys = sorted(np.random.default_rng(3).choice(np.arange(1, 74), 8, replace=False).tolist() + [0, 74])
    mask = np.zeros(75, dtype=bool)
    mask[keys] = True
    truth = global_positions(clip)
    pops = {}
    for smooth in (False, True):
        [out] = inbetween_clip(model, clip, keys, seed=0, config=SampleConfig(smooth_keys=smooth))
        P = global_positions(out)
        assert np.abs(P[keys] - truth[keys]).max() < 1e-3
        pops[smooth] = velocity_pop(P[:, 1:], mask)
    assert pops[True] < 0.75 * pops[False], pops
