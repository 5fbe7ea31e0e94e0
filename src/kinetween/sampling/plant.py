"""Planted feet by default: the sampler's last step holds still the feet the generated motion itself plants.

Diffusion samples carry small independent errors in the root's translation and in each leg's rotations. A real
body sways its hips while its feet stay put because the legs compensate exactly; a sample's legs do not, so its
planted toes drift: 4-8 mm/s on a standing wave (real motion: 1-2), up to 10 cm/s while the upper body bows
(``benchmarks/foot_contact.py``). ``plant_feet`` takes that drift out of generated windows (canonical features):

- **contacts** are read off the sample: a toe is planted between frames t and t + 1 when it is within ``height_cm``
  of its own lowest height over the window's key frames (the ground the key poses stand on) in both frames and
  moves slower than ``speed_mps`` along the ground. Only the toes by default (``joints="toes"``): holding the
  ankles as well (``"feet"``) also fights the heel's roll about the planted toe as a step lifts off, and cost
  twice the L2P on validation for no less toe slide;
- only the **leg rotations** (hip, knee, ankle) of frames that are not key frames, padding or constrained change:
  the smallest turn (``stiffness``: cm² of slide per radian² of turn) that stops the planted points' ground motion,
  by ``iterations`` Gauss-Newton steps. The slide is linear in small world rotations of the three joints
  (d p = w x (p - joint)), frames couple only through frame-to-frame differences, so each step is one
  block-tridiagonal solve (9 unknowns per leg and frame). The root, spine, arms and key poses are the model's.

Unlike ``--fix-feet`` (``sampling/feet.py``: each contact is held at an anchor point by analytic IK, ground at
y = 0), nothing is anchored: a planted foot's slide is removed step by step, a contact that ends at a key pose
arrives where the key has it, and the ground is wherever the key poses stand. The thresholds, the stiffness and the
steps were chosen on the validation split (docs/sampling.md "Planted feet").
"""

from __future__ import annotations

import numpy as np
import torch

from kinetween.data.features import FeatureLayout, body_subtree, features_to_globals
from kinetween.data.rotations import axis_angle_to_rotmat, rot6d_to_rotmat, rotmat_to_rot6d
from kinetween.errors import KinetweenError
from kinetween.sampling.feet import leg_chains

UP = 1  # Y up, as the features
HEIGHT_CM = 3.0
SPEED_MPS = 1.0
STIFFNESS = 100.0  # cm² of slide per radian² of leg turn
ITERATIONS = 2
JOINTS = "toes"  # or "feet": the ankles too (see the module docstring)


def _legs(skeleton, layout: FeatureLayout):
    """The leg chains whose hip, knee and ankle rotations are features, or [] (no legs to plant)."""
    try:
        chains = leg_chains(skeleton, layout)
    except KinetweenError:
        return []
    sub = set(body_subtree(skeleton.parents, layout.trajectory_joint))
    return [c for c in chains if {c.hip, c.knee, c.ankle} <= set(layout.feature_joints) and c.hip in sub
            and skeleton.parents[c.hip] in sub]


def _leg_globals(features, chains, layout: FeatureLayout, base):
    """Forward kinematics down the legs from ``base`` = (rotations (N, T, L, 3, 3), positions (N, T, L, 3)), the
    global transform of each hip's parent (which planting does not change), legs side by side: (global rotations
    of hip, knee, ankle (N, T, L, 3, 3, 3), positions of hip, knee, ankle, toe (N, T, L, 4, 3); the toe is the
    ankle where a leg has none)."""
    offsets = torch.as_tensor(np.stack([[layout.local_positions[j] if j is not None else np.zeros(3)
                                         for j in (c.hip, c.knee, c.ankle, c.toe)] for c in chains]),
                              dtype=features.dtype, device=features.device)  # (L, 4, 3)
    local = rot6d_to_rotmat(features[..., _columns(chains, layout)])  # (N, T, L, 3, 3, 3)
    R, P = base
    rots, points = [], []
    for level in range(4):
        P = P + (R @ offsets[:, level, :, None])[..., 0]
        points.append(P)
        if level < 3:
            R = R @ local[..., level, :, :]
            rots.append(R)
    return torch.stack(rots, dim=-3), torch.stack(points, dim=-2)


def _columns(chains, layout: FeatureLayout) -> torch.Tensor:
    """(L, 3, 6) feature columns of each chain's hip, knee and ankle 6D rotation."""
    k = [[layout.feature_joints.index(j) for j in (c.hip, c.knee, c.ankle)] for c in chains]
    return torch.as_tensor([[list(range(3 + 6 * i, 9 + 6 * i)) for i in row] for row in k])


