"""Constraints beyond whole key poses: partial-body keys and a root path, imposed as inpainting on feature dims.

A constraint fixes some feature dimensions of some frames (``FeatureConstraints``): the 6D rotation of a keyed
joint, the trajectory joint's position (all three coordinates, or only x and z for a path on the ground), and,
for a path with facing, the yaw of the trajectory joint's global rotation (not a set of dims: it is met by
turning that rotation about the vertical, ``impose_yaw``).

How the shipped model (trained on whole-pose keys only) honours them, in its own parameterisation
(``diffusion/conditioning.py``: the model diffuses a residual z = (x0 - b) / s over an interpolation baseline b,
multiplied by a key envelope):
- the baseline interpolates every dimension between the frames where *that* dimension is known
  (``masked_interpolation``): whole keys as before, and a partially keyed joint through its key value; the model
  reads that baseline, so it sees the constraint;
- the envelope is per dimension (``masked_envelope``): zero where the dimension is known, growing away from it,
  so the correction vanishes smoothly at constrained dims and the free ones are generated as before;
- at every step the known part of x_t is replaced by its noised value and the known part of ẑ0 by its value
  (replacement / RePaint-style imputation), and at the end the known dims are imposed exactly.
A frame keyed on only some joints is *not* a key frame for the model's context encoder (it was never trained on
joint masks); a model trained with joint masks would also get the mask there (issue 16, not trained yet).

Named joint groups and the dims each key constrains are ``sampling/partial_keys.py`` (``joint_groups``,
``key_feature_mask``); a path (``RootPath``) comes from a CSV file (``read_path_csv``) or a clip
(``path_from_motion``), ``sampling/root_path.py``. Both are re-exported here, where callers import them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from kinetween.data.features import FeatureLayout, features_facing, turn_about_up
from kinetween.data.interpolation import surrounding_keys
from kinetween.data.rotations import quat_slerp, quat_to_rot6d, rot6d_to_quat
from kinetween.sampling.partial_keys import (GROUP_NAMES, ROOT_POSITION, feature_joint_mask,  # noqa: F401
                                             joint_groups, key_feature_mask, parse_joints_spec, resolve_joints)
from kinetween.sampling.root_path import (MAX_PATH_BYTES, RootPath, path_from_motion, path_in_frame,  # noqa: F401
                                          read_path_csv)

# --------------------------------------------------------------------------------------- feature constraints

@dataclass
class FeatureConstraints:
    """Constraints on one batch of feature windows, beyond whole key frames: ``dims`` (N, T, F) bool, the dims
    whose value in ``known`` is imposed; ``yaw`` (N, T) float, the trajectory joint's facing (radians, in the
    features' frame; NaN = free) or None."""

    dims: torch.Tensor
    yaw: torch.Tensor | None = None

    def any(self) -> bool:
        return bool(self.dims.any()) or (self.yaw is not None and bool(torch.isfinite(self.yaw).any()))

    def rows(self, a: int, b: int) -> "FeatureConstraints":
        return FeatureConstraints(self.dims[a:b], None if self.yaw is None else self.yaw[a:b])

    def to(self, device) -> "FeatureConstraints":
        return FeatureConstraints(self.dims.to(device), None if self.yaw is None else self.yaw.to(device))


def _lerp_weights(known: torch.Tensor, dtype):
    """(C, T) bool -> gather indices p, n (C, T) and weight w (C, T): the known frames around each frame."""
    C, T = known.shape
    prev, nxt = surrounding_keys(known)
    p = torch.where(prev >= 0, prev, nxt).clamp(0, T - 1)
    n = torch.where(nxt < T, nxt, prev).clamp(0, T - 1)
    t = torch.arange(T, device=known.device, dtype=dtype).expand(C, T)
    span = (n - p).to(dtype)
    w = torch.where(span > 0, (t - p.to(dtype)) / span.clamp(min=1), torch.zeros_like(t))
    return p, n, w


def masked_interpolation(features: torch.Tensor, known: torch.Tensor) -> torch.Tensor:
    """(B, T, F) canonical features and (B, T, F) known dims -> (B, T, F): each position coordinate LERPed and
    each joint's rotation SLERPed between the frames where it is known (a joint's 6 dims are known together;
    a channel with no known frame keeps its values). With ``known`` whole frames this is
    ``data.interpolation.interpolation``."""
    B, T, F = features.shape
    J = (F - 3) // 6
    dt = features.dtype
    # positions: one channel per coordinate
    pos = features[..., :3].permute(0, 2, 1).reshape(B * 3, T)
    pk = known[..., :3].permute(0, 2, 1).reshape(B * 3, T)
    p, n, w = _lerp_weights(pk, dt)
    pos_i = torch.gather(pos, 1, p) * (1 - w) + torch.gather(pos, 1, n) * w
    pos_i = torch.where(pk | ~pk.any(1, keepdim=True), pos, pos_i).reshape(B, 3, T).permute(0, 2, 1)
    # rotations: one channel per joint
    rot = features[..., 3:].reshape(B, T, J, 6).permute(0, 2, 1, 3).reshape(B * J, T, 6)
    rk = known[..., 3::6].permute(0, 2, 1).reshape(B * J, T)
    p, n, w = _lerp_weights(rk, dt)
    q = rot6d_to_quat(rot)
    q_p = torch.gather(q, 1, p[..., None].expand(-1, -1, 4))
    q_n = torch.gather(q, 1, n[..., None].expand(-1, -1, 4))
    r = quat_to_rot6d(quat_slerp(q_p, q_n, w)).to(dt)
    r = torch.where((rk | ~rk.any(1, keepdim=True))[..., None], rot, r)
    rot_i = r.reshape(B, J, T, 6).permute(0, 2, 1, 3).reshape(B, T, J * 6)
    return torch.cat([pos_i, rot_i], dim=-1)


