"""The corruptions the evaluator learns to tell from real motion: interpolation and zero-velocity from random key
frames, smooth time warps, per-frame jitter and temporal smoothing of real windows (``corrupt``), and the classes
its classifier names (``CLASSES``: real, then each corruption)."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F_

from kinetween.data.features import FeatureLayout, reference_frame, to_frame
from kinetween.data.interpolation import interpolation, zero_velocity

CORRUPTIONS = ("interpolation", "zero_velocity", "time_warp", "jitter", "smoothing")
CLASSES = ("real",) + CORRUPTIONS


def _random_keys(n: int, T: int, rng: np.random.Generator) -> np.ndarray:
    """A (T,) key mask within the first ``n`` (real) frames: 2 to 30 random keys, sometimes after 10 context keys."""
    mask = np.zeros(T, dtype=bool)
    k = int(rng.integers(2, max(3, min(31, n))))
    mask[rng.choice(n, size=min(k, n), replace=False)] = True
    if rng.random() < 0.3:
        mask[:min(10, n)] = True
    return mask


def _time_warp(x: torch.Tensor, n: int, rng: np.random.Generator) -> torch.Tensor:
    """(T, F): frames 0..n-1 resampled along a smooth monotone warp, speed between 1 - a and 1 + a."""
    f, a, phi = int(rng.integers(1, 4)), float(rng.uniform(0.3, 0.8)), float(rng.uniform(0, 2 * np.pi))
    u = np.arange(n) / max(n - 1, 1)
    s = np.clip((u + a * (np.sin(2 * np.pi * f * u + phi) - np.sin(phi)) / (2 * np.pi * f)) * (n - 1), 0, n - 1)
    lo = np.floor(s).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    w = torch.as_tensor(s - lo, dtype=x.dtype)[:, None]
    out = x.clone()
    out[:n] = x[lo] * (1 - w) + x[hi] * w
    return out


def _jitter(x: torch.Tensor, n: int, rng: np.random.Generator) -> torch.Tensor:
    """(T, F): i.i.d. per-frame noise on the root position (0.5 to 3 cm) and the 6D rotations."""
    noise = np.zeros(tuple(x.shape))
    noise[:n, :3] = rng.normal(0, rng.uniform(0.5, 3.0), size=(n, 3))
    noise[:n, 3:] = rng.normal(0, rng.uniform(0.01, 0.06), size=(n, x.shape[1] - 3))
    return x + torch.as_tensor(noise, dtype=x.dtype)


def _smooth(x: torch.Tensor, n: int, rng: np.random.Generator) -> torch.Tensor:
    """(T, F): frames 0..n-1 low-passed by a Gaussian of 1.5 to 4 frames (edges replicated)."""
    sigma = float(rng.uniform(1.5, 4.0))
    r = int(math.ceil(3 * sigma))
    k = torch.exp(-0.5 * (torch.arange(-r, r + 1, dtype=x.dtype) / sigma) ** 2)
    k = k / k.sum()
    seg = x[:n].T[:, None]  # (F, 1, n)
    seg = F_.pad(seg, (r, r), mode="replicate")
    out = x.clone()
    out[:n] = F_.conv1d(seg, k[None, None]).squeeze(1).T
    return out


def corrupt(x: torch.Tensor, lengths, kinds, rng: np.random.Generator, layout: FeatureLayout, parents) -> torch.Tensor:
    """(B, T, F) canonical features of real windows (``lengths`` real frames each), ``kinds`` (B,) indices into
    CORRUPTIONS -> (B, T, F) corrupted windows, re-canonicalised at frame 0 (as ``evaluate`` embeds generations)."""
    out = x.clone()
    T = x.shape[1]
    lengths, kinds = np.asarray(lengths).tolist(), np.asarray(kinds).tolist()
    for name, fn in (("interpolation", interpolation), ("zero_velocity", zero_velocity)):
        rows = [i for i, k in enumerate(kinds) if CORRUPTIONS[k] == name]
        if rows:
            mask = torch.from_numpy(np.stack([_random_keys(lengths[i], T, rng) for i in rows]))
            out[rows] = fn(x[rows], mask)
    for i, (n, kind) in enumerate(zip(lengths, kinds)):
        name = CORRUPTIONS[kind]
        if name == "time_warp":
            out[i] = _time_warp(x[i], n, rng)
        elif name == "jitter":
            out[i] = _jitter(x[i], n, rng)
        elif name == "smoothing":
            out[i] = _smooth(x[i], n, rng)
    return to_frame(out.double(), reference_frame(out, layout, parents, 0)).to(x.dtype)
