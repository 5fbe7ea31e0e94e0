"""train.style_jitter_deg (data/style_jitter.py): each window's trunk, neck, head, collars and upper arms turned by
one constant random rotation; nothing else moves; off draws nothing extra; named errors."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from kinetween.config import TrainConfig
from kinetween.data.dataset import draw_batch
from kinetween.data.rotations import rot6d_to_rotmat
from kinetween.data.style_jitter import STYLE_JOINTS, style_jitter
from kinetween.errors import ConfigError
from dataset_helpers import prepared_fixture, source_fixture  # noqa: F401 (fixtures)


def test_a_jittered_window_turns_the_upper_body_joints_by_one_rotation_each(prepared):
    _, ds, _ = prepared
    jitter = style_jitter(ds, 10.0)
    B = 64
    plain = draw_batch(ds, "train", B, np.random.default_rng(5))
    styled = draw_batch(ds, "train", B, np.random.default_rng(5), style=jitter)
    assert torch.equal(plain.index, styled.index) and torch.equal(plain.lengths, styled.lengths)
    cols = jitter.columns.reshape(-1)
    rest = np.setdiff1d(np.arange(ds.layout.feature_dim), cols)
    assert torch.equal(plain.features[..., rest], styled.features[..., rest])  # root path, hips, legs, forearms
    names = [ds.skeleton.names[ds.layout.feature_joints[(c[0] - 3) // 6]] for c in jitter.columns]
    assert names == list(STYLE_JOINTS)
    angles = []
    for c in jitter.columns:
        R0 = rot6d_to_rotmat(plain.features[..., c].double()).numpy()  # (B, T, 3, 3)
        R1 = rot6d_to_rotmat(styled.features[..., c].double()).numpy()
        Q = R1 @ np.swapaxes(R0, -1, -2)  # the turn, frame by frame
        valid = ~plain.pad_mask.numpy()
        for b in range(B):
            q = Q[b][valid[b]]
            assert np.abs(q - q[0]).max() < 1e-4  # constant over the window (float32 features)
            angles.append(np.degrees(np.arccos(np.clip((np.trace(q[0]) - 1) / 2, -1, 1))))
    angles = np.asarray(angles)  # |N(0, 10 degrees)|: mean 10 * sqrt(2 / pi) = 8.0
    assert 7.0 < angles.mean() < 9.0 and angles.max() < 50 and (angles > 0.5).mean() > 0.9


def test_style_jitter_needs_the_bodys_upper_joints_and_a_sane_std(prepared):
    _, ds, _ = prepared
    renamed = [n.replace("Chest", "Torso") for n in ds.skeleton.names]
    stand_in = SimpleNamespace(layout=ds.layout, path=ds.path, skeleton=SimpleNamespace(names=renamed))
    with pytest.raises(ConfigError, match="train.style_jitter_deg: .*no Chest"):
        style_jitter(stand_in, 10.0)
    with pytest.raises(ConfigError, match="train.style_jitter_deg: must be a number from 0 to 45"):
        TrainConfig(style_jitter_deg=90.0)
    assert TrainConfig(style_jitter_deg=10.0).style_jitter_deg == 10.0
