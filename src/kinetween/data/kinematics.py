"""Forward kinematics on numpy arrays or torch tensors (batched, differentiable, autocast-safe)."""

from __future__ import annotations

import numpy as np

from kinetween.data.rotations import is_tensor, quat_to_rotmat


def forward_kinematics(local_rotations, local_positions, parents):
    """Global joint rotations and positions.

    local_rotations: (..., J, 4) XYZW quaternions or (..., J, 3, 3) matrices; local_positions: (..., J, 3),
    each joint's translation in its parent's frame. Returns (global_rotmats (..., J, 3, 3),
    global_positions (..., J, 3)), numpy in -> numpy out, torch in -> torch out.
    """
    is_numpy = not is_tensor(local_rotations)  # torch is imported only where tensors come in
    R = local_rotations
    if R.shape[-1] == 4:
        R = quat_to_rotmat(R)
    if is_numpy:
        R = np.asarray(R)
        P = np.asarray(local_positions, dtype=R.dtype)
        g_rot = np.empty_like(R)
        g_pos = np.empty(P.shape, dtype=R.dtype)
        for j, p in enumerate(parents):
            if p < 0:
                g_rot[..., j, :, :], g_pos[..., j, :] = R[..., j, :, :], P[..., j, :]
            else:
                g_rot[..., j, :, :] = g_rot[..., p, :, :] @ R[..., j, :, :]
                g_pos[..., j, :] = g_pos[..., p, :] + (g_rot[..., p, :, :] @ P[..., j, :, None])[..., 0]
        return g_rot, g_pos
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
