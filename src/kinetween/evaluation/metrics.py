"""In-betweening metrics on numpy arrays (float64): LaFAN1 L2Q/L2P/NPSS, keyframe error and pop, foot skating,
seam jerk, and the distribution metrics FID / Diversity / Multimodality of Guo et al. 2020.

Positions are in the data's units (the shared data: centimetres, Y up); ``unit_to_m`` converts them to metres
for the metrics reported in SI units. Quaternions are XYZW. See docs/reference.md section 3.
"""

from __future__ import annotations

import re
import warnings
from typing import Sequence

import numpy as np
import scipy.linalg
import scipy.stats

from kinetween.data.rotations import quat_fix_sign_flips
from kinetween.errors import KinetweenError

__all__ = [
    "MetricError", "l2q", "l2p", "npss", "keyframe_error", "velocity_pop", "foot_skating_ratio", "foot_joints",
    "seam_jerk", "fid", "diversity", "multimodality", "mean_and_ci95", "mean_position_error",
]


class MetricError(KinetweenError, ValueError):
    """Bad input to a metric (shape, range, empty set). Also a ValueError so plain callers can catch it."""


def _as_batched(x, ndim: int, name: str) -> np.ndarray:
    """Return ``x`` as float64 with a leading batch axis, accepting arrays with ``ndim`` or ``ndim - 1`` axes."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == ndim - 1:
        x = x[None]
    if x.ndim != ndim:
        raise MetricError(f"{name}: expected {ndim} (or {ndim - 1}) axes, got shape {x.shape}")
    return x


def _same_shape(a: np.ndarray, b: np.ndarray, na: str, nb: str) -> None:
    if a.shape != b.shape:
        raise MetricError(f"{na} has shape {a.shape} but {nb} has shape {b.shape}")


def _batched_mask(mask, shape: tuple[int, int]) -> np.ndarray:
    """(T,) or (B,T) key-frame mask -> (B,T) bool, checked against the positions' (B,T)."""
    m = np.asarray(mask, dtype=bool)
    if m.ndim == 1:
        m = m[None]
    if m.shape != shape:
        raise MetricError(f"keyframe_mask: expected shape {shape}, got {np.shape(mask)}")
    return m


def l2q(pred_global_quats, true_global_quats) -> float:
    """(B,T,J,4), (B,T,J,4) XYZW -> float. LaFAN1 L2Q on global quaternions (also accepts (T,J,4)).

    Sign flips along time are removed in both sequences; then pred's sign is aligned to truth's per frame and
    joint, so q and -q score 0. Per frame: L2 norm over all J*4 values of the difference; mean over frames and
    sequences. Pass only the frames to be scored (the transition).
    """
    p = _as_batched(pred_global_quats, 4, "pred_global_quats")
    t = _as_batched(true_global_quats, 4, "true_global_quats")
    _same_shape(p, t, "pred_global_quats", "true_global_quats")
    p, t = quat_fix_sign_flips(p, dim=1), quat_fix_sign_flips(t, dim=1)  # as LaFAN1's utils do
    p = np.where(np.sum(p * t, axis=-1, keepdims=True) < 0.0, -p, p)
    return float(np.mean(np.sqrt(np.sum((p - t) ** 2, axis=(2, 3)))))


def l2p(pred_global_positions, true_global_positions, mean, std) -> float:
    """(B,T,J,3), (B,T,J,3), mean/std broadcastable to (J,3) (e.g. (J,3) or (3,)) -> float. LaFAN1 L2P.

    Both are z-scored with the training windows' mean/std of global positions (same units as the positions);
    per frame the L2 norm over J*3 values of the difference; mean over frames and sequences. Unitless.
    """
    p = _as_batched(pred_global_positions, 4, "pred_global_positions")
    t = _as_batched(true_global_positions, 4, "true_global_positions")
    _same_shape(p, t, "pred_global_positions", "true_global_positions")
    mean, std = np.asarray(mean, dtype=np.float64), np.asarray(std, dtype=np.float64)
    if np.any(std <= 0):
        raise MetricError("l2p: std must be positive everywhere")
    d = (p - mean) / std - (t - mean) / std
    return float(np.mean(np.sqrt(np.sum(d ** 2, axis=(2, 3)))))


