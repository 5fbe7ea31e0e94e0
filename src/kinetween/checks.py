"""What kinetween accepts, checked before any work: motion output paths, frame rates and the size of a resampled
motion, finite values within range, the size of an in-betweening request. Each raises a one-line KinetweenError
naming the parameter, file or frame."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from kinetween.config import MAX_GENERATED_FRAMES, MAX_OUTPUT_FRAMES, MAX_SAMPLES
from kinetween.data.motion import Motion
from kinetween.errors import KeyframeError, KinetweenError, quote
from kinetween.fileio import MAX_FPS, MAX_JOINT_FRAMES, MIN_FPS

MOTION_EXTENSIONS = (".bvh", ".glb", ".gltf")


def check_motion_path(path, what: str = "output") -> str:
    """The extension of a motion output, or KinetweenError naming the file when it is not one kinetween writes
    (a GIF, MP4 or PNG is a preview: ``--gif`` / ``--mp4`` / ``kinetween render``)."""
    ext = Path(path).suffix.lower()
    if ext not in MOTION_EXTENSIONS:
        hint = " (for a preview use --gif / --mp4, or `kinetween render`)" if ext in (".gif", ".mp4", ".png") else ""
        raise KinetweenError(f"{path}: cannot write a motion as {ext or 'a file without extension'!r}; the {what} must "
                             f"end in {', '.join(MOTION_EXTENSIONS)}{hint}")
    return ext


def output_frames(motion: Motion, fps: float) -> int:
    """How many frames ``motion.resample(fps)`` makes (phase 0), computed without making them."""
    if abs(fps - motion.fps) < 1e-9:
        return motion.num_frames
    ratio = motion.fps / fps
    if abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1:
        k = int(round(ratio))
        return -(-motion.num_frames // k)
    n = (motion.num_frames - 1) / ratio + 1e-9
    return int(min(n, 1e18)) + 1


def check_fps(fps, what: str = "fps") -> float:
    """A frame rate kinetween works at: finite, MIN_FPS..MAX_FPS."""
    try:
        value = float(fps)
    except (TypeError, ValueError):
        raise KinetweenError(f"{what}: expected a frame rate, got {quote(fps)}", param=what) from None
    if not (math.isfinite(value) and MIN_FPS <= value <= MAX_FPS):
        raise KinetweenError(f"{what}: must be a frame rate from {MIN_FPS:g} to {MAX_FPS:g}, got {fps}", param=what)
    return value


def check_resample(motion: Motion, fps: float, what: str = "fps", source=None) -> int:
    """The frame count of ``motion`` resampled to ``fps``, or KinetweenError when the rate is out of range or the
    result would exceed ``MAX_JOINT_FRAMES`` frames x joints."""
    fps = check_fps(fps, what)
    n = output_frames(motion, fps)
    J = motion.skeleton.num_joints
    if n * J > MAX_JOINT_FRAMES:
        src = f"{source}: " if source is not None else ""
        raise KinetweenError(f"{src}{motion.num_frames} frames at {motion.fps:g} fps resampled to {fps:g} fps would be "
                             f"{n:,} frames of {J} joints, more than kinetween makes ({MAX_JOINT_FRAMES:,} frames x "
                             f"joints)")
    return n


def resample(motion: Motion, fps: float, what: str = "fps", source=None) -> Motion:
    """``motion.resample(fps)`` with the rate and the size of the result checked first (``check_resample``), so
    that a slow clip (``Frame Time: 1000``) or ``--fps 1e6`` is an error, not 10 GB."""
    check_resample(motion, fps, what, source)
    if abs(float(fps) - motion.fps) > 1e-9:  # splines through non-finite or huge values fail inside scipy
        check_values(motion, source if source is not None else what)
    return motion.resample(float(fps))


POSITION_LIMIT = 1e7  # |translation| in file units (cm: 100 km); beyond it forward kinematics loses all precision


def check_values(motion: Motion, where, frames=None) -> None:
    """KinetweenError naming ``where`` and the first frame (and joint) whose rotation is not finite or whose
    translation is not finite or beyond ``POSITION_LIMIT``; ``frames`` (a slice or indices) limits the check."""
    sel = slice(None) if frames is None else frames
    pos, rot = motion.local_positions[sel], motion.local_rotations[sel]
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(pos) <= POSITION_LIMIT).all(axis=-1) | ~np.isfinite(rot).all(axis=-1)  # (T, J)
    if bad.any():
        t, j = (int(i) for i in np.argwhere(bad)[0])
        frame = int(np.arange(motion.num_frames)[sel][t])
        name = quote(motion.skeleton.names[j])
        if not np.isfinite(rot[t, j]).all():
            raise KinetweenError(f"{where}: frame {frame}: joint {name} has a rotation that is not finite")
        value = float(pos[t, j][np.argmax(~(np.abs(pos[t, j]) <= POSITION_LIMIT))])
        raise KinetweenError(f"{where}: frame {frame}: joint {name} has a translation of {value:g}, beyond the "
                             f"{POSITION_LIMIT:g} kinetween works with")


def check_request(keys, length=None, num_samples: int = 1) -> None:
    """The size of an in-betweening request, before anything is generated: key frames and ``length`` within
    ``MAX_OUTPUT_FRAMES``, ``num_samples`` within ``MAX_SAMPLES``, and their product within
    ``MAX_GENERATED_FRAMES``. Raises KeyframeError naming the parameter."""
    if isinstance(num_samples, bool) or not isinstance(num_samples, (int, np.integer)) or not 1 <= num_samples <= MAX_SAMPLES:
        raise KeyframeError(f"num_samples: must be an integer from 1 to {MAX_SAMPLES}, got {num_samples!r}", param="num_samples")
    if length is not None and (isinstance(length, bool) or not isinstance(length, (int, np.integer))
                               or not 1 <= length <= MAX_OUTPUT_FRAMES):
        raise KeyframeError(f"length: must be an integer from 1 to {MAX_OUTPUT_FRAMES}, got {length!r}", param="length")
    keys = list(keys)
    if keys and max(keys) >= MAX_OUTPUT_FRAMES:
        raise KeyframeError(f"keyframes: frame {max(keys)} is past the longest output kinetween makes "
                            f"({MAX_OUTPUT_FRAMES} frames)", param="keyframes")
    frames = length if length is not None else (max(keys) + 1 if keys else 1)
    if frames * num_samples > MAX_GENERATED_FRAMES:
        raise KeyframeError(f"num_samples: {num_samples} samples of {frames} frames is {frames * num_samples:,} frames to "
                            f"generate, more than kinetween makes in one request ({MAX_GENERATED_FRAMES:,})", param="num_samples")