def _skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) with skew(v) @ w = v x w."""
    z = torch.zeros_like(v[..., 0])
    return torch.stack([torch.stack([z, -v[..., 2], v[..., 1]], -1), torch.stack([v[..., 2], z, -v[..., 0]], -1),
                        torch.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def _jacobian(points: torch.Tensor) -> torch.Tensor:
    """(N, T, L, 4, 3) hip, knee, ankle, toe -> (N, T, L, 4, 9): the ground-plane (x, z) motion of the ankle (rows
    0-1) and the toe (rows 2-3) per small world rotation (rotation vectors) at the hip, knee and ankle (columns
    0-2, 3-5, 6-8): d p = w x (p - pivot) = -skew(p - pivot) w."""
    ground = [a for a in range(3) if a != UP]
    rows = []
    for m in (2, 3):  # ankle, toe
        blocks = [-_skew(points[..., m, :] - points[..., pivot, :]) if pivot < m else
                  torch.zeros(points.shape[:-2] + (3, 3), dtype=points.dtype, device=points.device)
                  for pivot in (0, 1, 2)]
        rows.append(torch.cat(blocks, dim=-1)[..., ground, :])
    return torch.cat(rows, dim=-2)


def _solve_block_tridiagonal(diag, upper, rhs):
    """diag (B, T, n, n), upper (B, T - 1, n, n) (lower = its transpose), rhs (B, T, n) -> x (B, T, n), the matrix
    symmetric positive definite. As a banded Cholesky solve (LAPACK's pbsv through ``scipy.linalg.solveh_banded``,
    bandwidth 2n - 1): a block Thomas loop in torch, one batched n x n inverse per frame, took 30 ms of a 50 ms
    in-between on one core, nearly all of it per-operation overhead."""
    from scipy.linalg import solveh_banded
    B, T, n, _ = diag.shape
    d, u, r = diag.cpu().numpy(), upper.cpu().numpy(), rhs.cpu().numpy().reshape(B, T * n)
    width = 2 * n - 1
    bands = np.zeros((B, width + 1, T * n))
    rows, cols = np.triu_indices(n)
    frames = np.arange(T)[:, None] * n
    bands[:, width + rows - cols, frames + cols] = d[:, :, rows, cols]  # (B, T, n(n+1)/2)
    if T > 1:
        rows, cols = np.indices((n, n)).reshape(2, -1)
        bands[:, width + rows - cols - n, frames[:-1] + n + cols] = u[:, :, rows, cols]
    x = np.stack([solveh_banded(bands[k], r[k], check_finite=False) for k in range(B)])
    return torch.as_tensor(x.reshape(B, T, n), dtype=rhs.dtype, device=rhs.device)


def _horizontal_steps(p: torch.Tensor) -> torch.Tensor:
    """(N, T, K, 3) -> (N, T - 1, K, 2) frame-to-frame ground-plane displacement."""
    ground = [a for a in range(3) if a != UP]
    return p[:, 1:, :, ground] - p[:, :-1, :, ground]


def contact_weights(pos: torch.Tensor, keyframe_mask: torch.Tensor, pad_mask: torch.Tensor | None,
                    height_cm: float, step_cm: float) -> torch.Tensor:
    """pos (N, T, K, 3) foot joint positions (cm) -> (N, T - 1, K) 1.0 where the joint is planted between t and
    t + 1 (low in both frames, slower than ``step_cm`` per frame, neither frame padding), else 0."""
    height = pos[..., UP]
    at_keys = torch.where(keyframe_mask[..., None], height, torch.full_like(height, float("inf")))
    floor = at_keys.amin(dim=1, keepdim=True)  # (N, 1, K): each joint's lowest height at the keys
    low = height <= floor + height_cm
    slow = _horizontal_steps(pos).norm(dim=-1) <= step_cm
    planted = low[:, 1:] & low[:, :-1] & slow
    if pad_mask is not None:
        planted &= ~(pad_mask[:, 1:] | pad_mask[:, :-1])[..., None]
    return planted.float()


def plant_feet(features: torch.Tensor, keyframe_mask: torch.Tensor, pad_mask: torch.Tensor | None,
               layout: FeatureLayout, skeleton, fps: float, fixed_dims: torch.Tensor | None = None, *,
               height_cm: float = HEIGHT_CM, speed_mps: float = SPEED_MPS, stiffness: float = STIFFNESS,
               iterations: int = ITERATIONS, joints: str = JOINTS) -> torch.Tensor:
    """features (N, T, F) un-normalised canonical, keyframe_mask / pad_mask (N, T), ``fixed_dims`` (N, T, F) bool
    or None (dimensions a constraint imposes) -> the same motion with its planted feet held (module docstring).
    Rows without a planted foot, and skeletons without legs, come back unchanged."""
    if joints not in ("toes", "feet"):
        raise ValueError(f"plant_feet: joints must be 'toes' or 'feet', got {joints!r}")
    chains = _legs(skeleton, layout)
    if not chains or iterations <= 0:
        return features
    x = features.double()
    N, T, _ = x.shape
    cols = _columns(chains, layout).to(x.device)  # (L, 3, 6)
    movable = ~keyframe_mask if pad_mask is None else ~keyframe_mask & ~pad_mask
    movable = movable[..., None].expand(N, T, len(chains)).clone()  # (N, T, L)
    if fixed_dims is not None:
        movable &= ~fixed_dims[..., cols.flatten(1)].any(-1)
    sub = list(body_subtree(skeleton.parents, layout.trajectory_joint))
    above = [sub.index(skeleton.parents[c.hip]) for c in chains]
    g_rot, g_pos = features_to_globals(x, layout, skeleton.parents)
    base = (g_rot[..., above, :, :], g_pos[..., above, :])
    rots, points = _leg_globals(x, chains, layout, base)
    feet = points[..., 2:, :].flatten(-3, -2)  # (N, T, L * 2, 3): ankle, toe of each leg
    weights = contact_weights(feet, keyframe_mask, pad_mask, height_cm, 100.0 * speed_mps / fps)
    weights = weights.unflatten(-1, (len(chains), 2))  # (N, T - 1, L, 2)
    if joints == "toes":
        weights[..., 0] = 0
    if not weights.any() or not movable.any():
        return features
    # only the frames from the first to the last planted step of the batch take part (a window's padding, and
    # frames far from any contact, would cost solver steps for nothing)
    steps = torch.nonzero(weights.flatten(2).any(-1).any(0)).flatten()
    a, b = int(steps[0]), int(steps[-1]) + 2
    planted = _plant_frames(x[:, a:b], weights[:, a:b - 1], movable[:, a:b], chains, layout,
                            (base[0][:, a:b], base[1][:, a:b]), (rots[:, a:b], points[:, a:b]), cols, stiffness,
                            iterations)
    return torch.cat([x[:, :a], planted, x[:, b:]], dim=1).to(features.dtype)


def _plant_frames(x, weights, movable, chains, layout, base, legs, cols, stiffness, iterations):
    """Gauss-Newton on the frames of ``x`` (N, T', F): ``weights`` (N, T' - 1, L, 2) of the planted steps,
    ``movable`` (N, T', L), ``legs`` = ``_leg_globals`` of ``x`` (already computed for the contacts); see
    ``plant_feet``."""
    N, T, _ = x.shape
    rots, points = legs
    w = weights.repeat_interleave(2, dim=-1).permute(0, 2, 1, 3).flatten(0, 1)  # (N L, T - 1, 4) per Jacobian row
    ridge = torch.where(movable, stiffness, 1e12).permute(0, 2, 1).flatten(0, 1)  # (N L, T)
    eye = torch.eye(9, dtype=x.dtype, device=x.device)
    for _ in range(iterations):
        J = _jacobian(points).permute(0, 2, 1, 3, 4).flatten(0, 1)  # (N L, T, 4, 9)
        q = torch.cat([points[..., 2, [0, 2]], points[..., 3, [0, 2]]], -1).permute(0, 2, 1, 3).flatten(0, 1)
        e = q[:, 1:] - q[:, :-1]  # (N L, T - 1, 4): the slide of each planted point between frames
        Ja, Jb = J[:, :-1] * w[..., None], J[:, 1:] * w[..., None]
        diag = ridge[..., None, None] * eye
        diag[:, :-1] += J[:, :-1].transpose(-1, -2) @ Ja
        diag[:, 1:] += J[:, 1:].transpose(-1, -2) @ Jb
        upper = -(Ja.transpose(-1, -2) @ J[:, 1:])
        rhs = torch.zeros(J.shape[:2] + (9,), dtype=x.dtype, device=x.device)
        rhs[:, :-1] += (Ja.transpose(-1, -2) @ e[..., None])[..., 0]
        rhs[:, 1:] -= (Jb.transpose(-1, -2) @ e[..., None])[..., 0]
        turn = _solve_block_tridiagonal(diag, upper, rhs).unflatten(0, (N, len(chains))).permute(0, 2, 1, 3)
        x = _turn_legs(x, rots, base[0], turn, cols, movable)
        rots, points = _leg_globals(x, chains, layout, base)
    return x


def _turn_legs(x, rots, parent_rot, turn, cols, movable):
    """Apply the world rotations ``turn`` (N, T, L, 9: hip, knee, ankle rotation vectors, each turning its joint and
    everything below it) to the legs' global rotations ``rots`` (N, T, L, 3, 3, 3) and write the new local 6D
    rotations into ``x`` where ``movable`` (N, T, L)."""
    step = axis_angle_to_rotmat(turn.unflatten(-1, (3, 3)))  # (N, T, L, 3, 3, 3)
    new, acc = [], None
    for level in range(3):
        acc = step[..., level, :, :] if acc is None else step[..., level, :, :] @ acc
        new.append(acc @ rots[..., level, :, :])
    parents = [parent_rot, new[0], new[1]]
    out = x.clone()
    for level in range(3):
        local = parents[level].transpose(-1, -2) @ new[level]
        six = rotmat_to_rot6d(local)  # (N, T, L, 6)
        index = cols[:, level]  # (L, 6)
        current = out[..., index]
        out[..., index] = torch.where(movable[..., None], six, current)
    return out
