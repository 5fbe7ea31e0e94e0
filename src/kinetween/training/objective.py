"""The training objective on one batch: ``batch_losses`` draws key frames, canonicalises, noises, denoises and
scores a batch; ``validate`` is its mean over a fixed set of validation batches.
"""

from __future__ import annotations

import numpy as np
import torch

from kinetween.config import Config
from kinetween.data.dataset import draw_batch
from kinetween.data.features import canonicalize_window, features_to_positions
from kinetween.diffusion.conditioning import make_condition, predict_target, target_from_x0, x0_from_target
from kinetween.diffusion.keyframes import EXTRAPOLATING_PATTERNS, draw_keyframe_mask, lafan_masks
from kinetween.training.losses import frame_weights, motion_losses, total_loss

LAFAN_CONTEXT = 10  # past frames of the LaFAN1 set-up


def batch_losses(model, batch, config: Config, dataset, schedule, rng: np.random.Generator,
                 generator: torch.Generator | None = None, residual_scale=None,
                 lafan: bool = False, position_scale: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Draw key frames, canonicalise, noise, denoise and score one batch. Returns the loss terms and 'loss'.

    ``lafan``: the batch is the benchmarked task (``keyframes.lafan_masks``) instead of the mixture's patterns;
    ``position_scale``: ``l_p_scored``'s (J, 3) weights (``position_scale()``; None: that term is 0)."""
    features, yaw, pad_mask = batch.features, batch.yaw, batch.pad_mask
    B, T, F = features.shape
    device = features.device
    mcfg, tcfg = config.model, config.train
    if lafan:
        keyframe_mask, after_target = lafan_masks(batch.lengths.tolist(), LAFAN_CONTEXT, T - LAFAN_CONTEXT - 1, rng)
        pad_mask = pad_mask | after_target.to(device)
        keyframe_mask, extrapolate = keyframe_mask.to(device), torch.zeros(B, device=device)
    else:
        keyframe_mask, patterns = draw_keyframe_mask((~pad_mask).sum(1).tolist(), T, tcfg.keyframe_mixture, rng,
                                                     tcfg.max_keyframes or T // 2, return_patterns=True)
        keyframe_mask = keyframe_mask.to(device)
        extrapolate = torch.tensor([tcfg.extrapolation_weight if p in EXTRAPOLATING_PATTERNS else 0.0
                                    for p in patterns], device=device)
    valid = ~pad_mask
    reference = keyframe_mask.float().argmax(dim=1)  # the first key frame canonicalises the window
    canon = canonicalize_window(features, yaw, reference, dataset.layout)  # (B, T, F) un-normalised
    norm = dataset.normalizer
    x0 = norm.normalize(canon)
    cond = make_condition(mcfg, norm, canon, keyframe_mask, pad_mask, residual_scale)
    target = target_from_x0(cond, x0)
    t = schedule.sample_timesteps(B, generator, device=device)
    noise = torch.randn(target.shape, generator=generator, device=device)
    x_t = schedule.add_noise(target, noise, t)
    x0_pred = x0_from_target(cond, predict_target(model, cond, x_t, t, bf16=tcfg.bf16))
    pred_feats = norm.denormalize(x0_pred)
    unit = dataset.meta.get("unit_to_m", 0.01)
    parents = dataset.skeleton.parents
    pos_pred = features_to_positions(pred_feats, dataset.layout, parents) * unit
    pos_true = features_to_positions(canon, dataset.layout, parents) * unit
    weights = frame_weights(keyframe_mask, valid, tcfg.loss_frames, extrapolate)
    terms = motion_losses(x0_pred, x0, pos_pred, pos_true, pred_feats[..., 3:], canon[..., 3:], keyframe_mask, valid,
                          weights, None if position_scale is None else position_scale.to(device),
                          getattr(batch, "joint_present", None), dataset.layout, parents)
    terms["loss"] = total_loss(terms, tcfg.losses)
    return terms


def _window_of(config: Config, lafan: bool) -> int | None:
    return LAFAN_CONTEXT + config.train.lafan_max_gap + 1 if lafan else None


def _to(batch, device):
    for name in ("features", "yaw", "pad_mask", "lengths", "joint_present"):
        if getattr(batch, name) is not None:
            setattr(batch, name, getattr(batch, name).to(device))
    return batch


@torch.no_grad()
def validate(model, config: Config, dataset, schedule, device, residual_scale=None,
             position_scale: torch.Tensor | None = None) -> dict[str, float]:
    """Mean loss terms on a fixed set of validation batches (same key frames, steps and noise every time)."""
    split = "val" if len(dataset.windows("val")) else "train"
    rng = np.random.default_rng(12345)
    gen = torch.Generator(device=device).manual_seed(12345)
    model.eval()
    sums: dict[str, float] = {}
    n = config.train.eval_batches
    for _ in range(n):
        batch = _to(draw_batch(dataset, split, config.train.batch_size, rng, random_yaw=False), device)
        terms = batch_losses(model, batch, config, dataset, schedule, rng, gen, residual_scale,
                             position_scale=position_scale)
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + v.item() / n
    return sums
