"""Tests for training/soup.py: the mean of fine-tuned checkpoints' weights, and what it refuses to average."""

import dataclasses

import pytest
import torch
from safetensors.torch import load_file

from kinetween.data.dataset import iterate_windows, load_dataset
from kinetween.diffusion.conditioning import KinetweenModel
from kinetween.errors import CheckpointError
from kinetween.sampling.inbetween import generate
from kinetween.training.checkpoint import load_model, read_config
from kinetween.training.loop import train
from kinetween.training.soup import average_checkpoints

from conftest import tiny_config


@pytest.fixture(scope="module")
def runs(sample_dataset, tmp_path_factory):
    """Two short runs that differ in their augmentation and learning rate (same seed: the same residual scale),
    one with another train.seed, one of another model size (the last two only need to exist: one step each)."""
    root = tmp_path_factory.mktemp("soup")
    out = {}
    for name, cfg in {"a": tiny_config(2, eval_every=2),
                      "b": tiny_config(2, eval_every=2, lr=5e-4, mirror_prob=0.5),
                      "seed": tiny_config(1, eval_every=1, seed=3)}.items():
        train(cfg, sample_dataset, root / name, progress=False)
        out[name] = root / name / "last"
    big = tiny_config(1, eval_every=1)
    big = dataclasses.replace(big, model=dataclasses.replace(big.model, ff_dim=big.model.ff_dim * 2))
    train(big, sample_dataset, root / "big", progress=False)
    out["big"] = root / "big" / "last"
    return out


def _weights(path):
    return load_file(str(path / "model.safetensors"))


def test_soup_is_the_mean_of_the_weights_and_samples(runs, sample_dataset, tmp_path):
    scored = []
    info = average_checkpoints([runs["a"], runs["b"]], tmp_path / "soup", score=lambda m: scored.append(m) or 0.5)
    assert len(scored) == 1 and isinstance(scored[0], KinetweenModel)  # scored once, as the loaded soup
    assert read_config(tmp_path / "soup")["info"]["best_val"] == 0.5  # and the score saved with it
    a, b, soup = _weights(runs["a"]), _weights(runs["b"]), _weights(tmp_path / "soup")
    assert a.keys() == soup.keys() and any(not torch.equal(a[k], b[k]) for k in a)
    for k in a:
        torch.testing.assert_close(soup[k], (a[k].float() + b[k].float()) / 2, rtol=0, atol=1e-7)
    assert [p["path"] for p in info["soup"]] == [str(runs["a"]), str(runs["b"])] and info["best_val"] == 0.5
    same = average_checkpoints([runs["a"], runs["a"]], tmp_path / "same")
    assert all(torch.equal(v, _weights(tmp_path / "same")[k]) for k, v in a.items())  # a run with itself: itself
    model = load_model(tmp_path / "soup", require_checksums=True)  # checksummed, loadable, and it in-betweens
    known = next(iterate_windows(load_dataset(sample_dataset), "train", 2, model.window)).features
    keys = torch.zeros(model.window, dtype=torch.bool)
    keys[[0, 20, model.window - 1]] = True
    out = generate(model, known, keys, generator=torch.Generator().manual_seed(0))
    assert out.shape == known.shape and torch.isfinite(out).all()
    assert same["best_val"] is None


def test_soup_refuses_checkpoints_that_are_not_the_same_model(runs, tmp_path):
    with pytest.raises(CheckpointError, match=r"another model .*model\.ff_dim"):
        average_checkpoints([runs["a"], runs["big"]], tmp_path / "x")
    with pytest.raises(CheckpointError, match="scales the residual differently"):
        average_checkpoints([runs["a"], runs["seed"]], tmp_path / "x")
    with pytest.raises(CheckpointError, match="two or more"):
        average_checkpoints([runs["a"]], tmp_path / "x")
    with pytest.raises(CheckpointError, match="one of the checkpoints"):
        average_checkpoints([runs["a"], runs["b"]], runs["b"])
    assert not (tmp_path / "x").exists()  # nothing written
