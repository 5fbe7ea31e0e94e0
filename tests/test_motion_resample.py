"""The one resampling function (data.motion.interpolate_poses, Motion.resample / at_times) on a known analytic
motion: round trips, key poses exact, any ratio, C1 (and better) continuity, no every-other-frame pattern."""

from __future__ import annotations

import numpy as np
import pytest

from kinetween.assets import CLIPS
from kinetween.data.bvh import load_bvh
from kinetween.data.kinematics import global_positions
from kinetween.data.motion import Motion, interpolate_poses
from kinetween.data.rotations import axis_angle_to_quat, quat_slerp


def analytic(fps: float, seconds: float = 3.0) -> Motion:
    """The shipped walk's skeleton moving analytically: hips translating and bobbing, every joint turning about
    a fixed axis by a smooth angle (below 1 rad), all smooth functions of time."""
    sk = load_bvh(CLIPS / "dataset-1_walk_happy_002.bvh").skeleton
    t = np.arange(int(round(seconds * fps)) + 1) / fps
    J = sk.num_joints
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(J, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    freq, phase = rng.uniform(0.3, 1.2, J), rng.uniform(0, 2 * np.pi, J)
    angle = 0.8 * np.sin(2 * np.pi * freq[None] * t[:, None] + phase[None])  # (T, J)
    rot = axis_angle_to_quat(angle[..., None] * axes[None])
    pos = np.broadcast_to(sk.offsets, (len(t), J, 3)).copy()
    pos[:, 1] = np.stack([120 * t, 90 + 3 * np.sin(2 * np.pi * 1.7 * t), 40 * np.sin(2 * np.pi * 0.4 * t)], 1)
    return Motion(sk, fps, rot, pos)


def acc_peaks(m: Motion) -> np.ndarray:
    p = global_positions(m)
    return np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=-1).max(axis=1) * m.fps ** 2


def odd_even(m: Motion) -> float:
    a = acc_peaks(m)
    return max(a[1::2].mean(), a[0::2].mean()) / min(a[1::2].mean(), a[0::2].mean())


def position_error_cm(a: Motion, b: Motion) -> float:
    return float(np.linalg.norm(global_positions(a) - global_positions(b), axis=-1).mean())


def test_upsampling_keeps_key_poses_exact_and_matches_the_analytic_motion():
    truth = analytic(30)
    low = truth.resample(15)  # integer ratio: frame selection
    assert np.array_equal(low.local_rotations, truth.local_rotations[::2])
    up = low.resample(30)
    assert up.fps == 30 and up.num_frames == truth.num_frames
    assert np.array_equal(up.local_rotations[::2], low.local_rotations)  # key poses bit-exact
    assert np.array_equal(up.local_positions[::2], low.local_positions)
    err = position_error_cm(up, truth)
    old = _lerp_slerp(low, np.arange(truth.num_frames) / 30)
    assert err < 0.05, err  # well under a millimetre
    assert err < 0.2 * position_error_cm(old, truth)


def test_any_ratio_round_trip():
    truth = analytic(60)
    there = truth.resample(24)  # 2.5: not an integer ratio
    assert there.fps == 24 and there.num_frames == int(np.floor((truth.num_frames - 1) / 2.5 + 1e-9)) + 1
    back = there.resample(60)
    n = min(back.num_frames, truth.num_frames)
    assert position_error_cm(back.slice(0, n), truth.slice(0, n)) < 0.05
    # frames of the 24 fps motion that sit on a 60 fps frame (every second one) are that frame, exactly
    assert np.array_equal(there.local_rotations[::2], truth.local_rotations[::5])


def test_no_every_other_frame_acceleration_pattern():
    truth = analytic(30)
    up = truth.resample(15).resample(30)
    assert odd_even(truth) < 1.03
    assert odd_even(up) < 1.05
    assert odd_even(_lerp_slerp(truth.resample(15), np.arange(truth.num_frames) / 30)) > 2


@pytest.mark.parametrize("degree", [3, 5])
def test_velocity_and_acceleration_are_continuous_across_the_known_poses(degree):
    m = analytic(15)
    t = np.arange(m.num_frames) / m.fps
    eps = 1e-4
    for k in (5, 17, 30):  # known poses inside the clip
        ts = t[k] + eps * np.array([-2, -1, 0, 1, 2])
        _, pos = interpolate_poses(t, m.local_rotations, m.local_positions, ts, degree=degree)
        rot, _ = interpolate_poses(t, m.local_rotations, m.local_positions, ts, degree=degree)
        for x in (pos[:, 1], rot.reshape(5, -1)):
            left, right = (x[2] - x[1]) / eps, (x[3] - x[2]) / eps
            scale = np.abs(left).max() + 1e-9
            assert np.abs(right - left).max() < 1e-2 * scale  # C1: one-sided velocities agree
            acc_l, acc_r = (x[2] - 2 * x[1] + x[0]) / eps ** 2, (x[4] - 2 * x[3] + x[2]) / eps ** 2
            assert np.abs(acc_r - acc_l).max() < 0.05 * (np.abs(acc_l).max() + 1.0)  # and C2
    # the old lerp has a velocity kink at every known pose
    x = _lerp_slerp(m, t[17] + eps * np.array([-1, 0, 1])).local_positions[:, 1]
    assert np.abs((x[2] - x[1]) - (x[1] - x[0])).max() / eps > 1.0


