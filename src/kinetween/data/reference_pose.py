"""Geometry of reference poses for retargeting (``retarget.py``): bone frames, the shortest turn between two
directions, a skeleton's up axis and body frames, the T-pose directions limbs are swung onto, fractions of
rotations."""

from __future__ import annotations

import numpy as np

from kinetween.data.kinematics import forward_kinematics
from kinetween.data.rotations import quat_to_rotmat, rotmat_to_quat


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of float64 3-vectors (or stacks of them, (..., 3), broadcast), the same products and differences
    without its axis handling (ten times faster on one pair: the plan makes dozens; two to three times on the
    frames of a few key poses); anything else goes to ``np.cross``."""
    if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype == np.float64
            and a.shape[-1:] == b.shape[-1:] == (3,)):
        return np.cross(a, b)
    if a.shape == b.shape == (3,):
        return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        out[..., i] = a[..., j] * b[..., k] - a[..., k] * b[..., j]
    return out


def bone_frame(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """(3, 3) orthonormal columns: the primary direction, the secondary made perpendicular to it, their cross."""
    p = primary / max(np.linalg.norm(primary), 1e-12)
    s = secondary - p * (p @ secondary)
    if np.linalg.norm(s) < 1e-6 * max(np.linalg.norm(secondary), 1e-12):
        s = np.eye(3)[int(np.argmin(np.abs(p)))]
        s = s - p * (p @ s)
    s /= np.linalg.norm(s)
    return np.stack([p, s, cross(p, s)], axis=1)


def snap_to_axis(v: np.ndarray, exclude: int | None = None) -> np.ndarray:
    """The world axis (+-X, Y or Z) nearest ``v``, never axis ``exclude``."""
    a = np.abs(v).astype(float)
    if exclude is not None:
        a[exclude] = -1
    k = int(np.argmax(a))
    out = np.zeros(3)
    out[k] = np.sign(v[k]) or 1.0
    return out


def char_frame(pos: np.ndarray, bottom: int, top: int, left_joint: int, right_joint: int):
    """(left, forward) of a pose from joint positions: left from the right joint to the left one, made
    perpendicular to bottom -> top (up); forward = left x up (X left, Y up, Z forward is right-handed)."""
    up = pos[top] - pos[bottom]
    up = up / max(np.linalg.norm(up), 1e-12)
    left = pos[left_joint] - pos[right_joint]
    left = left - up * (left @ up)
    left /= max(np.linalg.norm(left), 1e-12)
    return left, cross(left, up)


def body_frames(P: np.ndarray, joint, shoulder: str) -> dict:
    """The lower (hips, legs) and upper (chest, arms) body frames of a pose: {"lower"|"upper": (left, fwd)}.
    Two, because a rest pose may twist between them (the training skeleton's rest has its shoulders a quarter
    turn from its hips). The upper one is from the collars' roots (``shoulder`` "Shoulder"), or from the upper
    arms' tops ("UpperArm") where the collars start together on the spine (CMU's)."""
    return {"lower": char_frame(P, joint("Hips"), joint("Head"), joint("UpperLeg_L"), joint("UpperLeg_R")),
            "upper": char_frame(P, joint("Hips"), joint("Head"), joint(f"{shoulder}_L"), joint(f"{shoulder}_R"))}


def t_pose_direction(name: str, standing: np.ndarray, up: np.ndarray, left: np.ndarray) -> np.ndarray:
    """Where a limb bone points in the common reference (a T-pose): arms and collars out to the side, legs
    straight down, the feet as the body's standing pose has them."""
    if "Arm" in name or "Shoulder" in name:
        return left if name.endswith("_L") else -left
    if "Leg" in name:
        return -up
    return standing / np.linalg.norm(standing)


