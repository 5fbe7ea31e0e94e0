"""The paper's five loss terms, as plain functions of tensors.

Each term is a root-mean-square error over the frames that are not padding:
- ``l_g``     features: x̂0 against x0 (normalised feature space);
- ``l_r``     forward-kinematics joint positions (metres);
- ``l_c``     FK positions at the key frames only (metres);
- ``l_r_vel`` rotation velocity: frame-to-frame change of the 6D rotation features;
- ``l_p_vel`` position velocity: frame-to-frame change of the FK joint positions (metres per frame).
Positions are in metres so that the terms are of comparable size.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

LOSS_TERMS = ("l_g", "l_r", "l_c", "l_r_vel", "l_p_vel")


@dataclass(frozen=True)
class LossWeights:
    l_g: float = 1.0
    l_r: float = 1.0
    l_c: float = 1.0
    l_r_vel: float = 1.0
    l_p_vel: float = 1.0


def masked_rmse(pred: torch.Tensor, true: torch.Tensor, frame_mask: torch.Tensor) -> torch.Tensor:
    """sqrt(mean squared error) over the frames where ``frame_mask`` (B, T) is True; trailing dims all count."""
    se = (pred.float() - true.float()).pow(2)
    se = se.reshape(*se.shape[:2], -1)
    w = frame_mask.to(se.dtype)[..., None]
    count = (w.sum() * se.shape[-1]).clamp(min=1.0)
    return ((se * w).sum() / count + 1e-12).sqrt()


def motion_losses(x0_pred: torch.Tensor, x0: torch.Tensor, pos_pred: torch.Tensor, pos_true: torch.Tensor,
                  rot_pred: torch.Tensor, rot_true: torch.Tensor, keyframe_mask: torch.Tensor,
                  valid: torch.Tensor) -> dict[str, torch.Tensor]:
    """The five terms.

    x0_pred, x0: (B, T, F) normalised features; pos_*: (B, T, J, 3) FK positions in metres; rot_*: (B, T, R)
    un-normalised rotation features; keyframe_mask, valid: (B, T) bool (valid = not padding).
    """
    both = valid[:, 1:] & valid[:, :-1]  # a velocity needs two real frames
    return {
        "l_g": masked_rmse(x0_pred, x0, valid),
        "l_r": masked_rmse(pos_pred, pos_true, valid),
        "l_c": masked_rmse(pos_pred, pos_true, valid & keyframe_mask),
        "l_r_vel": masked_rmse(rot_pred.diff(dim=1), rot_true.diff(dim=1), both),
        "l_p_vel": masked_rmse(pos_pred.diff(dim=1), pos_true.diff(dim=1), both),
    }


def total_loss(terms: dict[str, torch.Tensor], weights: LossWeights) -> torch.Tensor:
    return sum(getattr(weights, k) * terms[k] for k in LOSS_TERMS)
