"""Pose features as the paper defines them, and the canonical frame they are expressed in.

A frame's features are F = 3 + 6 * J_f numbers: the position of the trajectory joint (the joint that carries
the root motion, found from the data) followed by the 6D rotation of each feature joint. The trajectory joint's
position and rotation are *global*, in a canonical frame; the other joints' rotations are local. Joints whose
rotation never changes in the data (a static ``joint_Root``, say) are left out and restored from the
``FeatureLayout`` when writing back.

Canonical frame: relative to a reference frame chosen by the caller (at inference, the first key pose), the
trajectory joint's ground-plane position is moved to the origin and the character is turned to face +Z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion
from kinetween.data.rotations import (quat_to_rotmat, rot6d_to_rotmat, rotmat_to_quat, rotmat_to_rot6d)

UP_AXIS = 1  # BVH is Y-up


@dataclass(frozen=True)
class FeatureLayout:
    """What features mean for one skeleton; saved with datasets and checkpoints."""

    trajectory_joint: int
    feature_joints: tuple[int, ...]  # trajectory joint first
    static_rotations: np.ndarray  # (J, 4) used for joints outside the features
    local_positions: np.ndarray  # (J, 3) translations of non-trajectory joints
    hip_joints: tuple[int, int] | None  # (left, right) used for facing; None -> trajectory joint's +Z

    @property
    def feature_dim(self) -> int:
        return 3 + 6 * len(self.feature_joints)

    def to_json(self) -> dict:
        return {"trajectory_joint": self.trajectory_joint, "feature_joints": list(self.feature_joints),
                "static_rotations": self.static_rotations.tolist(), "local_positions": self.local_positions.tolist(),
                "hip_joints": list(self.hip_joints) if self.hip_joints else None}

    @staticmethod
    def from_json(d: dict) -> "FeatureLayout":
        return FeatureLayout(int(d["trajectory_joint"]), tuple(d["feature_joints"]),
                             np.asarray(d["static_rotations"], dtype=np.float64),
                             np.asarray(d["local_positions"], dtype=np.float64),
                             tuple(d["hip_joints"]) if d.get("hip_joints") else None)


def find_hip_joints(names) -> tuple[int, int] | None:
    """(left, right) upper-leg joints by name, or None. Handles _L/_R, Left/Right and L/R prefixes."""
    lowered = [n.lower() for n in names]
    for stem in ("upperleg", "upleg", "thigh", "hip", "femur"):
        left = [i for i, n in enumerate(lowered) if stem in n and _side(n) == "l"]
        right = [i for i, n in enumerate(lowered) if stem in n and _side(n) == "r"]
        if left and right:
            return left[0], right[0]
    return None


def _side(name: str) -> str | None:
    if name.startswith("left") or name.endswith("_l") or name.startswith("l_") or name.endswith(".l") or "left" in name:
        return "l"
    if name.startswith("right") or name.endswith("_r") or name.startswith("r_") or name.endswith(".r") or "right" in name:
        return "r"
    return None


def make_layout(motions: list[Motion], rotation_tol: float = 1e-5) -> FeatureLayout:
    """Decide which joints the features carry from a set of clips of one skeleton."""
    first = motions[0]
    traj = first.trajectory_joint()
    spread = np.zeros(first.skeleton.num_joints)
    for m in motions:
        q = m.local_rotations * np.sign(m.local_rotations[..., 3:4] + 1e-12)
        spread = np.maximum(spread, np.ptp(q, axis=0).max(axis=1))
    moving = [j for j in range(first.skeleton.num_joints) if j != traj and spread[j] > rotation_tol]
    return FeatureLayout(traj, (traj, *moving), first.local_rotations[0].copy(),
                         np.mean([m.local_positions.mean(axis=0) for m in motions], axis=0),
                         find_hip_joints(first.skeleton.names))


def _trajectory_globals(motion: Motion, layout: FeatureLayout):
    """(T, 3, 3) global rotation and (T, 3) global position of the trajectory joint."""
    g_rot, g_pos = forward_kinematics(motion.local_rotations, motion.local_positions, motion.skeleton.parents)
    return g_rot[:, layout.trajectory_joint], g_pos[:, layout.trajectory_joint], g_pos


def facing_yaw(global_positions: np.ndarray, traj_rotmat: np.ndarray, layout: FeatureLayout) -> np.ndarray:
    """(T,) yaw angle (radians, about +Y, 0 = facing +Z) of the character in each frame."""
    if layout.hip_joints is not None:
        left, right = layout.hip_joints
        forward = np.cross(global_positions[:, left] - global_positions[:, right], [0.0, 1.0, 0.0])
    else:
        forward = traj_rotmat[:, :, 2]
    return np.arctan2(forward[:, 0], forward[:, 2])


def yaw_rotmat(yaw: np.ndarray) -> np.ndarray:
    """(...,) radians -> (..., 3, 3) rotation about +Y."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(np.shape(yaw) + (3, 3))
    R[..., 0, 0], R[..., 0, 2], R[..., 1, 1], R[..., 2, 0], R[..., 2, 2] = c, s, 1.0, -s, c
    return R