def npss(pred, true, spectrum: str = "lafan1", mask=None) -> float:
    """(B,T,C), (B,T,C) -> float. NPSS (Gopalakrishnan et al. 2019) as in LaFAN1's ``benchmarks.fast_npss``.

    Per sequence and channel: power spectrum along time, normalised to sum 1, cumulated over frequency; EMD = L1
    distance of pred's and true's cumulative spectra; average over all (sequence, channel) pairs weighted by the
    true total power. ``spectrum="lafan1"`` (default) reproduces the benchmark exactly: power = (Re FFT)^2 over all T
    bins. ``spectrum="rfft"`` uses |rfft|^2 (the textbook power spectrum; numbers differ from published ones).
    Channels with zero power get an all-zero normalised spectrum (the benchmark would divide by zero); if the
    truth has zero power everywhere the average is unweighted. For LaFAN1 pass global quats as (B,T,J*4).
    ``mask`` (B, C) bool: only those (sequence, channel) pairs count (a joint a sequence lacks is left out).
    """
    p = _as_batched(pred, 3, "pred")
    t = _as_batched(true, 3, "true")
    _same_shape(p, t, "pred", "true")
    if spectrum == "lafan1":
        pp, tp = np.real(np.fft.fft(p, axis=1)) ** 2, np.real(np.fft.fft(t, axis=1)) ** 2
    elif spectrum == "rfft":
        pp, tp = np.abs(np.fft.rfft(p, axis=1)) ** 2, np.abs(np.fft.rfft(t, axis=1)) ** 2
    else:
        raise MetricError(f"npss: spectrum must be 'lafan1' or 'rfft', got {spectrum!r}")
    p_tot, t_tot = pp.sum(axis=1), tp.sum(axis=1)                        # (B,C)

    def cdf(power, total):
        safe = np.where(total > 0, total, 1.0)[:, None, :]
        return np.cumsum(np.where(total[:, None, :] > 0, power / safe, 0.0), axis=1)

    emd = np.sum(np.abs(cdf(pp, p_tot) - cdf(tp, t_tot)), axis=1)     # (B,C)
    if mask is not None:
        mask = np.broadcast_to(np.asarray(mask, dtype=bool), emd.shape)
        if not mask.any():
            raise MetricError("npss: the mask leaves no channel to score")
        t_tot, emd = t_tot * mask, np.where(mask, emd, 0.0)
        if not np.any(t_tot > 0):
            return float(emd.sum() / mask.sum())
    if not np.any(t_tot > 0):
        return float(np.mean(emd))
    return float(np.average(emd, weights=t_tot))


def mean_position_error(pred_positions, true_positions, mask=None) -> float:
    """(B,T,J,3) or (T,J,3), same shape -> float in the positions' units. Mean Euclidean distance between pred
    and true joint positions over every joint of every frame given (pass only the frames to be scored);
    ``mask`` (B, J) bool: only those joints of each sequence count (a joint a sequence lacks is left out)."""
    p = _as_batched(pred_positions, 4, "pred_positions")
    t = _as_batched(true_positions, 4, "true_positions")
    _same_shape(p, t, "pred_positions", "true_positions")
    if p.size == 0:
        raise MetricError("mean_position_error: no positions")
    if mask is None:
        return float(np.mean(np.linalg.norm(p - t, axis=-1)))
    m = np.broadcast_to(np.asarray(mask, dtype=bool)[:, None, :], p.shape[:3])
    if not m.any():
        raise MetricError("mean_position_error: the mask leaves no joint to score")
    return float(np.linalg.norm(p - t, axis=-1)[m].mean())


