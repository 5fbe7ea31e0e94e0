"""The paper's five loss terms (and one of ours), as plain functions of tensors, and the frames they are scored on.

Each term is a (weighted) root-mean-square error over frames:
- ``l_g``     features: x̂0 against x0 (normalised feature space);
- ``l_r``     forward-kinematics joint positions (metres);
- ``l_c``     FK positions at the key frames only (metres);
- ``l_r_vel`` rotation velocity: frame-to-frame change of the 6D rotation features;
- ``l_p_vel`` position velocity: frame-to-frame change of the FK joint positions (metres per frame);
- ``l_p_acc`` position acceleration (not in the paper; weight 0 there): the second difference of the FK joint
  positions (metres per frame²). Velocity terms score each side of a key pose separately; this one scores the
  change of velocity across it, which is the pop, and the frame-to-frame jitter between keys.
- ``l_p_scored`` FK joint positions z-scored per joint and axis as LaFAN1's L2P scores them (not in the paper;
  weight 0 there): each coordinate over the benchmark's std of that joint's coordinate (``position_scale``). The
  metre-scaled ``l_r`` is dominated by horizontal errors (std 43 / 144 cm on x / z), while L2P by vertical ones
  (std 2-4 cm for the hips, spine and legs): a centimetre of hip height there counts as much as 20 cm sideways or
  65 cm forward.
- ``l_foot`` planted contacts (not in the paper; weight 0 there): the RMSE of the predicted frame-to-frame
  displacement of every joint where the real motion has it planted (``contact_mask``: within 5 cm of the window's
  lowest point and moving under 1 cm per frame, 0.15 m/s at 15 fps), as MDM's foot-contact term; the velocity
  terms score a planted toe's 2 cm/frame slide no more than any other 2 cm of velocity error anywhere.
Positions are in metres so that the terms are of comparable size.

Joints a window lacks (``joint_weight``, from ``Batch.joint_present``: body joints a retargeted clip's rig has no
joint for hold a neutral pose, not motion) are left out of every term: their feature columns in ``l_g``, their
rotation columns in ``l_r_vel``, and the FK positions of them and of everything below them (a neutral inner joint
moves its whole subtree) in the position terms. Each weighted mean divides by the weight it counted.

Which frames count (``TrainConfig.loss_frames``):
- ``all`` (the paper): every frame that is not padding, key frames included, with weight 1;
- ``task``: the frames the task asks for. In-between frames (a key frame on each side, not a key frame) weigh 1;
  frames before the first / after the last key weigh ``extrapolation_weight`` in patterns where generating them is
  the job, 0 elsewhere; key frames 0 (with a key envelope they are exact by construction). A velocity counts when
  either of its two frames does (the velocity into and out of a key pose is where a pop shows), an acceleration
  when any of its three does.
"""

from __future__ import annotations

import torch

from kinetween.data.features import body_subtree, subtree_present
from kinetween.data.interpolation import surrounding_keys

LOSS_TERMS = ("l_g", "l_r", "l_c", "l_r_vel", "l_p_vel", "l_p_acc", "l_p_scored", "l_foot")
CONTACT_HEIGHT_M = 0.05  # a joint this close to the window's lowest point can be planted...
CONTACT_STEP_M = 0.01  # ...when it moves less than this per frame (0.15 m/s at 15 fps)
LOSS_FRAMES = ("all", "task")


def frame_weights(keyframe_mask: torch.Tensor, valid: torch.Tensor, mode: str = "all",
                  extrapolation_weight=0.0) -> torch.Tensor:
    """(B, T) bool key frames and non-padding frames -> (B, T) float loss weight per frame.

    ``extrapolation_weight``: a float or (B,) tensor (0 for windows whose pattern does not ask for extrapolation)."""
    if mode == "all":
        return valid.float()
    if mode != "task":
        raise ValueError(f"loss frames: expected one of {LOSS_FRAMES}, got {mode!r}")
    B, T = keyframe_mask.shape
    prev, nxt = surrounding_keys(keyframe_mask & valid)
    free = valid & ~keyframe_mask
    between = free & (prev >= 0) & (nxt < T)
    outside = free & ~between
    w_out = torch.as_tensor(extrapolation_weight, dtype=torch.float32, device=valid.device).expand(B)[:, None]
    return between.float() + outside.float() * w_out