@dataclass(frozen=True)
class CanonicalFrame:
    """The transform from world to canonical coordinates: p_c = R (p - origin), with R a yaw rotation."""

    yaw: float
    origin: np.ndarray  # (3,), up component 0

    @property
    def rotmat(self) -> np.ndarray:
        return yaw_rotmat(np.float64(-self.yaw))


def canonical_frame(motion: Motion, layout: FeatureLayout, reference_frame: int = 0) -> CanonicalFrame:
    rot, pos, g_pos = _trajectory_globals(motion.slice(reference_frame, reference_frame + 1), layout)
    origin = pos[0].copy()
    origin[UP_AXIS] = 0.0
    return CanonicalFrame(float(facing_yaw(g_pos, rot, layout)[0]), origin)


def motion_to_features(motion: Motion, layout: FeatureLayout, frame: CanonicalFrame | None = None) -> np.ndarray:
    """(T, F) float32 features of a motion in ``frame`` (default: canonical at frame 0)."""
    frame = frame or canonical_frame(motion, layout, 0)
    rot, pos, _ = _trajectory_globals(motion, layout)
    R = frame.rotmat
    root_pos = (pos - frame.origin) @ R.T
    rotmats = quat_to_rotmat(motion.local_rotations[:, list(layout.feature_joints)])  # (T, Jf, 3, 3)
    rotmats[:, 0] = R @ rot
    return np.concatenate([root_pos, rotmat_to_rot6d(rotmats).reshape(len(pos), -1)], axis=1).astype(np.float32)


def features_to_motion(features: np.ndarray, layout: FeatureLayout, skeleton, fps: float,
                       frame: CanonicalFrame | None = None) -> Motion:
    """Inverse of ``motion_to_features``: a full Motion on ``skeleton`` in world coordinates."""
    features = np.asarray(features, dtype=np.float64)
    T, J = len(features), skeleton.num_joints
    frame = frame or CanonicalFrame(0.0, np.zeros(3))
    R_inv = frame.rotmat.T
    rotmats = rot6d_to_rotmat(features[:, 3:].reshape(T, -1, 6))
    local_rot = np.broadcast_to(layout.static_rotations, (T, J, 4)).copy()
    local_pos = np.broadcast_to(layout.local_positions, (T, J, 3)).copy()
    traj = layout.trajectory_joint
    # The trajectory joint's global transform -> local, through its (static) parent chain.
    parent = skeleton.parents[traj]
    g_rot = R_inv @ rotmats[:, 0]
    g_pos = features[:, :3] @ R_inv.T + frame.origin
    if parent >= 0:
        pr, pp = forward_kinematics(local_rot[:1], local_pos[:1], skeleton.parents)
        p_rot, p_pos = pr[0, parent], pp[0, parent]
        g_rot = p_rot.T @ g_rot
        g_pos = (g_pos - p_pos) @ p_rot
    rotmats[:, 0] = g_rot
    local_rot[:, list(layout.feature_joints)] = rotmat_to_quat(rotmats)
    local_pos[:, traj] = g_pos
    return Motion(skeleton, fps, local_rot, local_pos)