def masked_envelope(known: torch.Tensor, tau: float, shape: str = "exp") -> torch.Tensor:
    """(B, T, F) known dims -> (B, T, F): the key envelope at d = frames to the nearest frame where that dim is
    known (``conditioning.envelope_of_distance``, per dimension)."""
    from kinetween.diffusion.conditioning import envelope_of_distance

    B, T, F = known.shape
    env = envelope_of_distance(known.permute(0, 2, 1).reshape(B * F, T), tau, shape)
    return env.reshape(B, F, T).permute(0, 2, 1)


def constrained_condition(model_cfg, normalizer, known: torch.Tensor, keyframe_mask: torch.Tensor,
                          dims: torch.Tensor, pad_mask=None, residual_scale=None):
    """``conditioning.make_condition`` with partial constraints: on every channel (a position coordinate, a
    joint's rotation) that a partial key or a path constrains somewhere in the window, the baseline goes through
    the known values (``masked_interpolation``); the other channels keep the model's own baseline (linear, or
    the curve ``model.baseline`` names). The envelope is per dimension (``masked_envelope``). The context
    encoder's key frames are the whole keys only (the model was trained on those)."""
    from kinetween.diffusion.conditioning import Condition, make_condition

    cond = make_condition(model_cfg, normalizer, known, keyframe_mask, pad_mask, residual_scale)
    all_known = keyframe_mask[..., None] | dims
    if cond.baseline is not None:
        touched = dims.any(dim=1, keepdim=True)  # (B, 1, F)
        masked = normalizer.normalize(masked_interpolation(known, all_known))
        cond.baseline = torch.where(touched, masked, cond.baseline)
    if cond.envelope is not None:
        cond.envelope = masked_envelope(all_known, model_cfg.key_envelope, model_cfg.key_envelope_shape)
    return Condition(cond.keyframes, cond.keyframe_mask, cond.baseline, cond.envelope, cond.scale, cond.pad_mask,
                     cond.residual)


def impose_yaw(features: torch.Tensor, yaw: torch.Tensor, layout: FeatureLayout, parents) -> torch.Tensor:
    """(N, T, F) un-normalised features with the trajectory joint's global rotation turned about +Y so that the
    facing (``features_facing``) equals ``yaw`` (N, T) radians wherever it is finite. Turning the root's global
    rotation turns the whole body about the root, so the facing changes by exactly the turn."""
    sel = torch.isfinite(yaw)
    if not sel.any():
        return features
    f = features[sel].double()  # (K, F)
    delta = yaw[sel].double() - features_facing(f, layout, parents)
    turned = turn_about_up(f, delta, position=False).to(features.dtype)
    out = features.clone()
    out[sel] = turned
    return out


# --------------------------------------------------------------------------------------- measuring

def constrained_joint_error(out, ref, frames, joint_mask) -> float:
    """Max position error (data units) of the constrained part of each constrained frame: for frame
    ``frames[i]`` the joints of ``joint_mask[i]`` (J,) take ``out``'s local rotations, every other joint
    ``ref``'s, and the result's joint positions are compared with ``ref``'s. Zero exactly when every constrained
    joint's local rotation (and, for the trajectory joint, its translation) is the key's; in centimetres through
    the bone lengths. Motions (``data.motion.Motion``), one skeleton."""
    from kinetween.data.kinematics import forward_kinematics

    frames = np.asarray(frames, dtype=np.int64)
    jm = np.asarray(joint_mask, dtype=bool).reshape(len(frames), -1)
    rot = np.where(jm[..., None], out.local_rotations[frames], ref.local_rotations[frames])
    pos = np.where(jm[..., None], out.local_positions[frames], ref.local_positions[frames])
    _, mixed = forward_kinematics(rot, pos, out.skeleton.parents)
    _, truth = forward_kinematics(ref.local_rotations[frames], ref.local_positions[frames], out.skeleton.parents)
    return float(np.linalg.norm(mixed - truth, axis=-1).max()) if len(frames) else 0.0
