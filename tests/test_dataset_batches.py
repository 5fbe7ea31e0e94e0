"""Drawing training batches from the prepared sample dataset (kinetween.data.dataset.draw_batch): a random yaw
changes world features but not canonical ones, time warp replays a sequence faster and slower (off: the same
windows), content-balanced draws give rare contents their share, arm mixing gives windows another window's arms,
and arm columns need sided joint names."""

import re
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from kinetween.data.dataset import (_warped_frames, arm_columns, clip_content, content_balanced_weights, draw_batch,
                                    window_contents)
from kinetween.data.features import canonicalize_window
from kinetween.data.rotations import rot6d_to_rotmat, rotmat_to_rot6d
from kinetween.errors import ConfigError
from dataset_helpers import SHORT, _clip_index
from dataset_helpers import prepared_fixture, source_fixture  # noqa: F401 (fixtures)


def test_random_yaw_changes_world_features_but_not_canonical_ones(prepared):
    _, ds, _ = prepared
    a = draw_batch(ds, "train", 8, np.random.default_rng(3), random_yaw=True)
    b = draw_batch(ds, "train", 8, np.random.default_rng(3), random_yaw=False)
    assert torch.equal(a.index, b.index) and a.features.shape == (8, 75, 129) and a.pad_mask.dtype == torch.bool
    assert (a.features[..., [0, 2]] - b.features[..., [0, 2]]).abs().max() > 1.0
    torch.testing.assert_close(a.features[..., 9:], b.features[..., 9:])  # local rotations are untouched
    ca, cb = (canonicalize_window(x.features.double(), x.yaw.double(), 10) for x in (a, b))
    torch.testing.assert_close(ca, cb, atol=2e-3, rtol=0)
    crop = draw_batch(ds, "train", 4, np.random.default_rng(0), window=40)
    assert crop.features.shape == (4, 40, 129) and (crop.lengths <= 40).all()