# Hinge joints (knees, elbows) leave some 6D components almost constant (std ~0.001). Dividing by such a std
# would make tiny, invisible differences dominate the feature loss and the noise, so each std is floored:
# 0.05 for rotation components and 1 data unit for the root position.
ROTATION_STD_FLOOR = 0.05
POSITION_STD_FLOOR = 1.0  # in the data's units (1 cm for the shared clips)


def std_floor(feature_dim: int) -> np.ndarray:
    floor = np.full(feature_dim, ROTATION_STD_FLOOR)
    floor[:3] = POSITION_STD_FLOOR
    return floor


@dataclass(frozen=True)
class Normalizer:
    """Per-feature mean and std from the training split."""

    mean: np.ndarray
    std: np.ndarray

    def normalize(self, x):
        return (x - self._like(self.mean, x)) / self._like(self.std, x)

    def denormalize(self, x):
        return x * self._like(self.std, x) + self._like(self.mean, x)

    @staticmethod
    def _like(a, x):
        return torch.as_tensor(a, dtype=x.dtype, device=x.device) if isinstance(x, torch.Tensor) else a

    @staticmethod
    def fit(features: np.ndarray) -> "Normalizer":
        flat = features.reshape(-1, features.shape[-1]).astype(np.float64)
        return Normalizer.from_moments(flat.mean(0), flat.std(0))

    @staticmethod
    def from_moments(mean: np.ndarray, std: np.ndarray) -> "Normalizer":
        return Normalizer(mean.astype(np.float32), np.maximum(std, std_floor(len(std))).astype(np.float32))

    def to_json(self):
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @staticmethod
    def from_json(d):
        return Normalizer(np.asarray(d["mean"], dtype=np.float32), np.asarray(d["std"], dtype=np.float32))


def body_subtree(parents, root: int) -> list[int]:
    """The joints at or below ``root`` (parents precede children, so one pass suffices)."""
    inside = [False] * len(parents)
    inside[root] = True
    for j, p in enumerate(parents):
        if p >= 0 and inside[p]:
            inside[j] = True
    return [j for j in range(len(parents)) if inside[j]]


def features_to_positions(features: torch.Tensor, layout: FeatureLayout, parents) -> torch.Tensor:
    """(..., T, F) un-normalised features -> (..., T, Jb, 3) canonical positions of the trajectory joint's subtree.

    Differentiable; used by the training losses. Joints outside the features take their static rotation.
    """
    sub = body_subtree(parents, layout.trajectory_joint)
    index = {j: i for i, j in enumerate(sub)}
    sub_parents = [-1 if j == layout.trajectory_joint else index[parents[j]] for j in sub]
    lead = features.shape[:-1]
    rot6d = features[..., 3:].reshape(*lead, len(layout.feature_joints), 6)
    feat_rot = rot6d_to_rotmat(rot6d)
    static = torch.as_tensor(quat_to_rotmat(layout.static_rotations), dtype=features.dtype, device=features.device)
    slot = {j: k for k, j in enumerate(layout.feature_joints)}
    rots = torch.stack([feat_rot[..., slot[j], :, :] if j in slot else static[j].expand(*lead, 3, 3) for j in sub],
                       dim=-3)
    offs = torch.as_tensor(layout.local_positions[sub], dtype=features.dtype, device=features.device)
    offs = offs.expand(*lead, len(sub), 3).clone()
    offs = torch.cat([features[..., None, :3], offs[..., 1:, :]], dim=-2)
    return forward_kinematics(rots, offs, sub_parents)[1]


def _ops(x):
    if isinstance(x, torch.Tensor):
        return torch.cos, torch.sin, lambda xs: torch.cat(xs, dim=-1)
    return np.cos, np.sin, lambda xs: np.concatenate(xs, axis=-1)


