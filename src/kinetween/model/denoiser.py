"""The paper's transformer denoiser (Adewole et al. 2024, section 3), nanoGPT-style: one file, dependency order.

Two stacks of transformer encoders:
  1. the context encoder reads the masked key poses (features at key frames, zeros elsewhere), the key-frame mask
     as one extra channel, the frame position and (as in the paper) the diffusion step;
  2. the denoiser encoder reads the noisy sample x_t plus the context encoder's output (added frame by frame, so
     the width stays d_model and no projection is needed), the frame position and the diffusion step, and predicts
     the clean sample x0_pred (x0-prediction, not noise).

Parameterisations (``ModelConfig.parameterization``); the network itself is agnostic to which one is used:
  - "direct" (the paper): the diffused quantity is the normalised motion features, so x0_pred is the motion.
  - "residual": the diffused quantity is motion minus an interpolation baseline. The model then also receives the
    baseline (projected and added to the context) and its output layer starts at zero, so an untrained model
    predicts "no correction", i.e. exactly the baseline. Key frames are passed as given by the caller (absolute
    features are the useful choice: the residual is zero at every key frame by construction).

Shapes: B batch, T frames, D features, d = d_model.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn

from kinetween.config import (BASELINE_CURVES, ENVELOPE_SHAPES, MODEL_PRESETS, PARAMETERIZATIONS,  # noqa: F401
                              ModelConfig)
from kinetween.errors import ConfigError

def sinusoidal_embedding(positions: torch.Tensor, dim: int) -> torch.Tensor:
    """(N,) -> (N, dim) fixed sin/cos features (Vaswani et al. 2017), computed in float32."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=positions.device, dtype=torch.float32) / half)
    args = positions.to(torch.float32)[:, None] * freqs[None, :]  # (N, half)
    return torch.cat([torch.sin(args), torch.cos(args)], dim=-1)  # (N, dim)


class StepEmbedding(nn.Module):
    """Diffusion step t (B,) long -> (B, d): sinusoid then a two-layer MLP (as in DDPM / MDM)."""

    def __init__(self, d_model: int):
        super().__init__()
        self.d_model = d_model
        self.mlp = nn.Sequential(nn.Linear(d_model, d_model), nn.SiLU(), nn.Linear(d_model, d_model))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.mlp(sinusoidal_embedding(t, self.d_model))  # (B, d)


