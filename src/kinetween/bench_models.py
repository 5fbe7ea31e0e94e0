"""The model a benchmark times when it is not given one: a preset with random weights (speed does not depend on
the weights). Shared by ``bench`` and ``bench_retarget``."""

from __future__ import annotations

import dataclasses

import torch


def random_model(preset: str, dataset):
    """A KinetweenModel of preset ``preset`` with random weights and ``dataset``'s skeleton and statistics."""
    from kinetween.config import get_preset
    from kinetween.diffusion.schedule import make_schedule
    from kinetween.model.denoiser import Denoiser
    from kinetween.diffusion.conditioning import KinetweenModel

    cfg = get_preset(preset)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, feature_dim=dataset.layout.feature_dim,
                                                             window=dataset.window))
    torch.manual_seed(0)
    den = Denoiser(cfg.model).eval()
    return KinetweenModel(den, make_schedule(cfg.diffusion), cfg, dataset.skeleton, dataset.layout,
                          dataset.normalizer, dataset.fps, dataset.window, {})