def weighted_rmse(pred: torch.Tensor, true: torch.Tensor, weights: torch.Tensor,
                  columns: torch.Tensor | None = None) -> torch.Tensor:
    """sqrt(weighted mean squared error) with one weight per frame (B, T); trailing dims all count, each with its
    weight in ``columns`` (B, C) when given (C: the trailing dims flattened), so the mean is over sum_t,c w_t w_c."""
    se = (pred.float() - true.float()).pow(2)
    se = se.reshape(*se.shape[:2], -1)
    w = weights.to(se.dtype)[..., None]
    if columns is None:
        count = (w.sum() * se.shape[-1]).clamp(min=1e-6)
        return ((se * w).sum() / count + 1e-12).sqrt()
    c = columns.to(se.dtype)[:, None, :]
    count = (weights.to(se.dtype).sum(1) * columns.to(se.dtype).sum(1)).sum().clamp(min=1e-6)
    return ((se * w * c).sum() / count + 1e-12).sqrt()


def masked_rmse(pred: torch.Tensor, true: torch.Tensor, frame_mask: torch.Tensor,
                columns: torch.Tensor | None = None) -> torch.Tensor:
    """sqrt(mean squared error) over the frames where ``frame_mask`` (B, T) is True (``columns``: as
    ``weighted_rmse``)."""
    return weighted_rmse(pred, true, frame_mask.float(), columns)


def joint_loss_weights(joint_weight: torch.Tensor, layout, parents):
    """(B, J) weight per skeleton joint (1 present, 0 absent) -> the weights of the loss columns:
    features (B, F) (the 3 position columns follow the trajectory joint, then 6 per feature joint), rotation
    columns (B, F - 3), and FK positions (B, Jb) of the trajectory joint's subtree (``features_to_positions``
    order), where a joint weighs the least of itself and its ancestors in the subtree."""
    w = joint_weight.float()
    features = feature_weights(w, layout)
    sub = body_subtree(parents, layout.trajectory_joint)
    return features, features[:, 3:], subtree_present(w, parents, layout.trajectory_joint)[:, sub]


def feature_weights(joint_weight: torch.Tensor, layout) -> torch.Tensor:
    """(B, J) weight per skeleton joint -> (B, F) weight per feature column: the 3 position columns take the
    trajectory joint's, each feature joint's 6D rotation its own."""
    w = joint_weight.float()
    joints = torch.as_tensor(layout.feature_joints, dtype=torch.long, device=w.device)
    return torch.cat([w[:, [layout.trajectory_joint]].expand(-1, 3), w[:, joints].repeat_interleave(6, dim=1)], dim=1)


def contact_mask(pos_true: torch.Tensor, valid: torch.Tensor, up: int = 1) -> torch.Tensor:
    """(B, T - 1, J) bool: joint j is planted from frame t to t + 1 in the real motion ``pos_true`` (B, T, J, 3),
    metres: both frames real, both within ``CONTACT_HEIGHT_M`` of the window's lowest joint height over its real
    frames, and the step between them under ``CONTACT_STEP_M``. Hands on the floor count as much as feet."""
    height = pos_true[..., up]
    lowest = torch.where(valid[..., None], height, torch.full_like(height, float("inf"))).amin(dim=(1, 2))
    low = height <= lowest[:, None, None] + CONTACT_HEIGHT_M  # (B, T, J)
    still = pos_true.diff(dim=1).norm(dim=-1) < CONTACT_STEP_M  # (B, T - 1, J)
    both = (valid[:, 1:] & valid[:, :-1])[..., None]
    return low[:, 1:] & low[:, :-1] & still & both


def column_weights(frame_weight: torch.Tensor, joint_present: torch.Tensor, layout) -> torch.Tensor:
    """(B, T) frame weights and (B, J) joint presence -> (B * T, 1, F) weight of each feature number
    (``fit_residual_scale``'s per-number weights): 0 in the columns of the joints a window lacks."""
    features = feature_weights(joint_present, layout)
    B, T = frame_weight.shape
    return (frame_weight.float()[..., None] * features[:, None, :].to(frame_weight.device)).reshape(B * T, 1, -1)


