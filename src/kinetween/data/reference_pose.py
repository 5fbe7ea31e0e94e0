"""Geometry of reference poses for retargeting (``retarget.py``): bone frames, the shortest turn between two
directions, a skeleton's up axis and body frames, the T-pose directions limbs are swung onto, fractions of
rotations."""

from __future__ import annotations

import numpy as np

from kinetween.data.kinematics import forward_kinematics
from kinetween.data.rotations import quat_to_rotmat, rotmat_to_quat


def bone_frame(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """(3, 3) orthonormal columns: the primary direction, the secondary made perpendicular to it, their cross."""
    p = primary / max(np.linalg.norm(primary), 1e-12)
    s = secondary - p * (p @ secondary)
    if np.linalg.norm(s) < 1e-6 * max(np.linalg.norm(secondary), 1e-12):
        s = np.eye(3)[int(np.argmin(np.abs(p)))]
        s = s - p * (p @ s)
    s /= np.linalg.norm(s)
    return np.stack([p, s, np.cross(p, s)], axis=1)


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
    return left, np.cross(left, up)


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
    v, c = np.cross(a, b), float(a @ b)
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
