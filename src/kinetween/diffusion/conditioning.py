"""One conditioning path: what the denoiser is given, what it diffuses and what its output means.

Training (``training/objective.py``) and sampling (``sampling/inbetween.py``) both go through these functions, so the
two cannot disagree about x̂0. All features here are canonical; ``known`` is un-normalised, everything else
is in normalised feature units.

Parameterisations (``ModelConfig.parameterization``):
- ``direct`` (the paper): the diffused quantity is the normalised motion, z = x0.
- ``residual``: z = (x0 - b) / s, where b is the interpolation of the key poses (``data/interpolation.py``) and s a
  per-dimension scale that gives the residual unit std on the frames the loss scores (``residual_scale``, stored
  in the checkpoint; ones for checkpoints that predate it). Without s the root's ground-plane residual has std
  0.02-0.1 and noise swamps it at almost every diffusion step.
- ``model.key_envelope`` = tau > 0 (residual only): the network's prediction is multiplied by
  e(d) = 1 - exp(-d / tau), d = frames to the nearest key frame. So ẑ0 = 0 on key frames (key poses are met
  exactly, with no final overwrite needed) and the correction grows smoothly away from them: no pop.
  ``model.key_envelope_shape="gauss"``: e(d) = 1 - exp(-(d / tau)²), flat at the key (no first-order velocity
  jump from the correction).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from kinetween.data.features import FeatureLayout, Normalizer
from kinetween.data.interpolation import hermite_interpolation, interpolation, surrounding_keys
from kinetween.diffusion.schedule import NoiseSchedule


@dataclass
class KinetweenModel:
    """Everything sampling needs: the denoiser (EMA weights), its schedule, and the data conventions."""

    denoiser: torch.nn.Module
    schedule: NoiseSchedule
    config: object  # kinetween.config.Config
    skeleton: object
    layout: FeatureLayout
    normalizer: Normalizer
    fps: float
    window: int
    info: dict  # training summary (steps, time, data hash, ...)
    residual_scale: np.ndarray | None = None  # (F,) see the module docstring; None = ones

    @property
    def max_keyframes(self) -> int:
        return self.config.train.max_keyframes or self.window // 2

    def to(self, device):
        self.denoiser.to(device)
        self.schedule = self.schedule.to(device)
        return self


@dataclass
class Condition:
    """One batch's conditioning. keyframes (B, T, F) normalised key poses (zero elsewhere); keyframe_mask (B, T);
    baseline (B, T, F) normalised interpolation or None; envelope (B, T, 1) or None; scale (F,) or None;
    pad_mask (B, T) True on padding, or None."""

    keyframes: torch.Tensor
    keyframe_mask: torch.Tensor
    baseline: torch.Tensor | None
    envelope: torch.Tensor | None
    scale: torch.Tensor | None
    pad_mask: torch.Tensor | None
    residual: bool


def envelope_of_distance(keyframe_mask: torch.Tensor, tau: float, shape: str = "exp") -> torch.Tensor:
    """(N, T) bool -> (N, T): the key envelope at d = frames to the nearest True frame (0 there):
    1 - exp(-d / tau) ("exp") or 1 - exp(-(d / tau)²) ("gauss")."""
    N, T = keyframe_mask.shape
    prev, nxt = surrounding_keys(keyframe_mask)
    t = torch.arange(T, device=keyframe_mask.device).expand(N, T)
    far = torch.full_like(t, 10 * T)
    d = torch.minimum(torch.where(prev >= 0, t - prev, far), torch.where(nxt < T, nxt - t, far)).float() / tau
    return 1.0 - torch.exp(-(d * d if shape == "gauss" else d))


def key_envelope(keyframe_mask: torch.Tensor, tau: float, shape: str = "exp") -> torch.Tensor:
    """(B, T) bool -> (B, T, 1): ``envelope_of_distance`` to the nearest key frame (0 on key frames)."""
    return envelope_of_distance(keyframe_mask, tau, shape)[..., None]


def make_condition(model_cfg, normalizer: Normalizer, known: torch.Tensor, keyframe_mask: torch.Tensor,
                   pad_mask: torch.Tensor | None = None, residual_scale=None) -> Condition:
    """known (B, T, F) un-normalised canonical features (only key frames are read), keyframe_mask (B, T)."""
    residual = model_cfg.parameterization == "residual"
    x_known = normalizer.normalize(known)
    baseline = None
    if residual or model_cfg.context_baseline:
        curve = hermite_interpolation if model_cfg.baseline == "hermite" else interpolation
        baseline = normalizer.normalize(curve(known, keyframe_mask))
    envelope = None
    if residual and model_cfg.key_envelope > 0:
        envelope = key_envelope(keyframe_mask, model_cfg.key_envelope, model_cfg.key_envelope_shape)
    scale = None
    if residual and residual_scale is not None:
        scale = torch.as_tensor(residual_scale, dtype=known.dtype, device=known.device)
    keyframes = x_known * keyframe_mask[..., None].to(x_known.dtype)
    return Condition(keyframes, keyframe_mask, baseline, envelope, scale, pad_mask, residual)


def target_from_x0(cond: Condition, x0: torch.Tensor) -> torch.Tensor:
    """Normalised motion x0 (B, T, F) -> the diffused quantity z."""
    if not cond.residual:
        return x0
    z = x0 - cond.baseline
    return z / cond.scale if cond.scale is not None else z


def x0_from_target(cond: Condition, z: torch.Tensor) -> torch.Tensor:
    """The diffused quantity z (B, T, F) -> normalised motion x0."""
    if not cond.residual:
        return z
    return (z * cond.scale if cond.scale is not None else z) + cond.baseline


def known_target(cond: Condition) -> torch.Tensor:
    """z at the key frames (for imputation): zero for the residual, the key poses themselves otherwise."""
    return torch.zeros_like(cond.keyframes) if cond.residual else cond.keyframes


def encode_context(denoiser, cond: Condition, t: torch.Tensor | None = None) -> torch.Tensor:
    """Stack 1 for this condition (pass t when the model puts the step into the context)."""
    return denoiser.encode_context(t, cond.keyframes, cond.keyframe_mask, cond.baseline, cond.pad_mask)


def predict_target(denoiser, cond: Condition, x_t: torch.Tensor, t: torch.Tensor, *, bf16: bool = False,
                   context: torch.Tensor | None = None) -> torch.Tensor:
    """ẑ0 for x_t (B, T, F) at steps t (B,): the network's output times the key envelope, in float32.

    ``context``: stack 1's output when it is step-independent and already computed (``encode_context``)."""
    with torch.autocast(x_t.device.type, dtype=torch.bfloat16, enabled=bf16):
        if context is None:  # through forward(), so that a DDP-wrapped denoiser synchronises its gradients
            out = denoiser(x_t, t, cond.keyframes, cond.keyframe_mask, baseline=cond.baseline, pad_mask=cond.pad_mask)
        else:
            out = denoiser.denoise(x_t, t, context, cond.pad_mask)
    out = out.float()
    return out * cond.envelope if cond.envelope is not None else out


def fit_residual_scale(residuals: torch.Tensor, weights: torch.Tensor, floor: float = 0.05) -> np.ndarray:
    """(N, T, F) residuals (x0 - b, normalised) and (N, T) frame weights (or (N, T, F), one per number: a joint a
    window lacks weighs 0 in its columns) -> (F,) weighted std, floored (a near-constant dimension would otherwise be
    blown up into noise)."""
    r = residuals.double()
    if weights.dim() == residuals.dim():
        w = weights.double()
        var = (w * r * r).sum((0, 1)) / w.sum((0, 1)).clamp(min=1.0)
        return np.maximum(var.sqrt().numpy(), floor).astype(np.float32)
    w = weights.double()[..., None]
    var = (w * r * r).sum((0, 1)) / w.sum().clamp(min=1.0)
    return np.maximum(var.sqrt().numpy(), floor).astype(np.float32)
