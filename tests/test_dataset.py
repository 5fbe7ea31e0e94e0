"""Tests for kinetween.data.dataset on the five real sample clips plus a few doctored ones."""

import json
import re
import shutil
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from kinetween.cli import main
from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.dataset import (SPLITS, _warped_frames, arm_columns, clip_content, content_balanced_weights,
                                    draw_batch, iterate_windows, load_dataset, window_contents)
from kinetween.data.features import (WORLD, CanonicalFrame, canonical_frame, canonicalize_window, features_to_motion,
                                     from_frame, motion_to_features, reference_frame, rotate_about_up, std_floor,
                                     to_frame)
from kinetween.data.kinematics import global_positions
from kinetween.data.prepare import prepare
from kinetween.data.rotations import rot6d_to_rotmat, rotmat_to_rot6d
from kinetween.errors import ConfigError, DatasetError

REAL = Path(__file__).parent / "fixtures" / "real"
CLIPS = sorted(p.name for p in REAL.glob("*.bvh"))
SHORT = "dataset-2_run_active_001.bvh"  # 68 frames at 30 fps -> 34 at 15 fps: shorter than a 75-frame window


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """The real clips (two in a subfolder), a malformed file, a clip too short to keep, and one whose forearm is
    longer (a different skeleton)."""
    src = tmp_path_factory.mktemp("src")
    (src / "sub").mkdir()
    for i, name in enumerate(CLIPS):
        shutil.copy(REAL / name, src / ("sub" if i < 2 else ".") / name)
    (src / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n}\n")
    m = load_bvh(REAL / CLIPS[0])
    save_bvh(m.slice(0, 20), src / "tiny.bvh")  # 10 frames at 15 fps < min_frames 15
    arm = m.skeleton.index("LowerArm_L")
    pos = m.local_positions.copy()
    pos[:, arm] *= 1.5
    save_bvh(m.with_frames(m.local_rotations, pos), src / "zz_long_arm.bvh")
    return src