def test_time_warp_replays_the_sequence_faster_and_slower(prepared):
    _, ds, _ = prepared
    rows = ds.windows("train")[:3]
    zero = np.zeros(3, dtype=np.int64)
    seq_first = ds.arrays["sequence_offsets"][rows[:, 0]] + rows[:, 1]
    seq_end = ds.arrays["sequence_offsets"][rows[:, 0] + 1]
    fast, yaw_fast, n_fast = _warped_frames(ds.arrays, rows, 30, zero, np.full(3, 2.0))
    for b in range(3):
        n = min(30, (seq_end[b] - seq_first[b] - 1) // 2 + 1)
        assert n_fast[b] == n  # a faster replay ends where its sequence does
        src = ds.arrays["features"][seq_first[b] + 2 * np.arange(n)]
        np.testing.assert_allclose(fast[b, :n], src, atol=1e-5)
        np.testing.assert_allclose(yaw_fast[b, :n], ds.arrays["yaw"][seq_first[b] + 2 * np.arange(n)], atol=1e-6)
        assert np.all(fast[b, n:] == fast[b, n - 1])  # edge padding past the end
    slow, _, n_slow = _warped_frames(ds.arrays, rows, 30, zero, np.full(3, 0.5))
    assert (n_slow == 30).all()
    np.testing.assert_allclose(slow[:, ::2], ds.arrays["features"][seq_first[:, None] + np.arange(15)], atol=1e-5)
    # A half-way frame: the root halfway, rotations orthonormal 6D between their neighbours'.
    a, b = (ds.arrays["features"][seq_first + i] for i in (0, 1))
    np.testing.assert_allclose(slow[:, 1, :3], (a[:, :3] + b[:, :3]) / 2, atol=1e-4)
    R = rot6d_to_rotmat(torch.from_numpy(slow[:, 1, 3:]).reshape(3, -1, 6))
    np.testing.assert_allclose(rotmat_to_rot6d(R).reshape(3, -1).numpy(), slow[:, 1, 3:], atol=1e-5)
    between = np.linalg.norm(slow[:, 1, 3:] - a[:, 3:], axis=-1) + np.linalg.norm(slow[:, 1, 3:] - b[:, 3:], axis=-1)
    assert np.all(between <= np.linalg.norm(a[:, 3:] - b[:, 3:], axis=-1) * 1.01 + 1e-4)


def test_draw_batch_time_warp_off_draws_the_same_windows(prepared):
    _, ds, _ = prepared
    plain = draw_batch(ds, "train", 16, np.random.default_rng(5))
    off = draw_batch(ds, "train", 16, np.random.default_rng(5), time_warp=1.0)
    assert torch.equal(plain.features, off.features)
    warped = draw_batch(ds, "train", 16, np.random.default_rng(5), time_warp=1.5, time_warp_prob=1.0)
    assert torch.equal(plain.index, warped.index)  # same windows, drawn before the speeds
    speeds = []
    for i in range(16):  # every window's root moved at another pace; none beyond 1.5x or below 1/1.5
        step = lambda f: np.linalg.norm(np.diff(f[:20, [0, 2]].numpy(), axis=0), axis=1).sum()  # noqa: E731
        if step(plain.features[i]) > 5.0 and warped.lengths[i] >= 20 and plain.lengths[i] >= 20:
            speeds.append(step(warped.features[i]) / step(plain.features[i]))
    assert speeds and not np.allclose(speeds, 1.0, atol=0.02)
    assert all(1 / 1.5 - 0.15 < s < 1.5 + 0.15 for s in speeds)


def test_content_balanced_draws_give_rare_contents_their_share(prepared):
    _, ds, _ = prepared
    assert clip_content("x/dataset-1_dance-short_normal_001.bvh") == "dance-short"
    assert clip_content("other_clip.bvh") == "other"
    contents = np.array(window_contents(ds, "train"))
    names, counts = np.unique(contents, return_counts=True)
    assert len(names) >= 2 and counts.max() >= 2 * counts.min()  # the fixture's contents are uneven
    assert content_balanced_weights(ds, "train", 0.0) is None  # off: the uniform draw, same random stream
    assert torch.equal(draw_batch(ds, "train", 8, np.random.default_rng(1)).index,
                       draw_batch(ds, "train", 8, np.random.default_rng(1), weights=None).index)

    def shares(weights, subset=None):
        rows = draw_batch(ds, "train", 6000, np.random.default_rng(2), weights=weights, subset=subset).index.numpy()
        return np.array([(contents[rows] == n).mean() for n in names]), rows

    uniform, _ = shares(None)
    assert np.allclose(uniform, counts / counts.sum(), atol=0.03)
    equal, _ = shares(content_balanced_weights(ds, "train", 1.0))
    assert np.allclose(equal, 1 / len(names), atol=0.03)
    half = content_balanced_weights(ds, "train", 0.5)
    assert np.isclose(half.sum(), 1.0)
    between, _ = shares(half)
    rare = counts.argmin()
    assert uniform[rare] + 0.02 < between[rare] < equal[rare] - 0.02
    shard = np.arange(len(contents))[1::2]  # a DDP rank's shard: drawn only from it, still balanced
    _, rows = shares(half, shard)
    assert set(rows.tolist()) <= set(shard.tolist())


def test_arm_mixing_gives_windows_another_windows_arms(prepared):
    """train.arm_mix_prob: a mixed window's arm rotations are, frame for frame, those of another window of the same
    batch that is at least as long; every other number (root path, hips, spine, head, legs) is its own; off draws
    nothing extra."""
    _, ds, _ = prepared
    cols = arm_columns(ds)
    names = ds.skeleton.names
    arm_joints = {ds.layout.feature_joints[(c - 3) // 6] for c in cols}
    assert sorted(names[j] for j in arm_joints) == sorted(
        f"{part}_{side}" for part in ("Shoulder", "UpperArm", "LowerArm", "Hand") for side in "LR")
    split = ds.meta["clips"][_clip_index(ds, SHORT)]["split"]  # the padded window's split: partners differ in length
    B = 64
    plain = draw_batch(ds, split, B, np.random.default_rng(3))
    mixed = draw_batch(ds, split, B, np.random.default_rng(3), arm_mix_prob=1.0, arm_cols=cols)
    assert torch.equal(plain.index, mixed.index) and torch.equal(plain.lengths, mixed.lengths)
    rest = np.setdiff1d(np.arange(ds.layout.feature_dim), cols)
    assert torch.equal(plain.features[..., rest], mixed.features[..., rest])
    lengths = plain.lengths.numpy()
    assert lengths.min() < lengths.max()  # the short clip is in the batch
    source = {}
    for i in range(B):
        source[i] = [j for j in range(B) if torch.equal(mixed.features[i][..., cols], plain.features[j][..., cols])]
        assert source[i]  # its own arms or another window's, never anything else
        if i not in source[i]:  # took a partner's: never a shorter one (its padding under this window's frames)
            assert all(lengths[j] >= lengths[i] for j in source[i])
    assert sum(i not in source[i] for i in range(B)) >= B // 2
    shortest = np.flatnonzero(lengths == lengths.min())
    assert all(any(j != i for j in source[i]) for i in shortest)  # every partner is long enough for these
    off = np.random.default_rng(3)
    draw_batch(ds, split, B, off, arm_mix_prob=0.0, arm_cols=cols)
    ref = np.random.default_rng(3)
    draw_batch(ds, split, B, ref)
    assert off.random() == ref.random()  # 0 draws nothing extra: runs without it are unchanged
    with pytest.raises(ValueError, match="arm_cols"):
        draw_batch(ds, split, 4, np.random.default_rng(0), arm_mix_prob=0.5)


def test_arm_columns_need_sided_joint_names(prepared):
    """A skeleton whose joint names say no side (Hand1 / Hand2, say) cannot be mixed by arm: a named error."""
    _, ds, _ = prepared
    unsided = [re.sub(r"_([LR])$", lambda m: "1" if m.group(1) == "L" else "2", n) for n in ds.skeleton.names]
    stand_in = SimpleNamespace(layout=ds.layout, path=ds.path,
                               skeleton=SimpleNamespace(names=unsided, parents=ds.skeleton.parents))
    with pytest.raises(ConfigError, match="train.arm_mix_prob: .*no sided joints outside the legs"):
        arm_columns(stand_in)
