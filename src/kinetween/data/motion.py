"""A motion: a skeleton, a frame rate, and per-frame local joint rotations and translations.

Operations return new motions and never modify their input.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinetween.data.rotations import quat_slerp
from kinetween.data.skeleton import Skeleton


@dataclass(frozen=True, eq=False)
class Motion:
    """``local_rotations`` (T, J, 4) XYZW and ``local_positions`` (T, J, 3): each joint's rotation and translation
    relative to its parent, in the file's units. For joints without position channels the translation is the
    skeleton offset in every frame; keeping it per frame lets layouts with 6 channels on every joint round-trip."""

    skeleton: Skeleton
    fps: float
    local_rotations: np.ndarray
    local_positions: np.ndarray

    def __post_init__(self):
        T, J = self.local_rotations.shape[:2]
        if self.local_rotations.shape != (T, J, 4) or self.local_positions.shape != (T, J, 3):
            raise ValueError("motion: local_rotations must be (T, J, 4) and local_positions (T, J, 3)")
        if J != self.skeleton.num_joints:
            raise ValueError(f"motion has {J} joints, skeleton has {self.skeleton.num_joints}")
        if not self.fps > 0:
            raise ValueError(f"motion: fps must be positive, got {self.fps}")

    @property
    def num_frames(self) -> int:
        return self.local_rotations.shape[0]

    @property
    def duration(self) -> float:
        """Seconds from the first to one frame past the last (frames * frame time)."""
        return self.num_frames / self.fps

    def slice(self, start: int, stop: int | None = None) -> "Motion":
        return Motion(self.skeleton, self.fps, self.local_rotations[start:stop].copy(),
                      self.local_positions[start:stop].copy())

    def with_frames(self, local_rotations: np.ndarray, local_positions: np.ndarray, fps: float | None = None):
        return Motion(self.skeleton, self.fps if fps is None else fps, local_rotations, local_positions)

    def trajectory_joint(self) -> int:
        """The joint that carries the root trajectory: the first joint whose translation changes over time.

        Found from the data: in the shared clips a static ``joint_Root`` sits above ``Hips``, which moves.
        Falls back to joint 0 for a motion that never translates.
        """
        spread = np.ptp(self.local_positions, axis=0).max(axis=1) if self.num_frames > 1 else np.zeros(1)
        moving = np.flatnonzero(spread > 1e-6)
        return int(moving[0]) if len(moving) else 0

    def resample(self, fps: float, phase: int = 0) -> "Motion":
        """The motion at another frame rate.

        When the source rate is an integer multiple of the target, frames are selected (every k-th frame from
        ``phase``), as the paper does; otherwise rotations are slerped and translations lerped at the new times.
        """
        if abs(fps - self.fps) < 1e-9 and phase == 0:
            return self.slice(0)
        ratio = self.fps / fps
        if abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1:
            k = int(round(ratio))
            if not 0 <= phase < k:
                raise ValueError(f"phase must be in [0, {k}) for {self.fps:g} -> {fps:g} fps")
            return Motion(self.skeleton, fps, self.local_rotations[phase::k].copy(),
                          self.local_positions[phase::k].copy())
        n_out = int(np.floor((self.num_frames - 1) / ratio + 1e-9)) + 1
        return self.at_times(np.arange(n_out) / fps, fps)

    def at_times(self, times_s, fps: float | None = None) -> "Motion":
        """The motion sampled at arbitrary times (seconds from frame 0), slerping rotations and lerping
        translations between the surrounding frames; times outside the clip hold its first/last frame."""
        frames = np.clip(np.asarray(times_s, dtype=np.float64) * self.fps, 0, self.num_frames - 1)
        i0 = np.minimum(np.floor(frames).astype(int), self.num_frames - 1)
        i1 = np.minimum(i0 + 1, self.num_frames - 1)
        w = frames - i0
        J = self.skeleton.num_joints
        rot = quat_slerp(self.local_rotations[i0], self.local_rotations[i1], np.repeat(w[:, None], J, axis=1))
        pos = self.local_positions[i0] * (1 - w[:, None, None]) + self.local_positions[i1] * w[:, None, None]
        return Motion(self.skeleton, self.fps if fps is None else fps, np.ascontiguousarray(rot), pos)
