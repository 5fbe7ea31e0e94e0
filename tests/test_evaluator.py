"""The evaluator (FID / Diversity / Multimodality embedding): its input, corruptions, save/load round trip,
determinism, and that the shipped one tells frozen and interpolated motion from real motion."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from kinetween.cli import main
from kinetween.data.dataset import iterate_windows, load_dataset
from kinetween.data.features import canonicalize_window, reference_frame, to_frame
from kinetween.data.interpolation import interpolation, zero_velocity
from kinetween.errors import CheckpointError
from kinetween.evaluation.evaluate import DEFAULT_EVALUATOR
from kinetween.evaluation.evaluator import CLASSES, CORRUPTIONS, corrupt, load_evaluator, motion_input, train_evaluator
from kinetween.evaluation.metrics import fid


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def windows(sample_dataset):
    """The sample dataset and every window of it (all splits), canonical at frame 0."""
    ds = load_dataset(sample_dataset)
    xs, pads, lengths = [], [], []
    for split in ("train", "val", "test"):
        for b in iterate_windows(ds, split):
            xs.append(canonicalize_window(b.features.double(), b.yaw.double(), 0).float())
            pads.append(b.pad_mask)
            lengths.append(b.lengths)
    return ds, torch.cat(xs), torch.cat(pads), torch.cat(lengths)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, sample_dataset):
    out = tmp_path_factory.mktemp("evaluator")
    a = train_evaluator(sample_dataset, out / "a", steps=6, batch_size=8, seed=3)
    b = train_evaluator(sample_dataset, out / "b", steps=6, batch_size=8, seed=3)
    c = train_evaluator(sample_dataset, out / "c", steps=6, batch_size=8, seed=4)
    return out, (a, b, c)


def test_input_is_root_relative_positions_and_velocities(windows):
    ds, x, pad, _ = windows
    inp = motion_input(x[:4].double(), ds.layout, ds.skeleton.parents, ds.fps)
    J = (inp.shape[-1] - 3) // 6
    pose, vel, ground = inp[..., :3 * J], inp[..., 3 * J:6 * J], inp[..., 6 * J:6 * J + 2]
    assert pose[..., [0, 2]].abs().max() < 1e-4  # the trajectory joint over its ground
    assert ground[:, 0].abs().max() < 1e-4  # canonical at frame 0
    # velocity = change of the global position per second
    glob = pose.reshape(4, -1, J, 3).clone()
    glob[..., [0, 2]] += ground[:, :, None]
    assert torch.allclose(vel[:, 1:].reshape(4, -1, J, 3), (glob[:, 1:] - glob[:, :-1]) * ds.fps, atol=1e-2)
    assert (inp[..., -1] == 1).all()
    # a frozen window has zero velocity after each key
    frozen = zero_velocity(x[:1], torch.zeros(1, x.shape[1], dtype=torch.bool).index_fill_(1, torch.tensor([0]), True))
    assert motion_input(frozen, ds.layout, ds.skeleton.parents, ds.fps)[..., 3 * J:6 * J].abs().max() < 1e-3


def test_corruptions_keep_shape_frame_and_change_the_motion(windows):
    ds, x, pad, lengths = windows
    rng = np.random.default_rng(0)
    n = min(6, len(x))
    for k, name in enumerate(CORRUPTIONS):
        bad = corrupt(x[:n].double(), lengths[:n].numpy(), np.full(n, k), rng, ds.layout, ds.skeleton.parents)
        assert bad.shape == x[:n].shape and torch.isfinite(bad).all()
        assert bad[:, 0, [0, 2]].abs().max() < 1e-4, name  # re-canonical at frame 0
        assert (bad - x[:n].double()).abs().max() > 1e-3, name


def test_train_save_load_round_trip_and_determinism(trained, windows):
    out, (a, b, c) = trained
    ds, x, pad, _ = windows
    meta = json.loads((out / "a" / "config.json").read_text())
    assert meta["format"] == "kinetween-evaluator" and meta["classes"] == list(CLASSES)
    v = a["validation"]
    assert v["rmse_normalised"] > 0 and v["rmse_cm"] > 0 and set(v["accuracy"]) == set(CLASSES)
    assert a["parameters"] * 4 < 2.5e6  # stays a small shipped asset
    ev = load_evaluator(out / "a")
    emb = ev.embed_features(x, pad)
    assert emb.shape == (len(x), 256) and np.isfinite(emb).all()
    assert np.array_equal(emb, load_evaluator(out / "a").embed(ev.normalizer.normalize(x), pad))
    # Same seed, same evaluator; another seed, another one.
    assert np.array_equal(emb, load_evaluator(out / "b").embed_features(x, pad))
    assert not np.allclose(emb, load_evaluator(out / "c").embed_features(x, pad))
    assert {k: a[k] for k in ("final_train_mse", "final_train_ce")} == {k: b[k] for k in ("final_train_mse",
                                                                                          "final_train_ce")}
    with pytest.raises(CheckpointError, match="config.json"):
        load_evaluator(out / "missing")
    (out / "old").mkdir()
    (out / "old" / "config.json").write_text(json.dumps({"format": "kinetween-evaluator", "format_version": 1}))
    with pytest.raises(CheckpointError, match="format_version 1, this kinetween reads 2"):
        load_evaluator(out / "old")


def test_cli_train_evaluator_prints_the_summary(sample_dataset, tmp_path, capsys):
    assert main(["train-evaluator", "--data", str(sample_dataset), "--out", str(tmp_path / "ev"), "--steps", "2"]) == 0
    out = capsys.readouterr().out
    assert "parameters" in out and "accuracy" in out and "real" in out
    load_evaluator(tmp_path / "ev")


@pytest.mark.skipif(not (DEFAULT_EVALUATOR / "config.json").exists(), reason="no shipped evaluator")
def test_shipped_evaluator_tells_frozen_and_interpolated_windows_from_real_ones(windows):
    """On the fixture clips' full-length windows (some of these clips are in the evaluator's training split; the
    README's numbers are on unseen clips): each real window's embedding is farther from its frozen (zero-velocity)
    and interpolated versions (10 random keys, as ``evaluate`` draws them) than from its nearest other real
    window, the classifier tells them apart, and FID against real windows ranks real << interpolation, frozen."""
    ds, x, pad, lengths = windows
    x = x[~pad.any(1)]
    ev = load_evaluator(DEFAULT_EVALUATOR)
    rng = np.random.default_rng(0)
    keys = torch.zeros(x.shape[:2], dtype=torch.bool)
    for i in range(len(x)):
        keys[i, rng.choice(x.shape[1], size=10, replace=False)] = True
    frozen, interp = _frame0(zero_velocity(x, keys), ds), _frame0(interpolation(x, keys), ds)
    e_real, e_zero, e_interp = ev.embed_features(x), ev.embed_features(frozen), ev.embed_features(interp)
    d = np.linalg.norm(e_real[:, None] - e_real[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    nearest_real = d.min(1)
    assert (np.linalg.norm(e_zero - e_real, axis=-1) > nearest_real).mean() >= 0.9
    assert (np.linalg.norm(e_interp - e_real, axis=-1) > nearest_real).mean() >= 0.8
    assert ev.classify(x)[:, 0].mean() > 0.8  # probability of "real"
    assert ev.classify(frozen)[:, 0].mean() < 0.2 and ev.classify(interp)[:, 0].mean() < 0.2
    half = len(x) // 2
    real_fid = fid(e_real[:half], e_real[half:2 * half])
    assert fid(e_zero[:half], e_real[half:2 * half]) > 5 * real_fid
    assert fid(e_interp[:half], e_real[half:2 * half]) > 3 * real_fid


def _frame0(x, ds):
    """Re-canonicalised at frame 0, as ``evaluate`` embeds generated windows."""
    return to_frame(x.double(), reference_frame(x, ds.layout, ds.skeleton.parents, 0)).float()