def keyframe_error(pred_positions, true_positions, keyframe_mask, unit_to_m: float = 0.01) -> float:
    """(B,T,J,3), (B,T,J,3), mask (B,T) bool -> float metres. Also accepts (T,J,3) with a (T,) mask.

    Mean Euclidean distance between pred and true joint positions over all joints of all key frames. Measure it
    on the model output *before* any final overwrite of the key frames, otherwise it is 0 by construction.
    """
    p = _as_batched(pred_positions, 4, "pred_positions")
    t = _as_batched(true_positions, 4, "true_positions")
    _same_shape(p, t, "pred_positions", "true_positions")
    mask = _batched_mask(keyframe_mask, p.shape[:2])
    if not mask.any():
        raise MetricError("keyframe_error: keyframe_mask has no key frame")
    return float(np.mean(np.linalg.norm(p[mask] - t[mask], axis=-1)) * unit_to_m)


def velocity_pop(positions, keyframe_mask, unit_to_m: float = 0.01, fps: float = 15) -> float:
    """(B,T,J,3), mask (B,T) bool -> float m/s (also (T,J,3) with (T,)). The velocity jump at key frames.

    For each key frame k with both neighbours in range and at least one non-key neighbour:
    ||(p[k+1]-p[k]) - (p[k]-p[k-1])|| * fps * unit_to_m, averaged over joints and such key frames. Returns NaN
    when no key frame qualifies. Call it on real motion with the same mask for the reference value.
    """
    p = _as_batched(positions, 4, "positions")
    mask = _batched_mask(keyframe_mask, p.shape[:2])
    if p.shape[1] < 3:
        return float("nan")
    k, prev_, next_ = mask[:, 1:-1], mask[:, :-2], mask[:, 2:]
    sel = k & ~(prev_ & next_)                                            # (B,T-2), centred on frames 1..T-2
    if not sel.any():
        return float("nan")
    d2 = p[:, 2:] - 2.0 * p[:, 1:-1] + p[:, :-2]                          # (B,T-2,J,3)
    return float(np.mean(np.linalg.norm(d2[sel], axis=-1)) * fps * unit_to_m)


def foot_skating_ratio(foot_positions, fps: float, up_axis: int = 1, height_thresh_m: float = 0.05,
                       speed_thresh_mps: float = 0.5, unit_to_m: float = 0.01, ground_height: float = 0.0,
                       smooth_frames: int = 1) -> float:
    """(B,T,F,3) global foot joint positions -> float in [0,1] (also (T,F,3)). GMD foot skating ratio.

    A frame pair (t,t+1) of a foot skates when the foot is below ``height_thresh_m`` above ``ground_height``
    (data units, default the y=0 plane) in both frames and its horizontal speed exceeds ``speed_thresh_mps``.
    Ratio = skating pairs / all pairs, over feet and sequences. ``smooth_frames`` > 1 first applies a moving
    average of that many frames along time (GMD also reports a 5-frame average). Report real data's ratio beside.
    """
    x = _as_batched(foot_positions, 4, "foot_positions")
    if x.shape[-1] != 3 or up_axis not in (0, 1, 2):
        raise MetricError(f"foot_skating_ratio: need (B,T,F,3) and up_axis in 0..2, got {x.shape}, {up_axis}")
    if smooth_frames > 1:
        c = np.cumsum(np.concatenate([np.zeros_like(x[:, :1]), x], axis=1), axis=1)
        x = (c[:, smooth_frames:] - c[:, :-smooth_frames]) / smooth_frames
    if x.shape[1] < 2:
        raise MetricError(f"foot_skating_ratio: need at least 2 frames (after smoothing), got {x.shape[1]}")
    height = (x[..., up_axis] - ground_height) * unit_to_m                # (B,T,F) metres
    low = (height[:, 1:] < height_thresh_m) & (height[:, :-1] < height_thresh_m)
    horiz = [a for a in range(3) if a != up_axis]
    step = x[:, 1:][..., horiz] - x[:, :-1][..., horiz]
    speed = np.linalg.norm(step, axis=-1) * fps * unit_to_m               # (B,T-1,F) m/s
    return float(np.mean(low & (speed > speed_thresh_mps)))


