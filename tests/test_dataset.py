"""Tests for kinetween.data.prepare and load_dataset on the five real sample clips plus a few doctored ones: the
files and shapes written, splits disjoint by clip, normaliser stats from canonical training windows, the short
clip as one padded window, unreadable, too-short and refused clips reported, paper rotations, determinism and
overwriting only datasets, a bad dataset file named, and `kinetween prepare`. Canonical frames are in
test_dataset_frames.py, drawing batches in test_dataset_batches.py, clips of other rigs in test_dataset_rigs.py."""

import json
import shutil
import warnings

import numpy as np
import pytest
import torch

from kinetween.cli import main
from kinetween.data.bvh import load_bvh
from kinetween.data.dataset import SPLITS, iterate_windows, load_dataset
from kinetween.data.features import canonicalize_window, std_floor
from kinetween.data.prepare import prepare
from kinetween.errors import DatasetError
from dataset_helpers import CLIPS, REAL, SHORT, _clip_index
from dataset_helpers import prepared_fixture, source_fixture  # noqa: F401 (fixtures)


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