def _encoder(cfg: ModelConfig, num_layers: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(cfg.d_model, cfg.num_heads, cfg.ff_dim, cfg.dropout, activation="gelu",
                                       batch_first=True, norm_first=cfg.norm_first)
    # nested tensors would drop padded frames in eval mode only; keep train and eval numerics identical
    return nn.TransformerEncoder(layer, num_layers, enable_nested_tensor=False)


class Denoiser(nn.Module):
    """x_t (B,T,D), t (B,), key frames -> x0_pred (B,T,D): the paper's two-stack transformer denoiser."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        if cfg.feature_dim < 1:
            raise ConfigError("model.feature_dim: must be set from the dataset (got 0) before building a Denoiser")
        self.cfg = cfg
        D, d = cfg.feature_dim, cfg.d_model
        self.residual = cfg.parameterization == "residual"
        self.needs_baseline = self.residual or cfg.context_baseline
        # ---- shared: one step-embedding MLP serves both stacks
        self.step_embed = StepEmbedding(d)
        # ---- stack 1: context encoder
        context_in_dim = D + 1 + (D if cfg.context_baseline else 0)  # key poses, mask channel, [baseline]
        self.context_in = nn.Linear(context_in_dim, d)
        self.context_drop = nn.Dropout(cfg.dropout)
        self.context_encoder = _encoder(cfg, cfg.context_layers)
        self.context_norm = nn.LayerNorm(d)  # pre-LN stacks leave their output un-normalised
        # residual mode: the baseline's projection joins the context (it is step- and x_t-independent)
        self.baseline_in = nn.Linear(D, d, bias=False) if self.residual else None
        # ---- stack 2: denoiser encoder
        self.denoiser_in = nn.Linear(D, d)
        self.denoiser_drop = nn.Dropout(cfg.dropout)
        self.denoiser_encoder = _encoder(cfg, cfg.denoiser_layers)
        self.final_norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, D)
        if self.residual:
            # an untrained model predicts a zero correction, i.e. exactly the interpolation baseline
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)

    def _positions(self, T: int, device) -> torch.Tensor:
        return sinusoidal_embedding(torch.arange(T, device=device), self.cfg.d_model)  # (T, d)

    def encode_context(self, t: torch.Tensor | None, keyframes: torch.Tensor, keyframe_mask: torch.Tensor,
                       baseline: torch.Tensor | None = None, pad_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Stack 1: -> context (B, T, d), everything `denoise` needs besides x_t and t.

        t (B,) long (may be None when cfg.step_in_context is False: the context is then step-independent and a
        sampler can compute it once per request); keyframes (B, T, D); keyframe_mask (B, T) bool;
        baseline (B, T, D) when residual or context_baseline; pad_mask (B, T) bool, True = padded frame.
        """
        B, T, D = keyframes.shape
        if self.needs_baseline and baseline is None:
            raise ValueError(f"this model ({self.cfg.parameterization}, context_baseline="
                             f"{self.cfg.context_baseline}) needs a baseline (B, T, D)")
        if self.cfg.step_in_context and t is None:
            raise ValueError("step_in_context=True: encode_context needs the diffusion step t (B,)")
        mask = keyframe_mask.to(keyframes.dtype).unsqueeze(-1)  # (B, T, 1)
        parts = [keyframes * mask, mask]  # multiply: nothing leaks in from non-key frames
        if self.cfg.context_baseline:
            parts.append(baseline)
        h = self.context_in(torch.cat(parts, dim=-1))  # (B, T, d)
        h = h + self._positions(T, h.device)
        if self.cfg.step_in_context:
            h = h + self.step_embed(t)[:, None, :]  # (B, 1, d) broadcast over frames
        h = self.context_drop(h)
        h = self.context_encoder(h, src_key_padding_mask=pad_mask)  # (B, T, d)
        h = self.context_norm(h)
        if self.residual:
            h = h + self.baseline_in(baseline)
        return h

    def denoise(self, x_t: torch.Tensor, t: torch.Tensor, context: torch.Tensor,
                pad_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Stack 2: x_t (B, T, D), t (B,), context (B, T, d) -> x0_pred (B, T, D)."""
        B, T, D = x_t.shape
        h = self.denoiser_in(x_t) + context  # (B, T, d): context joins by addition (keeps width d)
        h = h + self._positions(T, h.device)
        h = h + self.step_embed(t)[:, None, :]
        h = self.denoiser_drop(h)
        h = self.denoiser_encoder(h, src_key_padding_mask=pad_mask)  # (B, T, d)
        return self.out(self.final_norm(h))  # (B, T, D)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, keyframes: torch.Tensor, keyframe_mask: torch.Tensor,
                baseline: torch.Tensor | None = None, pad_mask: torch.Tensor | None = None) -> torch.Tensor:
        """(B, T, D) x_t, (B,) t, (B, T, D) keyframes, (B, T) keyframe_mask -> (B, T, D) x0_pred."""
        context = self.encode_context(t, keyframes, keyframe_mask, baseline, pad_mask)
        return self.denoise(x_t, t, context, pad_mask)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def flops_per_forward(self, batch: int, T: int) -> int:
        """Approximate FLOPs (2 x multiply-adds) of one forward: linear layers and attention; norms etc. ignored.

        A training step (forward + backward) costs about 3x this.
        """
        c = self.cfg
        D, d, ff = c.feature_dim, c.d_model, c.ff_dim
        layers = c.context_layers + c.denoiser_layers
        io = (D + 1 + (D if c.context_baseline else 0)) * d + D * d + (D * d if self.residual else 0) + d * D
        per_token = io + layers * (4 * d * d + 2 * d * ff)  # input/output projections; QKV + out proj + FF
        attention = layers * 2 * T * T * d  # scores Q.K^T and weights.V, per sequence
        step_mlp = (2 if c.step_in_context else 1) * 2 * d * d  # once per sample per stack that uses it
        return 2 * batch * (T * per_token + attention + step_mlp)
