"""Pose features as the paper defines them, and the canonical frame they are expressed in.

A frame's features are F = 3 + 6 * J_f numbers: the position of the trajectory joint (the joint that carries
the root motion, found from the data) followed by the 6D rotation of each feature joint. The trajectory joint's
position and rotation are *global*, in a canonical frame; the other joints' rotations are local. Joints whose
rotation never changes in the data (a static ``joint_Root``, say) are left out and restored from the
``FeatureLayout`` when writing back.

Canonical frame (``CanonicalFrame``): relative to a reference frame chosen by the caller (at inference, the first
key pose; in training, the first key frame of the window), the trajectory joint's ground-plane position is moved to
the origin and the character is turned to face +Z. One frame type and one set of functions serve training,
sampling, stitching and evaluation: ``canonical_frame`` (of a Motion), ``reference_frame`` (of features, batched),
``to_frame`` / ``from_frame`` (express features in a frame and back) and ``canonicalize_window`` (a stored world
window in the canonical frame of one of its frames).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion
from kinetween.data.rotations import (quat_fix_sign_flips, quat_to_rotmat, rot6d_to_rotmat, rotmat_to_quat,
                                      rotmat_to_rot6d, wrap_angle)
from kinetween.errors import DatasetError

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
        q = quat_fix_sign_flips(m.local_rotations, dim=0)  # q and -q are one rotation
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


# --------------------------------------------------------------------------------------- canonical frames

@dataclass(frozen=True)
class CanonicalFrame:
    """The transform from world to canonical coordinates: p_c = R(-yaw) (p - origin), G_c = R(-yaw) G, with R(a)
    the rotation by ``a`` radians about +Y.

    ``yaw``: the reference facing, a scalar or (...,) radians; ``origin``: (3,) or (..., 3), with a zero up
    component. numpy or torch. A batched frame applies one frame per leading element of the features.
    """

    yaw: Any
    origin: Any


WORLD = CanonicalFrame(0.0, np.zeros(3))  # the identity: world coordinates


def canonical_frame(motion: Motion, layout: FeatureLayout, index: int = 0) -> CanonicalFrame:
    """The canonical frame of frame ``index`` of a Motion (float yaw, (3,) numpy origin)."""
    rot, pos, g_pos = _trajectory_globals(motion.slice(index, index + 1), layout)
    origin = pos[0].copy()
    origin[UP_AXIS] = 0.0
    return CanonicalFrame(float(facing_yaw(g_pos, rot, layout)[0]), origin)


def reference_frame(features, layout: FeatureLayout | None, parents, index, yaw=None) -> CanonicalFrame:
    """The canonical frame of frame ``index`` of (..., T, F) features, one per window: the trajectory joint's
    ground-plane position there is the origin, its facing the yaw. numpy or torch, same type out.

    ``index``: an int or a (...,) array/tensor, one frame per window. ``yaw`` (..., T): the stored facing (the
    dataset's); None measures it from the features (``features_facing``, needs ``layout`` and ``parents``), in
    float64. With a stored yaw the frame keeps the inputs' dtype.
    """
    ref = _at_frame(features, index)  # (..., F)
    if yaw is not None:
        ref_yaw = _at_frame(yaw[..., None], index)[..., 0]
    elif isinstance(ref, torch.Tensor):
        ref = ref.double()
        ref_yaw = features_facing(ref, layout, parents)
    else:
        ref = np.asarray(ref, dtype=np.float64)
        ref_yaw = features_facing(torch.from_numpy(ref), layout, parents).numpy()
    origin = ref[..., :3].clone() if isinstance(ref, torch.Tensor) else ref[..., :3].copy()
    origin[..., UP_AXIS] = 0.0
    return CanonicalFrame(ref_yaw, origin)


def to_frame(features, frame: CanonicalFrame):
    """(..., T, F) features -> the same motions expressed in ``frame``: p' = R(-yaw) (p - origin), G' = R(-yaw) G.
    Only the trajectory joint's position and rotation (the first 3 + 6 numbers) change. numpy or torch."""
    yaw, origin = _frame_like(frame, features)
    moved = _cat(features, [features[..., :3] - origin[..., None, :], features[..., 3:]])
    return turn_about_up(moved, -yaw[..., None])


def from_frame(features, frame: CanonicalFrame):
    """Inverse of ``to_frame``: (..., T, F) features in ``frame`` -> in the coordinates ``frame`` is given in."""
    yaw, origin = _frame_like(frame, features)
    out = turn_about_up(features, yaw[..., None])
    return _cat(out, [out[..., :3] + origin[..., None, :], out[..., 3:]])


def canonicalize_window(features_world, yaw, reference_index, layout: FeatureLayout | None = None):
    """(..., T, F) world features -> (..., T, F) in the canonical frame of frame ``reference_index``.

    ``yaw`` (..., T) is the stored facing yaw; ``reference_index`` an int or a (...,) array/tensor of per-window
    indices. Equals ``motion_to_features(m, layout, canonical_frame(m, layout, r))``: the reference frame's
    trajectory position goes to the ground-plane origin and its facing to +Z. numpy or torch, same type out.
    """
    if layout is not None and features_world.shape[-1] != layout.feature_dim:
        raise DatasetError(f"canonicalize_window: {features_world.shape[-1]} features, layout has {layout.feature_dim}")
    return to_frame(features_world, reference_frame(features_world, layout, None, reference_index, yaw=yaw))


def rotate_about_up(features, yaw, angle):
    """(..., T, F) world features and (..., T) facing yaw, turned by ``angle`` radians (broadcastable to (..., T))
    about the vertical axis through the origin. Only the trajectory joint's position and rotation change; the
    facing yaw shifts by ``angle`` (wrapped to [-pi, pi)). numpy or torch in, same type out."""
    angle = _as(angle, features)
    new_yaw = wrap_angle(yaw + angle)
    return turn_about_up(features, angle), new_yaw


def turn_about_up(features, angle, position: bool = True):
    """(..., T, F) features with the trajectory joint turned by ``angle`` (broadcastable to (..., T)) radians about
    +Y through the origin (``rotations.yaw_to_rotmat``): its position (unless ``position`` is False: then the
    body turns about the joint) and its global rotation. numpy or torch in, same type out."""
    angle = _as(angle, features)
    cos, sin = (torch.cos, torch.sin) if isinstance(features, torch.Tensor) else (np.cos, np.sin)
    c, s = cos(angle)[..., None], sin(angle)[..., None]
    x, y, z = features[..., 0:1], features[..., 1:2], features[..., 2:3]
    if position:
        x, z = c * x + s * z, c * z - s * x
    # 6D = rows x, y, z of the first two matrix columns; a yaw rotation mixes the x and z rows.
    rx, ry, rz = features[..., 3:5], features[..., 5:7], features[..., 7:9]
    return _cat(features, [x, y, z, c * rx + s * rz, ry, c * rz - s * rx, features[..., 9:]])


def _frame_like(frame: CanonicalFrame, x):
    return _as(frame.yaw, x), _as(frame.origin, x)


def _as(a, x):
    """``a`` as the array type, dtype and device of ``x``."""
    if isinstance(x, torch.Tensor):
        return torch.as_tensor(a, dtype=x.dtype, device=x.device)
    return np.asarray(a, dtype=x.dtype)


def _cat(x, parts):
    return torch.cat(parts, dim=-1) if isinstance(x, torch.Tensor) else np.concatenate(parts, axis=-1)


def _at_frame(x, index):
    """x (..., T, C) at frame ``index`` (an int, or one index per leading element) -> (..., C)."""
    if isinstance(index, (int, np.integer)):
        return x[..., index, :]
    lead = x.shape[:-2]
    if isinstance(x, torch.Tensor):
        idx = torch.as_tensor(index, dtype=torch.long, device=x.device).expand(lead)
        return torch.gather(x, -2, idx[..., None, None].expand(*lead, 1, x.shape[-1]))[..., 0, :]
    idx = np.broadcast_to(np.asarray(index, dtype=np.int64), lead)
    return np.take_along_axis(x, idx[..., None, None], axis=-2)[..., 0, :]


# --------------------------------------------------------------------------------------- features

def motion_to_features(motion: Motion, layout: FeatureLayout, frame: CanonicalFrame | None = None) -> np.ndarray:
    """(T, F) float32 features of a motion in ``frame`` (default: canonical at frame 0)."""
    frame = frame or canonical_frame(motion, layout, 0)
    rot, pos, _ = _trajectory_globals(motion, layout)
    rotmats = quat_to_rotmat(motion.local_rotations[:, list(layout.feature_joints)])  # (T, Jf, 3, 3)
    rotmats[:, 0] = rot
    world = np.concatenate([pos, rotmat_to_rot6d(rotmats).reshape(len(pos), -1)], axis=1)
    return to_frame(world, frame).astype(np.float32)


def features_to_motion(features: np.ndarray, layout: FeatureLayout, skeleton, fps: float,
                       frame: CanonicalFrame | None = None) -> Motion:
    """Inverse of ``motion_to_features``: a full Motion on ``skeleton`` in world coordinates (``features`` are in
    ``frame``, default ``WORLD``)."""
    features = from_frame(np.asarray(features, dtype=np.float64), frame or WORLD)
    T, J = len(features), skeleton.num_joints
    rotmats = rot6d_to_rotmat(features[:, 3:].reshape(T, -1, 6))
    local_rot = np.broadcast_to(layout.static_rotations, (T, J, 4)).copy()
    local_pos = np.broadcast_to(layout.local_positions, (T, J, 3)).copy()
    traj = layout.trajectory_joint
    # The trajectory joint's global transform -> local, through its (static) parent chain.
    parent = skeleton.parents[traj]
    g_rot, g_pos = rotmats[:, 0], features[:, :3]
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


def subtree_present(present, parents, root: int):
    """(B, J) joint presence (numpy bool, or a torch tensor of weights) -> the same for the joints whose positions
    are real: below ``root`` (the trajectory joint) a joint counts only as much as its least present ancestor up to
    ``root`` (a neutral inner joint moves its subtree); ``root`` and the joints outside its subtree keep their own."""
    out = present.clone() if isinstance(present, torch.Tensor) else np.array(present, copy=True)
    minimum = torch.minimum if isinstance(out, torch.Tensor) else np.minimum
    for j in body_subtree(parents, root):  # parents precede children
        if j != root:
            out[:, j] = minimum(out[:, j], out[:, parents[j]])
    return out


def features_to_globals(features: torch.Tensor, layout: FeatureLayout, parents) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., T, F) un-normalised features -> global rotmats (..., T, Jb, 3, 3) and positions (..., T, Jb, 3) of
    the trajectory joint's subtree (``body_subtree`` order), in the features' frame, by ``forward_kinematics``.

    Differentiable. The trajectory joint's global transform comes from the features, the other feature joints'
    local rotations from their 6D; subtree joints outside the features take their static rotation.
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
    return forward_kinematics(rots, offs, sub_parents)


def features_to_positions(features: torch.Tensor, layout: FeatureLayout, parents) -> torch.Tensor:
    """(..., T, F) un-normalised features -> (..., T, Jb, 3) canonical positions of the trajectory joint's subtree.

    Differentiable; used by the training losses. Joints outside the features take their static rotation.
    """
    return features_to_globals(features, layout, parents)[1]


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
