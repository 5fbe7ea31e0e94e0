"""Filling frames from key frames alone, on canonical features (B, T, F): the baselines every method is measured
against, and the starting point the ``residual`` model corrects.

``interpolation``: LERP of the trajectory joint's position, SLERP of every rotation, between the key frames
that surround each frame; before the first and after the last key frame the nearest key pose is held.
``zero_velocity``: every frame after a key frame holds it (before the first, the first is held).
"""

from __future__ import annotations

import torch

from kinetween.data.rotations import quat_slerp, quat_to_rot6d, rot6d_to_quat


def surrounding_keys(keyframe_mask: torch.Tensor):
    """(B, T) bool -> (prev, next) (B, T) long: the key frame at or before / at or after each frame
    (-1 / T where there is none)."""
    B, T = keyframe_mask.shape
    idx = torch.arange(T, device=keyframe_mask.device).expand(B, T)
    prev = torch.where(keyframe_mask, idx, torch.full_like(idx, -1)).cummax(dim=1).values
    nxt = torch.where(keyframe_mask, idx, torch.full_like(idx, T)).flip(1).cummin(dim=1).values.flip(1)
    return prev, nxt


def interpolation(features: torch.Tensor, keyframe_mask: torch.Tensor) -> torch.Tensor:
    """(B, T, F) canonical features, (B, T) key frames -> (B, T, F) interpolated between the key frames."""
    B, T, F = features.shape
    prev, nxt = surrounding_keys(keyframe_mask)
    has_prev, has_next = prev >= 0, nxt < T
    p = torch.where(has_prev, prev, nxt).clamp(0, T - 1)
    n = torch.where(has_next, nxt, prev).clamp(0, T - 1)
    t = torch.arange(T, device=features.device, dtype=features.dtype).expand(B, T)
    span = (n - p).to(features.dtype)
    w = torch.where(span > 0, (t - p.to(features.dtype)) / span.clamp(min=1), torch.zeros_like(t))
    x_p = torch.gather(features, 1, p[..., None].expand(B, T, F))
    x_n = torch.gather(features, 1, n[..., None].expand(B, T, F))
    root = x_p[..., :3] * (1 - w[..., None]) + x_n[..., :3] * w[..., None]
    J = (F - 3) // 6
    q_p = rot6d_to_quat(x_p[..., 3:].reshape(B, T, J, 6))
    q_n = rot6d_to_quat(x_n[..., 3:].reshape(B, T, J, 6))
    q = quat_slerp(q_p, q_n, w[..., None].expand(B, T, J))
    rot = quat_to_rot6d(q).reshape(B, T, J * 6).to(features.dtype)
    out = torch.cat([root, rot], dim=-1)
    # Key frames themselves come back exactly (6D -> quat -> 6D is not bit-exact).
    return torch.where(keyframe_mask[..., None], features, out)


def zero_velocity(features: torch.Tensor, keyframe_mask: torch.Tensor) -> torch.Tensor:
    """(B, T, F): each frame holds the last key pose before it (the first key pose before any)."""
    B, T, F = features.shape
    prev, nxt = surrounding_keys(keyframe_mask)
    src = torch.where(prev >= 0, prev, nxt).clamp(0, T - 1)
    return torch.gather(features, 1, src[..., None].expand(B, T, F))


def key_tangents(features: torch.Tensor, keyframe_mask: torch.Tensor) -> torch.Tensor:
    """(B, T, F), (B, T) -> (B, T, F) per-frame velocity at every key frame (0 elsewhere), from the key frames alone:
    Catmull-Rom's slope between the key frames before and after it ((x_after - x_before) / (after - before), the
    key itself standing in for a missing side; 0 for a lone key).

    The slope across the gap rather than the last context frames' own velocity: carried over a long gap, that
    velocity overshoots (measured on the validation split: L2P 1.24x / 1.68x linear interpolation's at 15 / 30
    frames, against about 1x with these slopes)."""
    B, T, F = features.shape
    km = keyframe_mask
    idx = torch.arange(T, device=features.device).expand(B, T)
    prev, nxt = surrounding_keys(km)  # at or before / after each frame: shifted by one, they exclude the frame
    before = torch.cat([torch.full_like(prev[:, :1], -1), prev[:, :-1]], dim=1)
    after = torch.cat([nxt[:, 1:], torch.full_like(nxt[:, :1], T)], dim=1)
    before = torch.where(before >= 0, before, idx)
    after = torch.where(after < T, after, idx)
    g = lambda i: torch.gather(features, 1, i[..., None].expand(B, T, F))  # noqa: E731
    span = (after - before).to(features.dtype)[..., None]
    m = torch.where(span > 0, (g(after) - g(before)) / span.clamp(min=1), torch.zeros_like(features))
    return m * km[..., None].to(features.dtype)


def hermite_interpolation(features: torch.Tensor, keyframe_mask: torch.Tensor) -> torch.Tensor:
    """(B, T, F) canonical features, (B, T) key frames -> (B, T, F): cubic Hermite curves through the key frames
    with ``key_tangents``, so the velocity is continuous through every key pose (linear interpolation's is not: the
    kink a residual model otherwise has to cancel at each key, the pop). Rotations are Hermite-blended in their 6D
    form and projected back onto rotations; before the first and after the last key frame the nearest key pose is
    held, as ``interpolation`` does."""
    B, T, F = features.shape
    prev, nxt = surrounding_keys(keyframe_mask)
    inside = (prev >= 0) & (nxt < T) & ~keyframe_mask
    m = key_tangents(features, keyframe_mask)
    p, n = prev.clamp(0, T - 1), nxt.clamp(0, T - 1)
    h = (n - p).clamp(min=1).to(features.dtype)
    s = ((torch.arange(T, device=features.device).expand(B, T) - p).to(features.dtype) / h)[..., None]
    g = lambda x, i: torch.gather(x, 1, i[..., None].expand(B, T, F))  # noqa: E731
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    curve = h00 * g(features, p) + h10 * h[..., None] * g(m, p) + h01 * g(features, n) + h11 * h[..., None] * g(m, n)
    J = (F - 3) // 6
    rot = quat_to_rot6d(rot6d_to_quat(curve[..., 3:].reshape(B, T, J, 6))).reshape(B, T, J * 6).to(features.dtype)
    curve = torch.cat([curve[..., :3], rot], dim=-1)
    return torch.where(inside[..., None], curve, interpolation(features, keyframe_mask))
