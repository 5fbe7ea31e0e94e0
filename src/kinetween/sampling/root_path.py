"""Root paths: the trajectory joint's ground path (and facing) an in-between follows.

``RootPath`` holds output frames, world x, z and an optional facing; it is read from a CSV file
(``read_path_csv``), taken from a clip (``path_from_motion``), and brought into a canonical frame
(``path_in_frame``) for sampling, where ``sampling/constraints.py`` imposes it on the root's feature dims.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from kinetween.data.features import FeatureLayout
from kinetween.data.rotations import wrap_angle
from kinetween.errors import KeyframeError, KinetweenError, quote
from kinetween.sampling.partial_keys import _norm


@dataclass(frozen=True)
class RootPath:
    """The trajectory joint's ground trajectory: output ``frames`` (K,) at the model's rate, world ``xz`` (K, 2)
    in the motion's units, optional world facing ``yaw`` (K,) in radians about +Y (0 = facing +Z; NaN = free)."""

    frames: np.ndarray
    xz: np.ndarray
    yaw: np.ndarray | None = None

    def __post_init__(self):
        f = np.asarray(self.frames)
        if f.ndim != 1 or np.asarray(self.xz).shape != (len(f), 2) or (
                self.yaw is not None and np.asarray(self.yaw).shape != (len(f),)):
            raise KeyframeError(f"path: frames (K,), xz (K, 2) and yaw (K,) must agree, got {f.shape}, "
                                f"{np.asarray(self.xz).shape}, {None if self.yaw is None else np.asarray(self.yaw).shape}", param="path")
        if len(f) == 0:
            raise KeyframeError("path: no frame given", param="path")
        if (f < 0).any():
            raise KeyframeError(f"path: frame {int(f.min())} is negative", param="path")
        values, counts = np.unique(f, return_counts=True)
        if (counts > 1).any():
            raise KeyframeError(f"path: frame {int(values[np.argmax(counts > 1)])} is given twice", param="path")
        if not np.isfinite(self.xz).all() or np.abs(self.xz).max() > 1e7:
            raise KeyframeError("path: x and z must be finite and within 1e7", param="path")


MAX_PATH_BYTES = 16 * 1024 * 1024


def read_path_csv(path) -> RootPath:
    """A path file: one ``frame, x, z[, yaw]`` row per line (commas or whitespace; an optional header line; ``#``
    comments); frames are output frames at the model's rate, x and z in the motion's units (world coordinates
    of the clip or poses), yaw in degrees about +Y (0 = facing +Z). All rows have the yaw column or none do.
    Raises KinetweenError naming the file and line."""
    from kinetween.fileio import read_bytes_limited

    try:
        text = read_bytes_limited(path, MAX_PATH_BYTES, "path file").decode("utf-8")
    except OSError as err:
        raise KinetweenError(f"{path}: cannot read the path file ({err.strerror or err})") from None
    except UnicodeDecodeError as err:
        raise KinetweenError(f"{path}: not a CSV path file (not UTF-8 text: byte {err.start})") from None
    rows, width, seen = [], None, set()
    for n, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c for c in re.split(r"[,\s;]+", line) if c]
        if not rows and width is None and cells and not _is_number(cells[0]):
            if [_norm(c) for c in cells] not in (["frame", "x", "z"], ["frame", "x", "z", "yaw"]):
                raise KinetweenError(f"{path}:{n}: header must be frame,x,z[,yaw], got {quote(line)}")
            width = len(cells)
            continue
        if len(cells) not in (3, 4):
            raise KinetweenError(f"{path}:{n}: expected 3 or 4 values (frame, x, z[, yaw]), got {len(cells)}")
        if width is not None and len(cells) != width:
            raise KinetweenError(f"{path}:{n}: expected {width} values like the lines before, got {len(cells)}")
        width = len(cells)
        if not re.fullmatch(r"\d{1,7}", cells[0]):
            raise KinetweenError(f"{path}:{n}: frame must be a non-negative integer, got {quote(cells[0])}")
        try:
            values = [float(c) for c in cells[1:]]
        except ValueError:
            bad = next(c for c in cells[1:] if not _is_number(c))
            raise KinetweenError(f"{path}:{n}: not a number: {quote(bad)}") from None
        if not all(math.isfinite(v) and abs(v) <= 1e7 for v in values):
            raise KinetweenError(f"{path}:{n}: values must be finite and within 1e7, got {quote(line)}")
        frame = int(cells[0])
        if frame in seen:
            raise KinetweenError(f"{path}:{n}: frame {frame} is given twice")
        seen.add(frame)
        rows.append((frame, *values))
    if not rows:
        raise KinetweenError(f"{path}: no path rows (expected lines of frame, x, z[, yaw])")
    a = np.asarray(rows, dtype=np.float64)
    yaw = np.deg2rad(a[:, 3]) if width == 4 else None
    return RootPath(a[:, 0].astype(np.int64), a[:, 1:3].copy(), yaw)


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def path_from_motion(motion, layout: FeatureLayout, fps: float, *, facing: bool = True,
                     length: int | None = None) -> RootPath:
    """The trajectory joint's ground path (and facing) of a clip, resampled to ``fps``: output frame i is the
    clip's time i / fps; at most ``length`` frames."""
    from kinetween.data.features import facing_yaw
    from kinetween.data.kinematics import forward_kinematics

    m = motion.resample(fps) if abs(motion.fps - fps) > 1e-9 else motion
    if length is not None:
        m = m.slice(0, min(length, m.num_frames))
    g_rot, g_pos = forward_kinematics(m.local_rotations, m.local_positions, m.skeleton.parents)
    traj = layout.trajectory_joint
    yaw = facing_yaw(g_pos, g_rot[:, traj], layout) if facing else None
    return RootPath(np.arange(m.num_frames), g_pos[:, traj][:, [0, 2]].copy(), yaw)


def path_in_frame(path: RootPath, frame) -> tuple[np.ndarray, np.ndarray | None]:
    """World path -> (xz (K, 2), yaw (K,) or None) in the canonical frame ``frame`` (features.CanonicalFrame)."""
    yaw0, origin = float(frame.yaw), np.asarray(frame.origin, dtype=np.float64)
    c, s = math.cos(-yaw0), math.sin(-yaw0)
    d = np.asarray(path.xz, dtype=np.float64) - origin[[0, 2]]
    xz = np.stack([c * d[:, 0] + s * d[:, 1], c * d[:, 1] - s * d[:, 0]], axis=1)
    yaw = None if path.yaw is None else wrap_angle(np.asarray(path.yaw, dtype=np.float64) - yaw0)
    return xz, yaw