def turn_onto(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation taking unit vector ``a`` onto unit vector ``b`` about their common perpendicular (a half
    turn about a perpendicular axis when they are opposite)."""
    v, c = cross(a, b), float(a @ b)
    if c < -1 + 1e-9:
        axis = np.eye(3)[int(np.argmin(np.abs(a)))]
        axis = axis - a * (a @ axis)
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1 + c)


def world_up(skeleton, P, hips, head, thigh, knee, frames) -> np.ndarray:
    """The rig's up axis (a world axis): hips -> head in the reference pose when that pose stands (the thigh
    points away from the head), else the median over the frames of ``frames`` (a rest pose such as the training
    skeleton's, with every bone along X, says nothing about the world)."""
    spine, thigh_dir = P[head] - P[hips], P[knee] - P[thigh]
    cos = spine @ thigh_dir / max(np.linalg.norm(spine) * np.linalg.norm(thigh_dir), 1e-12)
    if cos < -0.5 or frames is None:
        return snap_to_axis(spine)
    _, Pm = forward_kinematics(frames.local_rotations, frames.local_positions, skeleton.parents)
    return snap_to_axis(np.median(Pm[:, head] - Pm[:, hips], axis=0))


def leg_length(pos, thigh_l, knee_l, foot_l, thigh_r, knee_r, foot_r) -> float:
    return 0.5 * sum(np.linalg.norm(pos[k] - pos[t]) + np.linalg.norm(pos[f] - pos[k])
                     for t, k, f in ((thigh_l, knee_l, foot_l), (thigh_r, knee_r, foot_r)))


def rotmat_power(R: np.ndarray, f: float) -> np.ndarray:
    """(..., 3, 3) -> the rotation by the fraction ``f`` of each one's angle about the same axis."""
    q = np.asarray(rotmat_to_quat(R))  # w >= 0: the shorter way
    s = np.linalg.norm(q[..., :3], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., 3:])
    axis = np.where(s > 1e-12, q[..., :3] / np.maximum(s, 1e-12), 0.0)
    half = 0.5 * f * angle
    return quat_to_rotmat(np.concatenate([axis * np.sin(half), np.cos(half)], axis=-1))


def about_axis(axis: np.ndarray, angle) -> np.ndarray:
    """(3, 3) the rotation by ``angle`` radians about the unit ``axis``; (..., 3, 3) for an array of angles."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    if np.ndim(angle) == 0:
        return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def hinge_twist(bend_normal: np.ndarray, bone: np.ndarray, normal: np.ndarray) -> float | None:
    """The turn (radians) about ``bone`` that gives a limb's bend the body's ``normal``, or None when the bends
    disagree (or the normal is along the bone).

    ``bend_normal`` (3,): the mean, over the motion's frames bent enough to tell (``bent_frames``), of the unit
    normal of the bend, (mid - upper) x (end - mid) normalised, in the upper joint's frame (its bone, ``bone``, in
    its own frame). A rig's bone axes say nothing about which way its elbows and knees bend, so the reference pose
    can leave a limb's frame turned about the bone: the positions stay right, but the elbow's rotation is then
    about an axis the training body never bends about (up to 10 std off the training data's rotation features on
    the CMU and ReActIdle rigs). The bend plane of the real motion fixes it: ``bend_normal`` is turned onto
    ``normal``. Twisting the limb's frame by the result R (frame @ R) leaves every position unchanged."""
    u = bone / np.linalg.norm(bone)
    n = bend_normal
    if np.linalg.norm(n - (n @ u) * u) < 0.3 or np.linalg.norm(normal - (normal @ u) * u) < 1e-6:
        return None  # bends that disagree, or a normal along the bone
    return signed_angle(u, normal, n)


def bent_frames(p_upper, p_mid, p_end, min_bend_deg: float = 20.0) -> np.ndarray:
    """(T,) bool: the frames where a limb (its three joints' positions, (T, 3) each) bends by more than
    ``min_bend_deg``."""
    a, b = p_mid - p_upper, p_end - p_mid
    cos = (a * b).sum(-1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-12)
    return cos < np.cos(np.radians(min_bend_deg))


def signed_angle(axis: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The angle (radians) of the turn about the unit ``axis`` that takes ``a`` to ``b``, both seen across the axis
    (their parts along it left out)."""
    a_p, b_p = a - (a @ axis) * axis, b - (b @ axis) * axis
    return float(np.arctan2(axis @ cross(a_p, b_p), a_p @ b_p))
