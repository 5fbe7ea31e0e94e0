"""A motion: a skeleton, a frame rate, and per-frame local joint rotations and translations.

Operations return new motions and never modify their input.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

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
        ``phase``), as the paper does; otherwise (upsampling, or a non-integer ratio) the motion is sampled at the
        new frame times with ``interpolate_poses``: quintic splines (C4) through every frame, so source frames that
        fall on an output frame come back exactly and the velocity is continuous (no every-other-frame
        acceleration pattern when 15 fps output is written at 30 fps).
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
        """The motion sampled at arbitrary times (seconds from frame 0) with ``interpolate_poses``; times outside
        the clip hold its first/last frame, times on a source frame return that frame exactly."""
        rot, pos = interpolate_poses(np.arange(self.num_frames) / self.fps, self.local_rotations,
                                     self.local_positions, times_s)
        return Motion(self.skeleton, self.fps if fps is None else fps, rot, pos)


def _continuous_quats(q: np.ndarray) -> np.ndarray:
    """(T, ..., 4) -> the same rotations with signs flipped so consecutive quaternions have dot >= 0."""
    if len(q) < 2:
        return q.copy()
    flips = np.where(np.sum(q[1:] * q[:-1], axis=-1) < 0, -1.0, 1.0)
    sign = np.concatenate([np.ones_like(flips[:1]), np.cumprod(flips, axis=0)])
    return q * sign[..., None]


def interpolate_poses(times, local_rotations, local_positions, new_times, degree: int = 5):
    """Poses known at ``times`` (T,) seconds, strictly increasing, not necessarily evenly spaced -> the poses at
    ``new_times`` (N,): (N, J, 4) XYZW rotations and (N, J, 3) translations.

    The one resampling function of kinetween (``Motion.resample``/``at_times``: ``convert --fps``,
    ``inbetween --fps``, ``render --fps``, stitching, ``prepare``'s non-integer ratios). Translations: an
    interpolating spline of ``degree`` 5 (``scipy.interpolate.make_interp_spline``, C4; 3: ``CubicSpline``, C2;
    fewer than 6 poses: cubic). Rotations: the same spline through the quaternions, signs made continuous along
    time, renormalised (as smooth as the spline wherever consecutive rotations are less than 180 degrees apart).
    Times at a known pose (within 1e-9 s) return it exactly; times outside [times[0], times[-1]] hold the
    first/last pose; one pose is held everywhere.

    Measured on the 77 validation clips (30 fps, every other frame dropped and restored; README "Stitching"):
    mean joint error 0.088 cm (quintic) / 0.080 (cubic) / 0.232 (slerp + lerp), median odd/even-frame acceleration
    ratio 1.01 / 1.04 / 2.72 (the clips themselves: 1.015); scipy's ``RotationSpline`` on rotations gave 0.081 cm
    and 1.06 at 17x the time, Catmull-Rom (C1) 0.096 cm and 1.19. On the shipped model's 15 fps in-betweens written
    at 30 fps the quintic's median ratio is 1.15-1.33 against 1.72-1.94 for the cubic (the model's frames are
    jerkier than real motion), at 1-2% more L2P.
    """
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    q = np.asarray(local_rotations, dtype=np.float64)
    p = np.asarray(local_positions, dtype=np.float64)
    tn = np.asarray(new_times, dtype=np.float64).reshape(-1)
    if len(t) != len(q) or len(t) != len(p) or len(t) == 0:
        raise ValueError(f"interpolate_poses: {len(t)} times for {len(q)} rotations and {len(p)} translations")
    if np.any(np.diff(t) <= 0):
        raise ValueError("interpolate_poses: times must be strictly increasing")
    tc = np.clip(tn, t[0], t[-1])
    if len(t) == 1:
        return np.repeat(q, len(tn), axis=0), np.repeat(p, len(tn), axis=0)
    if degree < 3:
        raise ValueError(f"interpolate_poses: degree must be 3 or 5, got {degree}")
    k = 5 if degree >= 5 and len(t) > 5 else 3
    if len(t) <= _FEW_POSES and len(tc) <= _FEW_TIMES:  # key poses: the spline as its weights, made once
        w = _spline_weights(t.tobytes(), tc.tobytes(), k)
        spline = lambda y: w @ y.reshape(len(t), -1)  # noqa: E731
    else:
        spline = lambda y: _spline(t, y, k)(tc).reshape(len(tc), -1)  # noqa: E731
    qc = _continuous_quats(q)
    if qc.shape[:-1] == p.shape[:-1]:  # one spline through both (its columns are independent: the same values)
        both = spline(np.concatenate([qc, p], axis=-1)).reshape((len(tc),) + qc.shape[1:-1] + (7,))
        rot, pos = np.ascontiguousarray(both[..., :4]), np.ascontiguousarray(both[..., 4:])
    else:
        pos = spline(p).reshape((len(tc),) + p.shape[1:])
        rot = spline(qc).reshape((len(tc),) + qc.shape[1:])
    rot /= np.maximum(np.linalg.norm(rot, axis=-1, keepdims=True), 1e-12)
    # Key poses exact, and each output quaternion on the hemisphere of the nearest known one.
    nearest = np.clip(np.searchsorted(t, tc), 1, len(t) - 1)
    nearest -= (tc - t[nearest - 1]) < (t[nearest] - tc)
    rot *= np.where(np.sum(rot * qc[nearest], axis=-1, keepdims=True) < 0, -1.0, 1.0)
    exact = np.abs(t[nearest] - tc) <= 1e-9
    rot[exact], pos[exact] = q[nearest[exact]], p[nearest[exact]]
    return rot, pos


# Up to this many known poses (key poses, not a clip's frames) the spline is applied as its weights: a spline is
# linear in the values it passes through, so y(new_times) = weights @ y, with the weights the spline of the
# identity. The same values (to rounding), and the spline is made once per set of times instead of once per call:
# retargeting an in-between back onto a rig interpolates twice through the same key times (``data.retarget``).
_FEW_POSES, _FEW_TIMES = 64, 2048  # the cache's 8 weight arrays stay under 8 MB


def _spline(t, y, k: int):
    from scipy.interpolate import CubicSpline, make_interp_spline

    return make_interp_spline(t, y, k=5, axis=0) if k == 5 else CubicSpline(t, y, axis=0)


@lru_cache(maxsize=8)
def _spline_weights(t_bytes: bytes, tc_bytes: bytes, k: int) -> np.ndarray:
    """(N, K) weights of the degree-``k`` interpolating spline through K times at N new times (float64 bytes)."""
    t, tc = np.frombuffer(t_bytes), np.frombuffer(tc_bytes)
    w = _spline(t, np.eye(len(t)), k)(tc)
    w.setflags(write=False)
    return w
