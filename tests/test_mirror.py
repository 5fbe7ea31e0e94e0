"""Left-right mirroring (data/mirror.py) on the real sample clips: a mirrored window is the reflection of the
original in the body's plane of symmetry, with joints swapped, and mirroring twice gives the original back."""

import numpy as np
import pytest
import torch

from kinetween.data.dataset import dataset_mirror, draw_batch, load_dataset
from kinetween.data.features import body_subtree, features_facing, features_to_globals
from kinetween.data.mirror import mirror_features, mirror_partners
from kinetween.errors import ConfigError


@pytest.fixture(scope="module")
def data(sample_dataset):
    ds = load_dataset(sample_dataset)
    return ds, dataset_mirror(ds)


def test_partners_swap_sides():
    names = ["Hips", "UpperLeg_L", "UpperLeg_R", "LeftHand", "RightHand", "l_foot".upper(), "R_FOOT", "Spine"]
    assert mirror_partners(names) == [0, 2, 1, 4, 3, 6, 5, 7]
    with pytest.raises(ConfigError, match="Hand_L"):
        mirror_partners(["Hips", "Hand_L"])


def test_mirrored_positions_are_the_reflection_with_sides_swapped(data):
    ds, mirror = data
    parents, names = ds.skeleton.parents, ds.skeleton.names
    b = draw_batch(ds, "train", 8, np.random.default_rng(0))  # world features, random facings
    x, yaw = b.features.numpy(), b.yaw.numpy()
    m, m_yaw = mirror_features(x, yaw, mirror)
    p = features_to_globals(torch.from_numpy(x).double(), ds.layout, parents)[1]
    pm = features_to_globals(torch.from_numpy(m).double(), ds.layout, parents)[1]
    sub = body_subtree(parents, ds.layout.trajectory_joint)
    partner = mirror_partners(names)
    expected = p[..., [sub.index(partner[j]) for j in sub], :].clone()
    expected[..., 0] *= -1
    assert (pm - expected).norm(dim=-1).max() < 0.1  # cm: only the rest offsets' own asymmetry is left
    assert (pm - p).norm(dim=-1).max() > 10.0  # and it did move
    np.testing.assert_allclose(m_yaw, -yaw)
    facing = features_facing(torch.from_numpy(m).double(), ds.layout, parents).numpy()
    np.testing.assert_allclose(np.angle(np.exp(1j * (facing - m_yaw))), 0.0, atol=0.05)


def test_mirroring_twice_is_the_identity_and_keeps_bone_lengths(data):
    ds, mirror = data
    x = draw_batch(ds, "train", 8, np.random.default_rng(1)).features.numpy()
    yaw = np.zeros(x.shape[:2], dtype=np.float32)
    once, _ = mirror_features(x, yaw, mirror)
    twice, _ = mirror_features(once, yaw, mirror)
    np.testing.assert_allclose(twice, x, atol=1e-5)
    parents = ds.skeleton.parents
    for f in (x, once):
        p = features_to_globals(torch.from_numpy(f).double(), ds.layout, parents)[1]
        sub = body_subtree(parents, ds.layout.trajectory_joint)
        bone = lambda q: (q[..., 1:, :] - q[..., [sub.index(parents[j]) for j in sub[1:]], :]).norm(dim=-1)  # noqa: E731
        if f is x:
            lengths = bone(p)
        else:
            torch.testing.assert_close(bone(p), lengths, atol=1e-6, rtol=0)


def test_draw_batch_mirrors_the_asked_share(data):
    ds, mirror = data
    plain = draw_batch(ds, "train", 32, np.random.default_rng(2))
    assert torch.equal(plain.features, draw_batch(ds, "train", 32, np.random.default_rng(2), mirror=mirror).features)
    mixed = draw_batch(ds, "train", 32, np.random.default_rng(2), mirror=mirror, mirror_prob=0.5)
    changed = (mixed.features - plain.features).abs().amax(dim=(1, 2)) > 1e-4
    assert 4 <= int(changed.sum()) <= 28
    assert torch.equal(mixed.index, plain.index)
