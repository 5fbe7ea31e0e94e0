"""The evaluator's network and its input: ``motion_input`` turns canonical features into what motion looks like (pose
relative to the ground point, velocities, ground path, real-frame flag), ``MotionEvaluatorNet`` embeds it (a
1D-convolutional encoder) and trains through a decoder and a real-or-corrupted classifier; ``EvaluatorConfig`` sizes
it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn

from kinetween.data.features import FeatureLayout, features_to_positions
from kinetween.errors import ConfigError
from kinetween.evaluation.evaluator_corruptions import CLASSES


@dataclass(frozen=True)
class EvaluatorConfig:
    feature_dim: int
    window: int
    num_joints: int  # joints in the input: the trajectory joint's subtree
    fps: float
    channels: int = 96  # conv width; the whole model stays near 2 MB
    latent_channels: int = 32
    embed_dim: int = 256  # the paper's (and Guo et al.'s) embedding size
    kernel: int = 3
    num_classes: int = len(CLASSES)

    @property
    def input_dim(self) -> int:  # pose + velocity + ground position + real-frame flag
        return 6 * self.num_joints + 3

    @property
    def padded_window(self) -> int:
        return int(math.ceil(self.window / 4) * 4)  # two stride-2 stages


def _edge_pad(x: torch.Tensor, pad_mask: torch.Tensor | None) -> torch.Tensor:
    """(B, T, ...) -> padded frames repeat the last real frame."""
    if pad_mask is None or not pad_mask.any():
        return x
    B, T = x.shape[:2]
    last = (~pad_mask).long().cumsum(1).argmax(1)  # (B,) index of the last real frame
    idx = torch.minimum(torch.arange(T, device=x.device)[None, :], last[:, None])
    return x[torch.arange(B)[:, None], idx]


def motion_input(features: torch.Tensor, layout: FeatureLayout, parents, fps: float,
                 pad_mask: torch.Tensor | None = None) -> torch.Tensor:
    """(B, T, F) un-normalised canonical features -> (B, T, 6 J + 3) un-normalised network input: root-relative
    joint positions (cm), joint velocities (cm/s), the trajectory joint's ground (x, z), 1 on real frames."""
    p = _edge_pad(features_to_positions(features.float(), layout, parents), pad_mask)  # (B, T, J, 3)
    B, T = p.shape[:2]
    ground = p[:, :, :1] * p.new_tensor([1.0, 0.0, 1.0])
    pose = p - ground
    vel = torch.diff(p, dim=1) * fps
    vel = torch.cat([vel[:, :1], vel], dim=1)  # frame 0 takes frame 1's velocity
    valid = torch.ones(B, T, 1, dtype=p.dtype) if pad_mask is None else (~pad_mask).to(p.dtype)[..., None]
    return torch.cat([pose.flatten(2), vel.flatten(2), p[:, :, 0, [0, 2]], valid], dim=-1).float()


class MotionEvaluatorNet(nn.Module):
    """x (B, T, C) un-normalised input (``motion_input``) -> embedding (B, E); decode (B, E) -> (B, T, C - 1)
    normalised input; classify (B, E) -> (B, K) logits over CLASSES."""

    def __init__(self, cfg: EvaluatorConfig):
        super().__init__()
        self.cfg = cfg
        C_in, C, L, k = cfg.input_dim, cfg.channels, cfg.latent_channels, cfg.kernel
        self.steps = cfg.padded_window // 4
        act, groups = nn.GELU(), 8
        self.register_buffer("input_mean", torch.zeros(C_in - 1))
        self.register_buffer("input_std", torch.ones(C_in - 1))
        self.encoder = nn.Sequential(
            nn.Conv1d(C_in, C, k, padding=k // 2), nn.GroupNorm(groups, C), act,
            nn.Conv1d(C, C, k, padding=k // 2), nn.GroupNorm(groups, C), act,
            nn.Conv1d(C, C, 4, stride=2, padding=1), nn.GroupNorm(groups, C), act,
            nn.Conv1d(C, L, 4, stride=2, padding=1), act)
        self.to_embedding = nn.Linear(L * self.steps, cfg.embed_dim)
        self.classifier = nn.Linear(cfg.embed_dim, cfg.num_classes)
        self.from_embedding = nn.Linear(cfg.embed_dim, L * self.steps)
        self.decoder = nn.Sequential(
            act, nn.ConvTranspose1d(L, C, 4, stride=2, padding=1), nn.GroupNorm(groups, C), act,
            nn.ConvTranspose1d(C, C, 4, stride=2, padding=1), nn.GroupNorm(groups, C), act,
            nn.Conv1d(C, C_in - 1, k, padding=k // 2))

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, C) input -> (B, T, C): normalised, zero on padded frames, the real-frame flag kept."""
        valid = x[..., -1:]
        return torch.cat([(x[..., :-1] - self.input_mean) / self.input_std * valid, valid], dim=-1)

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        B, T, C = x.shape
        if T != self.cfg.window or C != self.cfg.input_dim:
            raise ConfigError(f"evaluator: expects windows of {self.cfg.window} frames x {self.cfg.input_dim} "
                              f"input channels, got {T} x {C}")
        h = self.normalize(x)
        extra = self.cfg.padded_window - T
        if extra:
            h = torch.cat([h, torch.zeros(B, extra, C, dtype=h.dtype)], dim=1)
        return self.to_embedding(self.encoder(h.transpose(1, 2)).flatten(1))

    def decode(self, embedding: torch.Tensor) -> torch.Tensor:
        h = self.from_embedding(embedding).reshape(len(embedding), self.cfg.latent_channels, self.steps)
        return self.decoder(h).transpose(1, 2)[:, :self.cfg.window]

    def forward(self, x):
        e = self.embed(x)
        return e, self.decode(e), self.classifier(e)
