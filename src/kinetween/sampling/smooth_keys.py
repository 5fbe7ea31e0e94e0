"""Smooth through the key poses: the sampler's last step takes the kink out of the motion at each key.

The model meets every key pose exactly (the key envelope), and between keys its motion is smoother than real
motion (the second difference of joint positions 0.75x real's, validation split, 10 random keys), but it bends
sharply *at* the keys: 1.22x real's there, the "pop" an animator sees as a hitch on every key
(``runs``-only diagnosis recorded in docs/sampling.md). ``smooth_through_keys`` adds to the generated frames (never the key frames,
padding or constrained dims) the smallest smooth correction d that makes each key's acceleration the mean of
its neighbours':

    min  sum_t |d_t|^2  +  STIFFNESS * sum_t |D2 d|_t^2  +  STRENGTH * sum_keys |D2 x_k - (D2 x_(k-1) + D2 x_(k+1)) / 2|^2

(x = generated + d, D2 the second difference along time). It is one banded symmetric system per window (the
unknowns: the free frames; bandwidth 4), the same for every feature dim (root position and 6D rotations alike),
so it is a linear filter in time and does not depend on units; dims fixed at different frames (partial keys, a
path) are solved in groups. Chosen on the validation split (docs/sampling.md "Smooth keys").
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.linalg import solveh_banded

# Chosen on validation by the score (mean L2P ratio; docs/sampling.md "Smooth keys"): 1 / 1 scored 0.3834 against
# 0.3864 off, 3 / 3 0.3836, 10 / 10 0.3860, 100 / 10 0.3980 (a smoother key than real motion's, L2P +7% at 5 frames).
STRENGTH = 1.0  # weight of a key's kink against the correction's size
STIFFNESS = 1.0  # weight of the correction's own second difference: it spreads over the key's neighbours
_BANDS = 4  # a key's stencil spans frames k-2 .. k+2


def _second_difference(T: int) -> np.ndarray:
    """(T - 2, T): row i is the second difference centred on frame i + 1."""
    D2 = np.zeros((T - 2, T))
    i = np.arange(T - 2)
    D2[i, i], D2[i, i + 1], D2[i, i + 2] = 1.0, -2.0, 1.0
    return D2


def _key_rows(keys: np.ndarray, pad: np.ndarray, D2: np.ndarray) -> np.ndarray:
    """(K, T): for each key frame with a generated neighbour, its acceleration minus its neighbours' mean (the
    plain acceleration where the window's edge leaves no neighbour's); frames of padding never enter a row."""
    T = len(keys)
    rows = []
    for k in np.flatnonzero(keys):
        if not 1 <= k <= T - 2 or (keys[k - 1] and keys[k + 1]):
            continue
        if 2 <= k <= T - 3 and not pad[k - 2:k + 3].any():
            rows.append(D2[k - 1] - 0.5 * (D2[k - 2] + D2[k]))
        elif not pad[k - 1:k + 2].any():
            rows.append(D2[k - 1])
    return np.array(rows).reshape(-1, T)


def _smooth_row(x: np.ndarray, keys: np.ndarray, pad: np.ndarray, fixed: np.ndarray | None, strength: float,
                stiffness: float) -> np.ndarray:
    """One window: x (T, F) float64, keys / pad (T,) bool, fixed (T, F) bool or None -> the correction (T, F)."""
    T, F = x.shape
    d = np.zeros_like(x)
    if T < 3:
        return d
    D2 = _second_difference(T)
    P = _key_rows(keys, pad, D2)
    if len(P) == 0:
        return d
    smooth = D2[~(pad[:-2] | pad[1:-1] | pad[2:])]  # the correction's smoothness, inside the motion
    A = stiffness * smooth.T @ smooth + strength * P.T @ P
    rhs = -strength * P.T @ (P @ x)
    held = keys | pad
    patterns = {(): np.arange(F)} if fixed is None else {}
    if fixed is not None:
        for f in range(F):
            patterns.setdefault(tuple(np.flatnonzero(fixed[:, f] & ~held)), []).append(f)
    for extra, cols in patterns.items():
        cols = np.asarray(cols)
        free = ~held
        free[list(extra)] = False
        idx = np.flatnonzero(free)
        if len(idx) == 0:
            continue
        Af = A[np.ix_(idx, idx)] + np.eye(len(idx))
        ab = np.zeros((_BANDS + 1, len(idx)))
        for k in range(_BANDS + 1):
            ab[_BANDS - k, k:] = np.diagonal(Af, k)
        d[np.ix_(idx, cols)] = solveh_banded(ab, rhs[np.ix_(idx, cols)], check_finite=False)
    return d


def smooth_through_keys(features: torch.Tensor, keyframe_mask: torch.Tensor, pad_mask: torch.Tensor | None = None,
                        fixed_dims: torch.Tensor | None = None, strength: float = STRENGTH,
                        stiffness: float = STIFFNESS) -> torch.Tensor:
    """features (N, T, F) generated windows (canonical features), keyframe_mask (N, T) bool, pad_mask (N, T) or
    None, fixed_dims (N, T, F) bool or None (dims a constraint fixes) -> (N, T, F), the same dtype and device:
    key frames, padding and fixed dims unchanged."""
    x = features.detach().double().cpu().numpy()
    keys = keyframe_mask.bool().cpu().numpy()
    pad = np.zeros_like(keys) if pad_mask is None else pad_mask.bool().cpu().numpy()
    fixed = None if fixed_dims is None else fixed_dims.bool().cpu().numpy()
    d = np.stack([_smooth_row(x[i], keys[i], pad[i], None if fixed is None else fixed[i], strength, stiffness)
                  for i in range(len(x))])
    return features + torch.from_numpy(d).to(features.dtype).to(features.device)