@pytest.fixture(scope="module")
def prepared(source, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "ds"
    with pytest.warns(UserWarning) as record:
        summary = prepare(source, out, workers=2, progress=False)
    return summary, load_dataset(out), [str(w.message) for w in record]


def _clip_index(ds, name):
    return next(i for i, c in enumerate(ds.meta["clips"]) if c["path"].endswith(name))


def test_prepare_writes_files_and_shapes(prepared):
    summary, ds, _ = prepared
    assert (ds.path / "arrays.npz").is_file() and (ds.path / "meta.json").is_file()
    assert ds.layout.feature_dim == 3 + 6 * 21 == 129
    assert ds.arrays["features"].shape == (ds.arrays["sequence_offsets"][-1], 129)
    assert ds.arrays["features"].dtype == np.float32 and ds.arrays["yaw"].dtype == np.float32
    assert ds.skeleton.num_joints == 22 and ds.fps == 15.0 and ds.window == 75
    assert sorted(c["path"] for c in ds.meta["clips"]) == sorted(["sub/" + n for n in CLIPS[:2]] + CLIPS[2:])
    assert summary.files == 8 and sum(summary.clips.values()) == 5
    text = str(summary)
    assert "train" in text and "unreadable: 1" in text and "minutes" in text
    total = sum(load_bvh(REAL / n).num_frames for n in CLIPS) / 30 / 60
    assert sum(summary.minutes.values()) == pytest.approx(total, abs=0.01)  # phase 0 at 15 fps covers every clip


def test_splits_are_disjoint_by_clip(prepared):
    _, ds, _ = prepared
    clip_of = ds.arrays["sequence_clip"]
    per_split = {s: set(clip_of[ds.windows(s)[:, 0]]) for s in SPLITS}
    assert [len(per_split[s]) for s in SPLITS] == [3, 1, 1]
    assert not (per_split["train"] & per_split["val"] or per_split["train"] & per_split["test"]
                or per_split["val"] & per_split["test"])
    for s in SPLITS:
        assert {ds.meta["clips"][c]["split"] for c in per_split[s]} == {s}
        phases = set(ds.arrays["sequence_phase"][ds.windows(s)[:, 0]])
        assert phases == ({0, 1} if s == "train" else {0})  # both frame phases train; evaluation uses phase 0
    train = ds.windows("train")
    seq = np.bincount(train[:, 0]).argmax()  # the longest training sequence: dense windows every 9 frames
    starts, n = train[train[:, 0] == seq, 1], ds.arrays["sequence_offsets"][seq + 1] - ds.arrays["sequence_offsets"][seq]
    assert starts[0] == 0 and set(np.diff(starts)[:-1]) == {9} and starts[-1] == n - 75  # the last is flush with the end
    for s in ("val", "test"):
        w = ds.windows(s)
        assert (w[1:, 1] - w[:-1, 1] >= w[:-1, 2])[w[1:, 0] == w[:-1, 0]].all()  # no overlap


def test_stats_come_from_canonical_training_windows(prepared):
    _, ds, _ = prepared
    mean, std = ds.normalizer.mean, ds.normalizer.std
    assert mean.shape == std.shape == (129,) and np.isfinite(mean).all() and np.isfinite(std).all()
    assert (std > 0).all() and std[0] > 1.0 and std[2] > 1.0  # centimetres of ground-plane travel
    frames = []
    for b in iterate_windows(ds, "train", batch_size=7):
        x = canonicalize_window(b.features.double(), b.yaw.double(), 0)
        frames.append(x[~b.pad_mask])
    x = torch.cat(frames).numpy()
    np.testing.assert_allclose(mean, x.mean(0), atol=1e-4)
    np.testing.assert_allclose(std, np.maximum(x.std(0), std_floor(129)), rtol=1e-4, atol=1e-5)


def test_short_clip_is_one_padded_window(prepared):
    _, ds, _ = prepared
    c = _clip_index(ds, SHORT)
    split = ds.meta["clips"][c]["split"]
    rows = np.flatnonzero(ds.arrays["sequence_clip"][ds.windows(split)[:, 0]] == c)
    assert len(rows) == (2 if split == "train" else 1)
    assert set(ds.windows(split)[rows, 2]) == {34}
    batch = next(b for b in iterate_windows(ds, split, batch_size=1000))
    k = int(rows[0])
    assert batch.lengths[k] == 34 and batch.pad_mask[k, :34].sum() == 0 and batch.pad_mask[k, 34:].all()
    assert torch.equal(batch.features[k, 40], batch.features[k, 33])  # padding repeats the last frame


def test_unreadable_too_short_and_refused_are_reported(prepared):
    summary, ds, messages = prepared
    assert len(summary.unreadable) == 1 and "broken.bvh:5" in summary.unreadable[0]
    assert any("broken.bvh" in m for m in messages) and any("zz_long_arm.bvh" in m for m in messages)
    assert len(summary.refused) == 1 and "zz_long_arm.bvh" in summary.refused[0]
    assert "LowerArm_L" in summary.refused[0]
    assert len(summary.dropped) == 1 and "tiny.bvh" in summary.dropped[0]
    assert ds.meta["counts"]["dropped"] == 1 and ds.meta["counts"]["refused"] == 1


def test_a_differing_file_named_explicitly_is_an_error(source, tmp_path):
    with pytest.raises(DatasetError, match="zz_long_arm.bvh.*differs"):
        prepare([REAL, source / "zz_long_arm.bvh"], tmp_path / "out", workers=1, progress=False)
    assert not (tmp_path / "out").exists()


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


def test_rotate_about_up_turns_facing():
    feats = np.zeros((1, 2, 9))
    feats[..., :3] = [1.0, 5.0, 0.0]
    feats[..., 3:9] = [1, 0, 0, 1, 0, 0]  # identity rotation
    out, yaw = rotate_about_up(feats, np.array([[0.0, 3.0]]), np.pi / 2)
    np.testing.assert_allclose(out[0, 0, :3], [0.0, 5.0, -1.0], atol=1e-12)  # +X turned 90 deg about +Y is -Z
    np.testing.assert_allclose(yaw, [[np.pi / 2, 3.0 + np.pi / 2 - 2 * np.pi]])


def test_paper_rotations_duplicate_training_windows(source, prepared, tmp_path):
    _, ds, _ = prepared
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prepare(source, tmp_path / "rot", workers=1, progress=False, paper_rotations=2)
    rot = load_dataset(tmp_path / "rot")
    assert len(rot.windows("train")) == 2 * len(ds.windows("train"))
    assert np.abs(rot.arrays["window_yaw_train"]).min() > 0 and not rot.arrays["window_yaw_val"].any()
    np.testing.assert_allclose(rot.normalizer.mean, ds.normalizer.mean, atol=1e-4)
    b = next(iterate_windows(rot, "train", batch_size=2))  # one window with its two yaws
    c = canonicalize_window(b.features.double(), b.yaw.double(), 0)
    assert (b.features[0, :, 0] - b.features[1, :, 0]).abs().max() > 1.0
    torch.testing.assert_close(c[0], c[1], atol=2e-3, rtol=0)


def test_prepare_is_deterministic_and_overwrites_only_datasets(prepared, source, tmp_path):
    summary, ds, _ = prepared
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        again = prepare(source, tmp_path / "again", workers=1, progress=False)
        assert again.data_hash == summary.data_hash == ds.meta["data_hash"]
        assert json.loads((tmp_path / "again" / "meta.json").read_text())["clips"] == ds.meta["clips"]
        prepare(source, tmp_path / "again", workers=1, progress=False)  # an existing dataset is replaced
        (tmp_path / "other").mkdir()
        (tmp_path / "other" / "notes.txt").write_text("mine")
        with pytest.raises(DatasetError, match="other.*not a kinetween dataset"):
            prepare(source, tmp_path / "other", workers=1, progress=False)
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_load_dataset_names_the_bad_file(prepared, tmp_path):
    _, ds, _ = prepared
    bad = tmp_path / "bad"
    shutil.copytree(ds.path, bad)
    meta = (bad / "meta.json").read_text()
    (bad / "meta.json").write_text(meta[: len(meta) // 2])
    with pytest.raises(DatasetError, match="meta.json"):
        load_dataset(bad)
    (bad / "meta.json").write_text(meta.replace('"format_version": 1', '"format_version": 99'))
    with pytest.raises(DatasetError, match="meta.json: format_version 99"):
        load_dataset(bad)
    (bad / "meta.json").write_text(meta)
    data = (bad / "arrays.npz").read_bytes()
    (bad / "arrays.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="arrays.npz"):
        load_dataset(bad)
    (bad / "arrays.npz").unlink()
    with pytest.raises(DatasetError, match="arrays.npz: missing"):
        load_dataset(bad)
    with pytest.raises(DatasetError, match="meta.json: missing"):
        load_dataset(tmp_path / "nowhere")


def test_cli_prepare(tmp_path, capsys):
    assert main(["prepare", str(REAL), "--out", str(tmp_path / "ds"), "--workers", "1", "--window", "40"]) == 0
    out = capsys.readouterr().out
    assert "windows of 40 frames" in out and "val" in out
    assert load_dataset(tmp_path / "ds").window == 40


# --------------------------------------------------------------------------------------- other rigs

def test_another_rig_is_retargeted_onto_the_body_and_an_unmappable_one_refused(tmp_path):
    """The sample clips, the walk on a Mixamo-named, Z-up, metre, A-pose rig with a split spine, a twist bone
    and fingers (tests/test_retarget.py), and a skeleton without arms: one dataset, the rig's clip on the body
    (its entry says so, no body joint absent) with the walk's own joint positions, the armless one refused."""
    from test_retarget import everything
    from kinetween.data.kinematics import global_positions

    src = tmp_path / "src"
    src.mkdir()
    for name in CLIPS:
        shutil.copy(REAL / name, src / name)
    walk = load_bvh(REAL / "dataset-1_walk_happy_002.bvh")
    save_bvh(everything(walk), src / "zz_mixamo_walk.bvh")
    shutil.copy(REAL.parent / "synthetic_root_positions.bvh", src / "zz_no_arms.bvh")
    with pytest.warns(UserWarning, match="zz_no_arms.bvh.*does not map onto the body: left arm"):
        summary = prepare(src, tmp_path / "ds", workers=1, progress=False)
    ds = load_dataset(tmp_path / "ds")
    assert len(summary.retargeted) == 1 and "zz_mixamo_walk.bvh" in summary.retargeted[0]
    assert len(summary.refused) == 1 and "zz_no_arms.bvh" in summary.refused[0]
    entry = ds.meta["clips"][_clip_index(ds, "zz_mixamo_walk.bvh")]
    assert entry["retargeted_from"].startswith(f"{everything(walk).skeleton.num_joints} joints, root ")
    assert entry["absent_joints"] == [] and ds.meta["counts"]["retargeted"] == 1
    assert all("retargeted_from" not in c for c in ds.meta["clips"] if not c["path"].startswith("zz_"))
    assert "retargeted (another rig onto the body): 1" in str(summary)
    # the retargeted sequence is the walk again: the same features as the walk's own clip, to a fraction of a cm
    seqs = {ds.meta["clips"][c]["path"]: i for i, (c, ph) in enumerate(zip(ds.arrays["sequence_clip"],
                                                                           ds.arrays["sequence_phase"])) if ph == 0}
    o = ds.arrays["sequence_offsets"]
    a, b = seqs["zz_mixamo_walk.bvh"], seqs["dataset-1_walk_happy_002.bvh"]
    fa, fb = ds.arrays["features"][o[a]:o[a + 1]], ds.arrays["features"][o[b]:o[b + 1]]
    assert fa.shape == fb.shape
    pa, pb = (global_positions(features_to_motion(f, ds.layout, ds.skeleton, ds.fps)) for f in (fa, fb))
    err = np.linalg.norm(pa - pb, axis=-1)
    assert err.max() < 0.1  # cm, every joint of every frame


@pytest.mark.skipif(not (Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu_salsa").is_dir(),
                    reason="../shared/data is not here")
def test_real_rigs_are_retargeted_with_their_absent_joints_named(tmp_path):
    from test_retarget import SHARED

    src = tmp_path / "src"
    src.mkdir()
    for name in CLIPS:
        shutil.copy(REAL / name, src / name)
    salsa = sorted((SHARED / "cmu_salsa").glob("*.bvh"))[:1]
    if not salsa:
        pytest.skip("no BVH in cmu_salsa")
    shutil.copy(salsa[0], src / "zz_salsa.bvh")
    summary = prepare(src, tmp_path / "ds", workers=1, progress=False)
    ds = load_dataset(tmp_path / "ds")
    entry = ds.meta["clips"][_clip_index(ds, "zz_salsa.bvh")]
    assert "retargeted_from" in entry and len(summary.retargeted) == 1
    assert any(j.startswith("Toe") for j in entry["absent_joints"])  # cmu_salsa has no toes (issue 27)


def test_clips_on_the_body_are_kept_when_other_rigs_are_more(tmp_path):
    """One clip on the training skeleton and two on another rig: the body's clip is kept as it is and the other
    rig's two are retargeted onto it (the body is the target, not the larger group)."""
    from test_retarget import everything

    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(REAL / CLIPS[0], src / CLIPS[0])
    for name in CLIPS[1:3]:
        save_bvh(everything(load_bvh(REAL / name)), src / f"rig_{name}")
    summary = prepare(src, tmp_path / "ds", workers=1, progress=False)
    ds = load_dataset(tmp_path / "ds")
    assert tuple(ds.skeleton.names) == tuple(load_bvh(REAL / CLIPS[0]).skeleton.names)
    assert len(summary.retargeted) == 2 and not summary.refused
    assert sorted(c["path"] for c in ds.meta["clips"] if "retargeted_from" in c) == \
        sorted(f"rig_{n}" for n in CLIPS[1:3])
