"""The one canonicalisation every scored method goes through (LaFAN1 style), and the global poses it scores.

Every method (zero-velocity, interpolation, the model) hands over un-normalised canonical feature windows
(B, T, F). ``canonicalize`` re-centres each window on a reference frame — by LaFAN1's convention the last
context frame: the trajectory joint's ground-plane position goes to the origin and the character faces +Z — and
returns the global joint positions and global quaternions of the whole skeleton. The reference transform is
computed once, from the truth (whose reference frame is a key pose every method is given), and applied to
every method's output, so that no method is scored in a frame of its own making.

Joints outside the trajectory joint's subtree (a static ``joint_Root`` above ``Hips``) never move: they keep
their rest transform, are identical in every method and in the truth, and are left out of the averaged metrics
through ``ScoredMotion.moving`` (they would only dilute means; in L2Q/L2P norms they add zeros anyway).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from kinetween.data.dataset import canonicalize_window, iterate_windows
from kinetween.data.features import FeatureLayout, ReferenceFrame, body_subtree, reference_frame, reframe
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.rotations import quat_to_rotmat, rot6d_to_rotmat, rotmat_to_quat

__all__ = ["ScoredMotion", "ReferenceFrame", "reference_frame", "global_poses", "canonicalize",
           "remove_quat_discontinuities", "position_stats"]


@dataclass(frozen=True)
class ScoredMotion:
    """positions (B, T, J, 3) float64 in data units; quats (B, T, J, 4) XYZW, continuous along time; moving:
    indices of the joints that can move (the trajectory joint's subtree), in skeleton order."""

    positions: np.ndarray
    quats: np.ndarray
    moving: tuple[int, ...]

    def frames(self, index) -> "ScoredMotion":
        """The same motion restricted to frames ``index`` (a slice or index array)."""
        return ScoredMotion(self.positions[:, index], self.quats[:, index], self.moving)

    @property
    def body_positions(self) -> np.ndarray:
        """(B, T, Jm, 3) positions of the moving joints only."""
        return self.positions[:, :, list(self.moving)]


def global_poses(features: torch.Tensor, layout: FeatureLayout, skeleton) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., T, F) un-normalised features -> global rotmats (..., T, J, 3, 3), positions (..., T, J, 3), float64.

    Batched FK over the full skeleton: the trajectory joint's global transform comes from the features, the
    other feature joints' local rotations from their 6D, the rest of the subtree from ``layout.static_rotations``;
    joints outside the subtree keep their static rest transform.
    """
    x = features.double()
    lead = x.shape[:-1]
    parents = skeleton.parents
    traj = layout.trajectory_joint
    feat_rot = rot6d_to_rotmat(x[..., 3:].reshape(*lead, len(layout.feature_joints), 6))  # (..., Jf, 3, 3)
    slot = {j: k for k, j in enumerate(layout.feature_joints)}
    static_local = torch.as_tensor(quat_to_rotmat(layout.static_rotations), dtype=torch.float64)  # (J, 3, 3)
    offsets = torch.as_tensor(layout.local_positions, dtype=torch.float64)  # (J, 3)
    rest_rot, rest_pos = forward_kinematics(static_local, offsets, parents)  # static rest pose (J, 3, 3), (J, 3)
    inside = set(body_subtree(parents, traj))
    rots, poss = [], []
    for j, p in enumerate(parents):
        if j == traj:
            rots.append(feat_rot[..., 0, :, :])
            poss.append(x[..., :3])
        elif j in inside:
            local = feat_rot[..., slot[j], :, :] if j in slot else static_local[j].expand(*lead, 3, 3)
            rots.append(rots[p] @ local)
            poss.append(poss[p] + (rots[p] @ offsets[j, :, None])[..., 0])
        else:
            rots.append(rest_rot[j].expand(*lead, 3, 3))
            poss.append(rest_pos[j].expand(*lead, 3))
    return torch.stack(rots, dim=-3), torch.stack(poss, dim=-2)


def remove_quat_discontinuities(q: np.ndarray) -> np.ndarray:
    """(B, T, J, 4) -> same: flip q[t] where needed so that dot(q[t], q[t-1]) >= 0 along time (LaFAN1)."""
    out = q.copy()
    # Sequential by nature (each flip depends on the corrected previous frame); T is small.
    for t in range(1, q.shape[1]):
        flip = np.sum(out[:, t] * out[:, t - 1], axis=-1, keepdims=True) < 0
        out[:, t] = np.where(flip, -out[:, t], out[:, t])
    return out


def canonicalize(features: torch.Tensor, layout: FeatureLayout, skeleton, reference_index: int | None = None,
                 frame: ReferenceFrame | None = None) -> ScoredMotion:
    """(B, T, F) un-normalised canonical features -> ScoredMotion re-centred on the reference frame.

    Give ``frame`` (from ``reference_frame`` of the truth) to score several methods in the same frame, or
    ``reference_index`` to take it from ``features`` themselves.
    """
    if frame is None:
        if reference_index is None:
            raise ValueError("canonicalize: give reference_index or frame")
        frame = reference_frame(features, layout, skeleton.parents, reference_index)
    x = reframe(features.double(), frame.yaw, frame.origin)
    rotmats, positions = global_poses(x, layout, skeleton)
    quats = remove_quat_discontinuities(rotmat_to_quat(rotmats).numpy())
    moving = tuple(body_subtree(skeleton.parents, layout.trajectory_joint))
    return ScoredMotion(positions.numpy(), quats, moving)


def position_stats(dataset, split: str, reference_index: int, max_windows: int | None = None):
    """-> (J, 3) mean and std of the global positions of a prepared dataset's ``split`` windows (every k-th, to
    at most ``max_windows``), re-centred on ``reference_index`` as the scored windows are: LaFAN1's z-scoring for
    L2P. Static joints get std 1e-3 (they score 0 anyway)."""
    n = len(dataset.windows(split))
    step = max(1, int(np.ceil(n / max_windows))) if max_windows else 1
    total, total_sq, count, k = 0.0, 0.0, 0, 0
    for b in iterate_windows(dataset, split, batch_size=64):
        keep = (np.arange(k, k + len(b.lengths)) % step) == 0
        k += len(b.lengths)
        if not keep.any():
            continue
        keep_t = torch.from_numpy(keep)
        x = canonicalize_window(b.features[keep_t].double(), b.yaw[keep_t].double(), 0)
        ref = torch.clamp(b.lengths[keep_t] - 1, max=reference_index)
        scored = canonicalize(x, dataset.layout, dataset.skeleton, reference_index=ref)
        p = scored.positions[(~b.pad_mask[keep_t]).numpy()]  # (frames, J, 3) without padding
        total, total_sq, count = total + p.sum(0), total_sq + (p * p).sum(0), count + len(p)
    mean = total / count
    return mean, np.maximum(np.sqrt(np.maximum(total_sq / count - mean * mean, 0.0)), 1e-3)
