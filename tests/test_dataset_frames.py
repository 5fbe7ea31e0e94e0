"""Canonical frames on the prepared sample dataset (kinetween.data.features): canonicalize_window equals
motion_to_features in the reference frame, to_frame and from_frame round trip in numpy and torch, batched frames
equal single ones, a Motion's frame and its features' frame agree (features_to_motion undoes both), and
rotate_about_up turns the facing."""

from pathlib import Path

import numpy as np
import pytest
import torch

from kinetween.data.bvh import load_bvh
from kinetween.data.dataset import iterate_windows
from kinetween.data.features import (WORLD, CanonicalFrame, canonical_frame, canonicalize_window, features_to_motion,
                                     from_frame, motion_to_features, reference_frame, rotate_about_up, to_frame)
from kinetween.data.kinematics import global_positions
from dataset_helpers import CLIPS, REAL
from dataset_helpers import prepared_fixture, source_fixture  # noqa: F401 (fixtures)


@pytest.mark.parametrize("phase", [0, 1])
def test_canonicalize_window_matches_motion_to_features(prepared, phase):
    _, ds, _ = prepared
    # The longest training clip (training keeps both frame phases).
    c, clip = max((x for x in enumerate(ds.meta["clips"]) if x[1]["split"] == "train"), key=lambda x: x[1]["source_frames"])
    assert clip["source_frames"] >= 200
    motion = load_bvh(REAL / Path(clip["path"]).name).resample(15.0, phase)
    (seq,) = np.flatnonzero((ds.arrays["sequence_clip"] == c) & (ds.arrays["sequence_phase"] == phase))
    world, yaw = ds.sequence(seq)
    np.testing.assert_allclose(world, motion_to_features(motion, ds.layout, CanonicalFrame(0.0, np.zeros(3))), atol=1e-5)
    for r in (0, 37, motion.num_frames - 1):
        expected = motion_to_features(motion, ds.layout, canonical_frame(motion, ds.layout, r))
        np.testing.assert_allclose(canonicalize_window(world.astype(np.float64), yaw.astype(np.float64), r, ds.layout),
                                   expected, atol=1e-3)
        got = canonicalize_window(torch.from_numpy(world), torch.from_numpy(yaw), r)
        np.testing.assert_allclose(got.numpy(), expected, atol=2e-3)
    # A batch with one reference frame per window.
    win = np.stack([world[10:85], world[25:100]]), np.stack([yaw[10:85], yaw[25:100]])
    got = canonicalize_window(torch.from_numpy(win[0]), torch.from_numpy(win[1]), torch.tensor([5, 60]))
    for b, (a, r) in enumerate([(10, 5), (25, 60)]):
        expected = motion_to_features(motion.slice(a, a + 75), ds.layout, canonical_frame(motion, ds.layout, a + r))
        np.testing.assert_allclose(got[b].numpy(), expected, atol=2e-3)


def _train_windows(ds, n=6):
    b = next(iterate_windows(ds, "train", batch_size=n))
    return b.features.double(), b.yaw.double()


def test_to_frame_and_from_frame_round_trip_numpy_and_torch(prepared):
    _, ds, _ = prepared
    world, _ = _train_windows(ds)
    frame = CanonicalFrame(torch.linspace(-3.0, 3.0, len(world), dtype=torch.float64),
                           torch.tensor([[40.0, 0.0, -25.0]], dtype=torch.float64).expand(len(world), 3))
    there = to_frame(world, frame)
    assert (there[..., [0, 2]] - world[..., [0, 2]]).abs().max() > 1.0 and torch.equal(there[..., 9:], world[..., 9:])
    torch.testing.assert_close(from_frame(there, frame), world, atol=1e-9, rtol=0)
    # numpy features, numpy frame: the same numbers; a torch frame on numpy features works too.
    np_frame = CanonicalFrame(frame.yaw.numpy(), frame.origin.numpy())
    np.testing.assert_allclose(to_frame(world.numpy(), np_frame), there.numpy(), atol=1e-12)
    np.testing.assert_allclose(from_frame(to_frame(world.numpy(), frame), frame), world.numpy(), atol=1e-9)
    # float32 features take the frame's numbers in float32.
    assert to_frame(world.float(), frame).dtype == torch.float32


