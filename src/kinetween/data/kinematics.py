"""Forward kinematics on numpy arrays or torch tensors (batched, differentiable, autocast-safe)."""

from __future__ import annotations

import numpy as np

from kinetween.data.rotations import is_tensor, quat_to_rotmat


def forward_kinematics(local_rotations, local_positions, parents, joints=None):
    """Global joint rotations and positions.

    local_rotations: (..., J, 4) XYZW quaternions or (..., J, 3, 3) matrices; local_positions: (..., J, 3),
    each joint's translation in its parent's frame. Returns (global_rotmats (..., J, 3, 3),
    global_positions (..., J, 3)), numpy in -> numpy out, torch in -> torch out. ``joints`` (numpy only): the
    joints needed; only they and their ancestors are computed (the same values), the others are NaN.
    """
    is_numpy = not is_tensor(local_rotations)  # torch is imported only where tensors come in
    if is_numpy:
        return _forward_kinematics_numpy(local_rotations, local_positions, parents, joints)
    if joints is not None:
        raise TypeError("forward_kinematics: joints= is for numpy arrays")
    R = local_rotations
    if R.shape[-1] == 4:
        R = quat_to_rotmat(R)
    # torch: build lists and stack, so autograd sees no in-place writes.
    import torch

    P = local_positions.to(R.dtype) if local_positions.dtype != R.dtype else local_positions
    rots, poss = [], []
    for j, p in enumerate(parents):
        if p < 0:
            rots.append(R[..., j, :, :])
            poss.append(P[..., j, :])
        else:
            rots.append(torch.matmul(rots[p], R[..., j, :, :]))
            poss.append(poss[p] + torch.matmul(rots[p], P[..., j, :, None])[..., 0])
    return torch.stack(rots, dim=-3), torch.stack(poss, dim=-2)


def global_positions(motion):
    """(T, J, 3) world joint positions of a Motion."""
    return forward_kinematics(motion.local_rotations, motion.local_positions, motion.skeleton.parents)[1]


def with_ancestors(joints, parents) -> np.ndarray:
    """(J,) bool: ``joints`` and every ancestor of theirs (None: all joints)."""
    need = np.ones(len(parents), dtype=bool)
    if joints is not None:
        need[:] = False
        for j in joints:
            while j >= 0 and not need[j]:
                need[j], j = True, parents[j]
    return need


def _forward_kinematics_numpy(local_rotations, local_positions, parents, joints=None):
    """``forward_kinematics`` on numpy arrays, joint-major inside: each joint's frames are one contiguous block,
    so every step's matrix products run on contiguous stacks (faster on a long clip than the (..., J, 3, 3)
    layout, where a joint's frames are strided). The products are the same, so are the values, bit for bit; the
    results are views of the joint-major arrays with the joint axis moved back (..., J, 3, 3)."""
    J = len(parents)
    need = with_ancestors(joints, parents)
    idx = np.flatnonzero(need)
    at = np.cumsum(need) - 1  # joint -> its row in the needed joints' arrays
    R = np.asarray(local_rotations)
    if R.shape[-1] == 4:  # convert in joint-major order: (J, ..., 4) -> (J, ..., 3, 3), contiguous
        R = np.moveaxis(R, -2, 0)
        R = quat_to_rotmat(np.ascontiguousarray(R) if len(idx) == J else R[idx])
    else:
        R = np.moveaxis(R, -3, 0)
        R = np.ascontiguousarray(R) if len(idx) == J else R[idx]
    P = np.moveaxis(np.asarray(local_positions, dtype=R.dtype), -2, 0)
    P = np.ascontiguousarray(P) if len(idx) == J else P[idx]
    g_rot = np.empty((J,) + R.shape[1:], dtype=R.dtype)
    g_pos = np.empty((J,) + np.broadcast_shapes(P.shape[1:], R.shape[1:-1]), dtype=R.dtype)
    if len(idx) < J:
        g_rot[~need], g_pos[~need] = np.nan, np.nan
    for j in idx:
        p, r = parents[j], at[j]
        if p < 0:
            g_rot[j], g_pos[j] = R[r], P[r]
        else:
            np.matmul(g_rot[p], R[r], out=g_rot[j])
            g_pos[j] = g_pos[p] + (g_rot[p] @ P[r][..., None])[..., 0]
    return np.moveaxis(g_rot, 0, -3), np.moveaxis(g_pos, 0, -2)
