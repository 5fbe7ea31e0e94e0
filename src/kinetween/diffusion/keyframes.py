"""Key frames: parsing frame lists, drawing training key-frame masks, imposing known poses.

Training draws key frames from a mixture of patterns, because users need more than the paper's random sets:
- ``random``: the paper's choice, 1 to T/2 poses at random indices;
- ``transition``: a block of past frames plus one target frame (the LaFAN1 set-up);
- ``ends``: a block at each end with a gap between (stitching two clips);
- ``sparse``: evenly spread single poses (an animator's key poses);
- ``single``: one pose.
"""

from __future__ import annotations

import numpy as np
import torch

from kinetween.errors import KeyframeError

KEYFRAME_PATTERNS = ("random", "transition", "ends", "sparse", "single")


def parse_frame_spec(text: str) -> list[int]:
    """"0-9,40" -> [0, 1, ..., 9, 40]; raises KeyframeError naming the bad part."""
    frames: list[int] = []
    for part in filter(None, (p.strip() for p in str(text).split(","))):
        try:
            if "-" in part[1:]:
                lo, hi = part.split("-", 1)
                a, b = int(lo), int(hi)
                if b < a:
                    raise ValueError
                frames.extend(range(a, b + 1))
            else:
                frames.append(int(part))
        except ValueError:
            raise KeyframeError(f"frame list {text!r}: cannot read {part!r} (use e.g. 0-9,40)") from None
    if not frames:
        raise KeyframeError(f"frame list {text!r} is empty")
    return frames


def check_keyframes(frames, length: int, max_keyframes: int | None = None, what: str = "--keyframes") -> list[int]:
    """Validate key-frame indices for an output of ``length`` frames; returns them sorted."""
    seen = set()
    for f in frames:
        if f < 0 or f >= length:
            raise KeyframeError(f"{what}: frame {f} is outside the output's 0..{length - 1}")
        if f in seen:
            raise KeyframeError(f"{what}: frame {f} is given twice")
        seen.add(f)
    if max_keyframes is not None and len(frames) > max_keyframes:
        raise KeyframeError(f"{what}: {len(frames)} key frames, more than the {max_keyframes} the model was trained for")
    return sorted(frames)


def _draw_one(pattern: str, length: int, rng: np.random.Generator, max_keys: int) -> np.ndarray:
    mask = np.zeros(length, dtype=bool)
    if length <= 2 or pattern == "single":
        mask[rng.integers(length)] = True
        return mask
    if pattern == "random":
        k = int(rng.integers(1, max(2, min(max_keys, length // 2) + 1)))
        mask[rng.choice(length, size=k, replace=False)] = True
    elif pattern == "transition":
        # Half the time the LaFAN1 set-up proper (10 past frames, a gap of up to 30); otherwise any block and gap.
        lafan = rng.random() < 0.5 and length >= 13
        past = min(10, length - 3) if lafan else int(rng.integers(1, min(10, length - 2) + 1))
        gap = int(rng.integers(1, (min(31, length - past) if lafan else length - past)))  # frames before the target
        start = int(rng.integers(0, length - past - gap))
        mask[start:start + past] = True
        mask[start + past + gap] = True
    elif pattern == "ends":
        block = int(rng.integers(1, min(10, (length - 1) // 2) + 1))
        gap = int(rng.integers(1, length - 2 * block + 1))
        start = int(rng.integers(0, length - 2 * block - gap + 1))
        mask[start:start + block] = True
        mask[start + block + gap:start + 2 * block + gap] = True
    elif pattern == "sparse":
        spacing = int(rng.integers(4, max(5, length // 2)))
        offset = int(rng.integers(0, spacing))
        mask[offset::spacing] = True
        if not mask.any():
            mask[offset % length] = True
    else:
        raise KeyframeError(f"unknown key-frame pattern {pattern!r}; expected one of {', '.join(KEYFRAME_PATTERNS)}")
    if mask.sum() > max_keys:
        keep = np.flatnonzero(mask)[:max_keys]
        mask[:] = False
        mask[keep] = True
    return mask


def draw_keyframe_mask(lengths, window: int, mixture: dict[str, float], rng: np.random.Generator,
                       max_keys: int | None = None) -> torch.Tensor:
    """(B, window) bool key-frame masks, one pattern per window drawn from ``mixture`` (weights)."""
    names = [n for n, w in mixture.items() if w > 0]
    weights = np.array([mixture[n] for n in names], dtype=np.float64)
    if not names:
        raise KeyframeError("key-frame mixture has no pattern with positive weight")
    max_keys = max_keys or window // 2
    out = np.zeros((len(lengths), window), dtype=bool)
    for b, n in enumerate(lengths):
        pattern = names[rng.choice(len(names), p=weights / weights.sum())]
        out[b, :int(n)] = _draw_one(pattern, int(n), rng, max_keys)
    return torch.from_numpy(out)


def impose_keyframes(x: torch.Tensor, known: torch.Tensor, keyframe_mask: torch.Tensor) -> torch.Tensor:
    """(B, T, D): ``known`` at key frames, ``x`` elsewhere."""
    return torch.where(keyframe_mask[..., None], known, x)