_FOOT_RE = re.compile(r"toe|foot|ankle", re.IGNORECASE)


def foot_joints(names: Sequence[str]) -> list[int]:
    """(J,) joint names -> indices (ascending) of foot/ankle/toe joints, e.g. Foot_L, Toes_L, LeftFoot, l_ankle.

    Matches "toe", "foot" or "ankle" anywhere in the name, case-insensitively, whatever the side marker
    (_L/_R, Left/Right, L/R prefix or suffix). Raises MetricError (a ValueError) listing the names if none match.
    """
    found = [i for i, n in enumerate(names) if _FOOT_RE.search(n)]
    if not found:
        raise MetricError(f"foot_joints: no foot/toe/ankle joint among {list(names)}")
    return found


def seam_jerk(positions, seam_frames: Sequence[int], fps: float, window: int = 5,
              unit_to_m: float = 0.01) -> dict[str, float]:
    """(T,J,3) or (B,T,J,3), seams (S,) frame indices -> {"peak": m/s^3, "area": m/s^2}.

    Jerk = third finite difference p[i+3]-3p[i+2]+3p[i+1]-p[i] times fps^3 (m/s^3), norm per joint, mean over
    joints; sample i is placed at time i+1.5. Around each seam s (the first frame after a stitch; a velocity kink
    at frame s shows in the samples at s-0.5 and s+0.5) the samples with |i+1.5-s| <= ``window`` frames are
    taken: peak = their max, area = their sum / fps. Both are averaged over seams and sequences. Compare with the
    same measure on real motion.
    """
    p = _as_batched(positions, 4, "positions")
    T = p.shape[1]
    if T < 4:
        raise MetricError(f"seam_jerk: need at least 4 frames, got {T}")
    seams = np.asarray(seam_frames, dtype=np.int64).reshape(-1)
    if seams.size == 0 or np.any(seams < 0) or np.any(seams >= T):
        raise MetricError(f"seam_jerk: seam_frames must be non-empty and in [0, {T}), got {seams.tolist()}")
    d3 = p[:, 3:] - 3.0 * p[:, 2:-1] + 3.0 * p[:, 1:-2] - p[:, :-3]     # (B,T-3,J,3)
    jerk = np.linalg.norm(d3, axis=-1).mean(axis=-1) * fps ** 3 * unit_to_m  # (B,T-3)
    centres = np.arange(T - 3) + 1.5
    peaks, areas = [], []
    for s in seams:
        sel = np.abs(centres - s) <= window
        if not sel.any():
            raise MetricError(f"seam_jerk: no jerk sample within {window} frames of seam {int(s)}")
        peaks.append(jerk[:, sel].max(axis=1))
        areas.append(jerk[:, sel].sum(axis=1) / fps)
    return {"peak": float(np.mean(peaks)), "area": float(np.mean(areas))}


def _embeddings(x, name: str, ndim: int = 2) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != ndim:
        raise MetricError(f"{name}: expected {ndim} axes, got shape {x.shape}")
    return x


