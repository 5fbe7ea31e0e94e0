"""Key frames: parsing frame lists, checking them, and drawing training key-frame masks.

Training draws key frames from a mixture of patterns, because users need more than the paper's random sets:
- ``random``: the paper's choice, 1 to T/2 poses at random indices;
- ``transition``: a block of past frames plus one target frame (the LaFAN1 set-up);
- ``ends``: a block at each end with a gap between (stitching two clips);
- ``sparse``: evenly spread single poses (an animator's key poses);
- ``single``: one pose.
Besides the mixture, ``lafan_masks`` draws the benchmarked task exactly (10 past frames, a gap, one target frame,
nothing after it), which training gives a share of its batches of its own (``TrainConfig.lafan_fraction``).
"""

from __future__ import annotations

import numpy as np

from kinetween.config import KEYFRAME_PATTERNS, MAX_OUTPUT_FRAMES  # noqa: F401 (KEYFRAME_PATTERNS: names drawn here)
from kinetween.errors import KeyframeError, quote

# Patterns whose users also want the frames outside the key frames (before the first / after the last) generated;
# in the others those frames are only scored by the paper's all-frame loss.
EXTRAPOLATING_PATTERNS = ("random", "ends", "sparse", "single")


def parse_frame_spec(text, what: str = "keyframes", limit: int = MAX_OUTPUT_FRAMES) -> list[int]:
    """"0-9,40" -> [0, 1, ..., 9, 40], every frame in 0..limit-1, checked before the list is made (so "0-99999999"
    is an error, not 100 million integers). Raises KeyframeError naming ``what`` and the bad part."""
    text = str(text)
    if len(text) > 100_000:
        raise KeyframeError(f"{what}: frame list of {len(text):,} characters is too long", param=what)
    ranges, total = [], 0
    for part in filter(None, (p.strip() for p in text.split(","))):
        sign, body = ("-", part[1:]) if part.startswith("-") else ("", part)
        lo, dash, hi = body.partition("-")
        try:
            a, b = int(sign + lo), int(hi if dash else sign + lo)
        except ValueError:
            raise KeyframeError(f"{what}: cannot read {quote(part)} in the frame list (use e.g. 0-9,40)",
                                param=what) from None
        for v in (a, b):
            if not 0 <= v < limit:
                raise KeyframeError(f"{what}: frame {v} is outside 0..{limit - 1} (the longest output kinetween "
                                    f"makes is {limit} frames)", param=what)
        if b < a:
            raise KeyframeError(f"{what}: frame list {quote(text)}: cannot read {quote(part)} (use e.g. 0-9,40)",
                                param=what)
        total += b - a + 1
        if total > limit:
            raise KeyframeError(f"{what}: more than {limit} frames in the list", param=what)
        ranges.append(range(a, b + 1))
    if not ranges:
        raise KeyframeError(f"{what}: frame list {quote(text)} is empty", param=what)
    return [f for r in ranges for f in r]


def frame_list(value, what: str = "keyframes", limit: int = MAX_OUTPUT_FRAMES) -> list[int]:
    """A frame list as a request gives it: the text ``parse_frame_spec`` reads, or a non-empty list of integers in
    0..limit-1 (a JSON job or request body). Raises KeyframeError naming ``what``."""
    if isinstance(value, str):
        return parse_frame_spec(value, what, limit)
    if not isinstance(value, (list, tuple)) or not all(isinstance(f, int) and not isinstance(f, bool) for f in value):
        raise KeyframeError(f"{what}: expected a frame list like \"0-9,40\" or a list of integers", param=what)
    if not value:
        raise KeyframeError(f"{what}: no key frame given", param=what)
    bad = [f for f in value if not 0 <= f < limit]
    if bad:
        raise KeyframeError(f"{what}: frame {bad[0]} is outside 0..{limit - 1}", param=what)
    return list(value)


def output_length(keyframes, length: int | None = None) -> int:
    """The output length: ``length`` when given, else up to the last key frame (nothing past the last key pose is
    invented unless asked for)."""
    if length is None:
        length = max(int(f) for f in keyframes) + 1
    if length < 1:
        raise KeyframeError(f"length: must be >= 1, got {length}", param="length")
    return int(length)


def check_keyframes(frames, length: int, max_keyframes: int | None = None, what: str = "keyframes") -> list[int]:
    """Validate key-frame indices for an output of ``length`` frames; returns them sorted."""
    seen = set()
    for f in frames:
        if f < 0 or f >= length:
            raise KeyframeError(f"{what}: frame {f} is outside the output's 0..{length - 1}", param=what)
        if f in seen:
            raise KeyframeError(f"{what}: frame {f} is given twice", param=what)
        seen.add(f)
    if max_keyframes is not None and len(frames) > max_keyframes:
        raise KeyframeError(f"{what}: {len(frames)} key frames, more than the {max_keyframes} the model was trained for", param=what)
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
                       max_keys: int | None = None, return_patterns: bool = False):
    """(B, window) bool key-frame masks, one pattern per window drawn from ``mixture`` (weights); with
    ``return_patterns`` also the list of pattern names drawn."""
    names = [n for n, w in mixture.items() if w > 0]
    weights = np.array([mixture[n] for n in names], dtype=np.float64)
    if not names:
        raise KeyframeError("key-frame mixture has no pattern with positive weight")
    max_keys = max_keys or window // 2
    out = np.zeros((len(lengths), window), dtype=bool)
    drawn = []
    for b, n in enumerate(lengths):
        pattern = names[rng.choice(len(names), p=weights / weights.sum())]
        drawn.append(pattern)
        out[b, :int(n)] = _draw_one(pattern, int(n), rng, max_keys)
    import torch  # here, not at the top: the frame-list parser serves torch-free commands (render --highlight)

    return (torch.from_numpy(out), drawn) if return_patterns else torch.from_numpy(out)


def lafan_masks(lengths, context: int, max_gap: int, rng: np.random.Generator, min_gap: int = 1):
    """The LaFAN1 set-up on windows of ``context + max_gap + 1`` frames: key frames 0..context-1 and the target
    context + gap (gap uniform in min_gap..max_gap, and short enough for each window's length in ``lengths``),
    padding after the target. -> (keyframe_mask, pad_mask), each (B, W) bool."""
    W = context + max_gap + 1
    room = np.clip(np.asarray(lengths, dtype=np.int64) - context - 1, min_gap, max_gap)
    gaps = np.floor(rng.random(len(room)) * (room - min_gap + 1)).astype(np.int64) + min_gap
    frames = np.arange(W)[None, :]
    target = context + gaps[:, None]
    keys = (frames < context) | (frames == target)
    import torch

    return torch.from_numpy(keys), torch.from_numpy(frames > target)
