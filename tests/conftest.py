"""Shared fixtures: the real sample clips, a dataset prepared from them, and a tiny model trained in the run."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

FIXTURES = Path(__file__).parent / "fixtures"
REAL = FIXTURES / "real"


@pytest.fixture(scope="session")
def real_clips() -> list[Path]:
    return sorted(REAL.glob("*.bvh"))


@pytest.fixture(scope="session")
def sample_dataset(tmp_path_factory, real_clips) -> Path:
    from kinetween.data.prepare import prepare

    out = tmp_path_factory.mktemp("dataset") / "samples15"
    prepare([REAL], out, workers=1, progress=False)
    return out


def tiny_config(steps: int = 150, **train):
    from kinetween.config import get_preset

    cfg = get_preset("tiny")
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=steps, **train))


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory, sample_dataset) -> Path:
    """A tiny model trained for a few seconds on the sample clips (its best/ checkpoint)."""
    from kinetween.training.loop import train

    out = tmp_path_factory.mktemp("run") / "tiny"
    train(tiny_config(150), sample_dataset, out, progress=False)
    return out / "best"


@pytest.fixture(scope="session")
def tiny_model(tiny_checkpoint):
    from kinetween.api import load_model

    return load_model(tiny_checkpoint)