def rotate_about_up(features, yaw, angle):
    """(..., T, F) world features and (..., T) facing yaw, turned by ``angle`` radians (broadcastable to (..., T))
    about the vertical axis through the origin. Only the trajectory joint's position and rotation change; the
    facing yaw shifts by ``angle`` (wrapped to [-pi, pi)). numpy or torch in, same type out."""
    cos, sin, cat = _ops(features)
    if isinstance(features, torch.Tensor):
        angle = torch.as_tensor(angle, dtype=features.dtype, device=features.device)
    else:
        angle = np.asarray(angle, dtype=features.dtype)
    c, s = cos(angle)[..., None], sin(angle)[..., None]
    x, y, z = features[..., 0:1], features[..., 1:2], features[..., 2:3]
    # 6D = rows x, y, z of the first two matrix columns; a yaw rotation mixes the x and z rows.
    rx, ry, rz = features[..., 3:5], features[..., 5:7], features[..., 7:9]
    out = cat([c * x + s * z, y, c * z - s * x, c * rx + s * rz, ry, c * rz - s * rx, features[..., 9:]])
    new_yaw = (yaw + angle + np.pi) % (2 * np.pi) - np.pi
    return out, new_yaw


def reframe(features, yaw, origin):
    """Express features in another canonical frame: p' = R(-yaw) (p - origin), G' = R(-yaw) G.

    features (..., T, F); yaw (...,) radians; origin (..., 3) with a zero up component. numpy or torch.
    Only the trajectory joint (position and global rotation, the first 3 + 6 numbers) changes.
    """
    cat = _ops(features)[2]
    if isinstance(features, torch.Tensor):
        origin = torch.as_tensor(origin, dtype=features.dtype, device=features.device)
        yaw = torch.as_tensor(yaw, dtype=features.dtype, device=features.device)
    else:
        origin, yaw = np.asarray(origin, dtype=features.dtype), np.asarray(yaw, dtype=features.dtype)
    moved = cat([features[..., :3] - origin[..., None, :], features[..., 3:]])
    return rotate_about_up(moved, np.zeros(()) if not isinstance(features, torch.Tensor) else torch.zeros(()),
                           -yaw[..., None])[0]


@dataclass(frozen=True)
class ReferenceFrame:
    """Per-window canonical frame, batched: yaw (B,) radians of the reference facing, origin (B, 3) with a zero up
    part. ``to_frame`` expresses features in it, ``from_frame`` brings them back."""

    yaw: torch.Tensor
    origin: torch.Tensor


def reference_frame(features: torch.Tensor, layout: FeatureLayout, parents, index) -> ReferenceFrame:
    """(B, T, F) un-normalised features, ``index`` an int or (B,) frame per window -> its ReferenceFrame."""
    B = features.shape[0]
    idx = torch.as_tensor(index, dtype=torch.long).expand(B)
    ref = features[torch.arange(B), idx].double()  # (B, F)
    yaw = features_facing(ref, layout, parents)  # (B,)
    origin = ref[:, :3].clone()
    origin[:, UP_AXIS] = 0.0
    return ReferenceFrame(yaw, origin)


def to_frame(features: torch.Tensor, frame: ReferenceFrame) -> torch.Tensor:
    """(B, T, F) -> the same motions expressed in ``frame`` (one per window)."""
    return reframe(features, frame.yaw.to(features.dtype), frame.origin.to(features.dtype))


def from_frame(features: torch.Tensor, frame: ReferenceFrame) -> torch.Tensor:
    """Inverse of ``to_frame``: undo the rotation, then the translation."""
    origin = frame.origin.to(features.dtype)
    out = reframe(features, -frame.yaw.to(features.dtype), torch.zeros_like(origin))
    return torch.cat([out[..., :3] + origin[:, None, :], out[..., 3:]], dim=-1)


def features_facing(features: torch.Tensor, layout: FeatureLayout, parents) -> torch.Tensor:
    """(..., T, F) un-normalised features -> (..., T) facing yaw, measured as ``facing_yaw`` does."""
    if layout.hip_joints is not None:
        sub = body_subtree(parents, layout.trajectory_joint)
        pos = features_to_positions(features, layout, parents)
        left, right = (sub.index(j) for j in layout.hip_joints)
        across = pos[..., left, :] - pos[..., right, :]
        fwd_x, fwd_z = -across[..., 2], across[..., 0]  # cross(across, +Y)
    else:
        R = rot6d_to_rotmat(features[..., 3:9])
        fwd_x, fwd_z = R[..., 0, 2], R[..., 2, 2]
    return torch.atan2(fwd_x, fwd_z)