def motion_losses(x0_pred: torch.Tensor, x0: torch.Tensor, pos_pred: torch.Tensor, pos_true: torch.Tensor,
                  rot_pred: torch.Tensor, rot_true: torch.Tensor, keyframe_mask: torch.Tensor,
                  valid: torch.Tensor, weights: torch.Tensor | None = None,
                  position_scale: torch.Tensor | None = None, joint_weight: torch.Tensor | None = None,
                  layout=None, parents=None) -> dict[str, torch.Tensor]:
    """The eight terms.

    x0_pred, x0: (B, T, F) normalised features; pos_*: (B, T, J, 3) FK positions in metres; rot_*: (B, T, R)
    un-normalised rotation features; keyframe_mask, valid: (B, T) bool (valid = not padding); weights (B, T): the
    frame weights of ``frame_weights`` (default: every valid frame, the paper's); position_scale (J, 3): 1 / std per
    metre of each joint coordinate, 0 on joints the benchmark does not score (``l_p_scored``; None: that term is 0).
    joint_weight (B, J skeleton joints; ``Batch.joint_present``): 0 leaves a joint out of every term
    (``joint_loss_weights``, which needs the features' ``layout`` and the skeleton's ``parents``); None, or all
    ones, scores every joint exactly as without it.
    """
    w = valid.float() if weights is None else weights
    both = (valid[:, 1:] & valid[:, :-1]).float()  # a velocity needs two real frames
    w_vel = torch.maximum(w[:, 1:], w[:, :-1]) * both
    three = both[:, 1:] * both[:, :-1]  # an acceleration needs three
    w_acc = torch.maximum(w_vel[:, 1:], w_vel[:, :-1]) * three
    cf = cr = cj = cp = None
    if joint_weight is not None and not bool((joint_weight == 1).all()):
        if layout is None or parents is None:
            raise ValueError("motion_losses: joint_weight needs the feature layout and the skeleton's parents")
        cf, cr, cj = joint_loss_weights(joint_weight.to(x0.device), layout, parents)
        cp = cj.repeat_interleave(3, dim=1)  # (B, Jb * 3): x, y, z of each position
    return {
        "l_g": weighted_rmse(x0_pred, x0, w, cf),
        "l_r": weighted_rmse(pos_pred, pos_true, w, cp),
        "l_c": masked_rmse(pos_pred, pos_true, valid & keyframe_mask, cp),
        "l_r_vel": weighted_rmse(rot_pred.diff(dim=1), rot_true.diff(dim=1), w_vel, cr),
        "l_p_vel": weighted_rmse(pos_pred.diff(dim=1), pos_true.diff(dim=1), w_vel, cp),
        "l_p_acc": weighted_rmse(pos_pred.diff(n=2, dim=1), pos_true.diff(n=2, dim=1), w_acc, cp),
        "l_p_scored": (pos_pred.new_zeros(()) if position_scale is None else
                       weighted_rmse(pos_pred * position_scale, pos_true * position_scale, w, cp)),
        "l_foot": _contact_slide(pos_pred, contact_mask(pos_true, valid), w_vel, cj),
    }


def _contact_slide(pos_pred, contact, w_vel, joints=None) -> torch.Tensor:
    """RMSE of the predicted displacement (B, T - 1, J, 3) at the planted (b, t, j) of ``contact``, each weighted by
    its frame pair's velocity weight (and its joint's weight in ``joints`` (B, J)); 0 when nothing is planted."""
    w = contact.float() * w_vel[..., None]
    if joints is not None:
        w = w * joints.to(w.dtype)[:, None, :]
    step_sq = pos_pred.diff(dim=1).float().pow(2).sum(-1)
    return ((step_sq * w).sum() / w.sum().clamp(min=1e-6) + 1e-12).sqrt()


def total_loss(terms: dict[str, torch.Tensor], weights) -> torch.Tensor:
    """Weighted sum; ``weights`` a ``config.LossWeights``."""
    return sum(getattr(weights, k) * terms[k] for k in LOSS_TERMS)