def fid(emb_a, emb_b) -> float:
    """(N,E), (M,E) -> float. Fréchet distance of Gaussians fitted to two embedding sets (N, M >= 2).

    |mu_a - mu_b|^2 + tr(S_a + S_b - 2 sqrtm(S_a S_b)), sample covariances (ddof=1); the real part of sqrtm is
    taken (a small diagonal is added if it is singular) and the result is clamped at 0. Biased upwards for small
    sets: compare only numbers computed with the same set sizes, and report real-vs-real beside.
    """
    a, b = _embeddings(emb_a, "emb_a"), _embeddings(emb_b, "emb_b")
    if a.shape[1] != b.shape[1] or len(a) < 2 or len(b) < 2:
        raise MetricError(f"fid: need (N>=2,E) and (M>=2,E) with equal E, got {a.shape} and {b.shape}")
    mu_a, mu_b = a.mean(axis=0), b.mean(axis=0)
    s_a, s_b = np.atleast_2d(np.cov(a, rowvar=False)), np.atleast_2d(np.cov(b, rowvar=False))
    prod = s_a @ s_b
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
        covmean = scipy.linalg.sqrtm(prod)
        bad = not np.all(np.isfinite(covmean)) or (
            np.linalg.norm(covmean @ covmean - prod) > 1e-6 * max(np.linalg.norm(prod), 1e-12))
        if bad:
            # Singular product: regularise as the reference FID implementation does.
            eps = np.eye(len(s_a)) * 1e-6
            covmean = scipy.linalg.sqrtm((s_a + eps) @ (s_b + eps))
    value = np.sum((mu_a - mu_b) ** 2) + np.trace(s_a) + np.trace(s_b) - 2.0 * np.trace(np.real(covmean))
    return float(max(value, 0.0))


def _random_distinct_pairs(n: int, num_pairs: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Return ``num_pairs`` index pairs (i, j), i != j, uniform over ordered distinct pairs of range(n)."""
    i = rng.integers(0, n, size=num_pairs)
    j = (i + rng.integers(1, n, size=num_pairs)) % n
    return i, j


def diversity(emb, num_pairs: int = 300, rng: np.random.Generator | int | None = None) -> float:
    """(N,E) -> float. Diversity (Guo et al. 2020): mean Euclidean distance of ``num_pairs`` random pairs.

    Pairs are of distinct samples, drawn with replacement (Guo draws two index sets of size 300, which needs
    N >= 300 and rarely pairs a sample with itself). ``rng``: a Generator or seed; None = fresh entropy.
    """
    x = _embeddings(emb, "emb")
    if len(x) < 2 or num_pairs < 1:
        raise MetricError(f"diversity: need at least 2 embeddings and num_pairs >= 1, got {x.shape}, {num_pairs}")
    i, j = _random_distinct_pairs(len(x), num_pairs, np.random.default_rng(rng))
    return float(np.mean(np.linalg.norm(x[i] - x[j], axis=-1)))


def multimodality(emb_grouped, num_pairs: int = 10, rng: np.random.Generator | int | None = None) -> float:
    """(C,S,E) embeddings of S samples for each of C conditions -> float. Multimodality (Guo et al. 2020).

    For each condition, the mean distance of ``num_pairs`` random pairs of distinct samples generated from it;
    then the mean over conditions. Guo et al. use S = 30 samples and 10 pairs per condition.
    """
    x = _embeddings(emb_grouped, "emb_grouped", ndim=3)
    if x.shape[1] < 2 or x.shape[0] < 1 or num_pairs < 1:
        raise MetricError(f"multimodality: need C>=1 groups of S>=2 samples and num_pairs>=1, got {x.shape}")
    gen = np.random.default_rng(rng)
    dists = [np.linalg.norm(g[i] - g[j], axis=-1).mean()
             for g in x for i, j in [_random_distinct_pairs(x.shape[1], num_pairs, gen)]]
    return float(np.mean(dists))


def mean_and_ci95(values) -> tuple[float, float]:
    """(R,) values over repeats -> (mean, half-width of the 95% confidence interval, Student t with R-1 dof).

    The half-width is NaN for a single value. Report as ``mean ± half_width``.
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0:
        raise MetricError("mean_and_ci95: no values")
    if v.size == 1:
        return float(v[0]), float("nan")
    half = scipy.stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size)
    return float(v.mean()), float(half)