def test_batched_frames_equal_single_ones(prepared):
    _, ds, _ = prepared
    world, yaw = _train_windows(ds)
    index = torch.tensor([0, 5, 74, 30, 12, 60])
    for stored in (yaw, None):  # the stored facing, or measured from the features
        frames = reference_frame(world, ds.layout, ds.skeleton.parents, index, yaw=stored)
        assert frames.yaw.shape == (6,) and frames.origin.shape == (6, 3) and not frames.origin[:, 1].any()
        out = to_frame(world, frames)
        for b in range(len(world)):
            one = reference_frame(world[b], ds.layout, ds.skeleton.parents, int(index[b]),
                                  yaw=None if stored is None else stored[b])
            assert one.yaw.shape == () and one.origin.shape == (3,)
            torch.testing.assert_close(one.yaw, frames.yaw[b], atol=1e-12, rtol=0)
            torch.testing.assert_close(to_frame(world[b], one), out[b], atol=1e-9, rtol=0)
            # a single frame applied to a batch applies to every window
            torch.testing.assert_close(to_frame(world, one)[b], out[b], atol=1e-9, rtol=0)
        # In its own frame, the reference frame is at the ground origin, facing +Z.
        ref = out[torch.arange(6), index]
        assert float(ref[:, [0, 2]].abs().max()) < 1e-9
        again = reference_frame(out, ds.layout, ds.skeleton.parents, index)
        assert float(again.yaw.abs().max()) < 2e-3  # stored (float32) and measured facing agree to ~1e-4
    # numpy in, numpy out; the same frame as torch.
    np_frame = reference_frame(world.numpy(), ds.layout, ds.skeleton.parents, index.numpy())
    assert isinstance(np_frame.yaw, np.ndarray)
    np.testing.assert_allclose(np_frame.yaw, frames.yaw.numpy(), atol=1e-12)


def test_motion_frames_and_features_agree(prepared):
    """canonical_frame (of a Motion) and reference_frame (of its features) give one frame; motion_to_features in a
    frame is to_frame of the world features; features_to_motion undoes both."""
    _, ds, _ = prepared
    motion = load_bvh(REAL / CLIPS[0]).resample(15.0, 0)
    world = motion_to_features(motion, ds.layout, WORLD).astype(np.float64)
    for r in (0, 40):
        frame = canonical_frame(motion, ds.layout, r)
        np.testing.assert_allclose(motion_to_features(motion, ds.layout, frame), to_frame(world, frame), atol=1e-4)
        measured = reference_frame(world, ds.layout, ds.skeleton.parents, r)
        assert abs(float(measured.yaw) - frame.yaw) < 1e-4
        np.testing.assert_allclose(measured.origin, frame.origin, atol=1e-4)
        back = features_to_motion(motion_to_features(motion, ds.layout, frame), ds.layout, motion.skeleton, 15.0,
                                  frame)
        np.testing.assert_allclose(global_positions(back), global_positions(motion), atol=2e-3)


def test_rotate_about_up_turns_facing():
    feats = np.zeros((1, 2, 9))
    feats[..., :3] = [1.0, 5.0, 0.0]
    feats[..., 3:9] = [1, 0, 0, 1, 0, 0]  # identity rotation
    out, yaw = rotate_about_up(feats, np.array([[0.0, 3.0]]), np.pi / 2)
    np.testing.assert_allclose(out[0, 0, :3], [0.0, 5.0, -1.0], atol=1e-12)  # +X turned 90 deg about +Y is -Z
    np.testing.assert_allclose(yaw, [[np.pi / 2, 3.0 + np.pi / 2 - 2 * np.pi]])