def test_uneven_times_and_holding_outside():
    m = analytic(30, 1.0)
    t = np.sort(np.random.default_rng(1).choice(np.arange(m.num_frames), 12, replace=False)) / 30
    keep = np.round(t * 30).astype(int)
    rot, pos = interpolate_poses(t, m.local_rotations[keep], m.local_positions[keep], [t[0] - 1, t[3], t[-1] + 1])
    assert np.array_equal(rot[1], m.local_rotations[keep[3]])
    assert np.allclose(pos[0], m.local_positions[keep[0]]) and np.allclose(pos[2], m.local_positions[keep[-1]])
    with pytest.raises(ValueError):
        interpolate_poses(t[::-1], m.local_rotations[keep], m.local_positions[keep], [0.1])
    one = interpolate_poses(t[:1], m.local_rotations[:1], m.local_positions[:1], [0.0, 0.5])
    assert np.array_equal(one[0][1], m.local_rotations[0])


def test_unit_quaternions_and_sign_continuity():
    m = analytic(15)
    flipped = m.local_rotations.copy()
    flipped[1::2] *= -1  # the same rotations, signs alternating
    a = Motion(m.skeleton, 15, flipped, m.local_positions).resample(30)
    b = m.resample(30)
    assert np.allclose(np.linalg.norm(a.local_rotations, axis=-1), 1)
    assert position_error_cm(a, b) < 1e-6


def _lerp_slerp(m: Motion, times) -> Motion:
    """The resampling kinetween had before: slerp and lerp between the surrounding frames."""
    f = np.clip(np.asarray(times) * m.fps, 0, m.num_frames - 1)
    i0 = np.floor(f).astype(int)
    i1 = np.minimum(i0 + 1, m.num_frames - 1)
    w = f - i0
    J = m.skeleton.num_joints
    rot = quat_slerp(m.local_rotations[i0], m.local_rotations[i1], np.repeat(w[:, None], J, axis=1))
    pos = m.local_positions[i0] * (1 - w[:, None, None]) + m.local_positions[i1] * w[:, None, None]
    return Motion(m.skeleton, m.fps, np.ascontiguousarray(rot), pos)


@pytest.mark.parametrize("degree", [3, 5])
def test_few_key_poses_use_the_splines_weights_with_the_splines_values(degree):
    """Through at most 64 poses the spline is applied as cached weights (data.motion._spline_weights): the values
    must be scipy's own spline through the same poses, at uneven key times, new times outside the keys included."""
    from scipy.interpolate import CubicSpline, make_interp_spline

    rng = np.random.default_rng(3)
    times = np.sort(rng.choice(np.arange(200), 12, replace=False)) / 15.0
    pos = rng.normal(size=(12, 5, 3))
    rot = rng.normal(size=(12, 5, 4))
    rot /= np.linalg.norm(rot, axis=-1, keepdims=True)
    for i in range(1, len(rot)):  # already continuous along time, as interpolate_poses makes them
        rot[i] *= np.where(np.sum(rot[i] * rot[i - 1], axis=-1, keepdims=True) < 0, -1.0, 1.0)
    new = np.linspace(times[0] - 0.2, times[-1] + 0.2, 90)
    clipped = np.clip(new, times[0], times[-1])
    spline = CubicSpline(times, pos, axis=0) if degree == 3 else make_interp_spline(times, pos, k=5, axis=0)
    got_rot, got_pos = interpolate_poses(times, rot, pos, new, degree=degree)
    assert np.abs(got_pos - spline(clipped)).max() < 1e-12
    q = (CubicSpline(times, rot, axis=0) if degree == 3 else make_interp_spline(times, rot, k=5, axis=0))(clipped)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    assert np.abs(np.abs(np.sum(got_rot * q, axis=-1)) - 1).max() < 1e-12  # the same rotations (sign aside)
    again = interpolate_poses(times, rot, pos + 1.0, new, degree=degree)[1]  # the cached weights, other values
    assert np.abs(again - (spline(clipped) + 1.0)).max() < 1e-12
