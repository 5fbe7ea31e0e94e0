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

from kinetween.data.dataset import iterate_windows
from kinetween.data.features import (CanonicalFrame, FeatureLayout, body_subtree, canonicalize_window,
                                     features_to_globals, reference_frame, to_frame)
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.rotations import quat_fix_sign_flips, quat_to_rotmat, rotmat_to_quat

# reference_frame lives in data.features; it stays importable from here for evaluation/evaluator.py.
__all__ = ["ScoredMotion", "global_poses", "canonicalize", "position_stats"]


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

    The trajectory joint's subtree by ``features_to_globals`` (``forward_kinematics`` from the trajectory joint's
    global transform in the features); joints outside the subtree keep their static rest transform.
    """
    x = features.double()
    lead, parents = x.shape[:-1], skeleton.parents
    J = len(parents)
    sub = body_subtree(parents, layout.trajectory_joint)
    body_rot, body_pos = features_to_globals(x, layout, parents)
    static_local = torch.as_tensor(quat_to_rotmat(layout.static_rotations), dtype=torch.float64)  # (J, 3, 3)
    offsets = torch.as_tensor(layout.local_positions, dtype=torch.float64)  # (J, 3)
    rest_rot, rest_pos = forward_kinematics(static_local, offsets, parents)  # static rest pose (J, 3, 3), (J, 3)
    rots = rest_rot.expand(*lead, J, 3, 3).clone()
    poss = rest_pos.expand(*lead, J, 3).clone()
    rots[..., sub, :, :] = body_rot
    poss[..., sub, :] = body_pos
    return rots, poss


def canonicalize(features: torch.Tensor, layout: FeatureLayout, skeleton, reference_index: int | None = None,
                 frame: CanonicalFrame | None = None) -> ScoredMotion:
    """(B, T, F) un-normalised canonical features -> ScoredMotion re-centred on the reference frame.

    Give ``frame`` (from ``reference_frame`` of the truth) to score several methods in the same frame, or
    ``reference_index`` to take it from ``features`` themselves.
    """
    if frame is None:
        if reference_index is None:
            raise ValueError("canonicalize: give reference_index or frame")
        frame = reference_frame(features, layout, skeleton.parents, reference_index)
    x = to_frame(features.double(), frame)
    rotmats, positions = global_poses(x, layout, skeleton)
    quats = quat_fix_sign_flips(rotmat_to_quat(rotmats), dim=-3).numpy()  # continuous along time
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
