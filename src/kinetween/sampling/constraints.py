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

Named joint groups come from the skeleton's names (``joint_groups``); a path comes from a CSV file
(``read_path_csv``) or a clip (``path_from_motion``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
import torch

from kinetween.data.features import FeatureLayout, body_subtree, features_facing, find_hip_joints, turn_about_up
from kinetween.data.interpolation import surrounding_keys
from kinetween.data.rotations import quat_slerp, quat_to_rot6d, rot6d_to_quat, wrap_angle
from kinetween.errors import KeyframeError, KinetweenError, quote

# --------------------------------------------------------------------------------------- joint groups

_GROUP_HELP = {
    "all": "every moving joint (a whole pose)",
    "root": "the trajectory joint: its position and global rotation",
    "root-position": "the trajectory joint's position only (its rotation is generated)",
    "legs": "both legs, hip to toes",
    "left-leg": "the left leg", "right-leg": "the right leg",
    "feet": "ankles and toes",
    "arms": "both arms, shoulder to hand",
    "left-arm": "the left arm", "right-arm": "the right arm",
    "hands": "hands (and fingers)",
    "head": "neck and head",
    "spine": "spine and chest",
    "upper-body": "spine, chest, neck, head and arms",
    "lower-body": "root and legs",
}
GROUP_NAMES = tuple(_GROUP_HELP)
ROOT_POSITION = "root-position"


def _norm(name: str) -> str:
    return re.sub(r"[\s_]+", "-", str(name).strip().lower())


def _side(name: str) -> str | None:
    n = name.lower()
    if n.startswith("left") or n.endswith(("_l", ".l")) or n.startswith(("l_", "l.")) or "left" in n:
        return "l"
    if n.startswith("right") or n.endswith(("_r", ".r")) or n.startswith(("r_", "r.")) or "right" in n:
        return "r"
    return None


def joint_groups(skeleton, layout: FeatureLayout) -> dict[str, tuple[int, ...]]:
    """Named groups of moving joints, from the skeleton's joint names: {group: joint indices (ascending)}.

    Groups that come out empty for this skeleton are left out. ``root-position`` is listed with the trajectory
    joint; it constrains only that joint's position (``key_feature_mask``)."""
    names, parents = skeleton.names, skeleton.parents
    traj = layout.trajectory_joint
    moving = set(layout.feature_joints)
    body = set(body_subtree(parents, traj)) & moving
    low = [n.lower() for n in names]

    def subtree(j):
        return set(body_subtree(parents, j))

    def matching(pattern, within):
        rx = re.compile(pattern)
        return {j for j in within if rx.search(low[j])}

    def tops(joints):  # joints whose parent is not in the set, with everything below them
        out = set()
        for j in joints:
            if parents[j] not in joints:
                out |= subtree(j)
        return out & body

    legs_l, legs_r = set(), set()
    hips = find_hip_joints(names)
    if hips is not None:
        legs_l, legs_r = subtree(hips[0]) & body, subtree(hips[1]) & body
    legs = legs_l | legs_r
    arms = tops(matching(r"shoulder|clavicle|collar|arm|elbow|hand|wrist", body - legs))
    arms_l = {j for j in arms if _side(names[j]) == "l"}
    arms_r = {j for j in arms if _side(names[j]) == "r"}
    hands = tops(matching(r"hand|wrist", arms))
    feet = tops(matching(r"foot|ankle|toe", legs))
    head = tops(matching(r"neck|head", body - arms - legs))
    spine = matching(r"spine|chest|torso|abdomen|waist|back|pelvis", body - arms - legs - head - {traj})
    upper = body - legs - {traj}
    groups = {"all": body, "root": {traj}, ROOT_POSITION: {traj}, "legs": legs, "left-leg": legs_l,
              "right-leg": legs_r, "feet": feet, "arms": arms, "left-arm": arms_l, "right-arm": arms_r,
              "hands": hands, "head": head, "spine": spine, "upper-body": upper, "lower-body": legs | {traj}}
    return {g: tuple(sorted(js)) for g, js in groups.items() if js}


def resolve_joints(spec, skeleton, layout: FeatureLayout, what: str = "joints") -> np.ndarray:
    """Group or joint names ("legs,root", or a list of them) -> (F,) bool feature mask. Names are
    case-insensitive; ``_`` and spaces count as ``-``. Raises KeyframeError naming ``what`` and the bad name."""
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    groups = joint_groups(skeleton, layout)
    by_name = {_norm(n): j for j, n in enumerate(skeleton.names)}
    slot = {j: k for k, j in enumerate(layout.feature_joints)}
    mask = np.zeros(layout.feature_dim, dtype=bool)
    if not [i for i in items if str(i).strip()]:
        raise KeyframeError(f"{what}: no joint group given", param=what)
    for item in items:
        key = _norm(item)
        if not key:
            continue
        if key == ROOT_POSITION and ROOT_POSITION in groups:
            mask[:3] = True
            continue
        if key in groups:
            joints = groups[key]
        elif key in by_name:
            j = by_name[key]
            if j not in slot:
                raise KeyframeError(f"{what}: joint {quote(skeleton.names[j])} does not move in this model's data, "
                                    "so it cannot be keyed", param=what)
            joints = (j,)
        else:
            raise KeyframeError(f"{what}: unknown joint group {quote(item)}; groups: {', '.join(groups)} "
                                "(or a joint name)", param=what)
        for j in joints:
            k = slot[j]
            mask[3 + 6 * k:9 + 6 * k] = True
            if j == layout.trajectory_joint:
                mask[:3] = True
    return mask


def parse_joints_spec(text, what: str = "--joints") -> dict[int, str]:
    """"40:legs,root;45-47:arms" -> {40: "legs,root", 45: "arms", 46: "arms", 47: "arms"}: FRAMES:GROUPS items
    separated by ';' (or given as a list), FRAMES a frame or a range a-b. KeyframeError naming ``what``."""
    items = [text] if isinstance(text, str) else list(text)
    out: dict[int, str] = {}
    for chunk in items:
        for part in filter(None, (p.strip() for p in str(chunk).split(";"))):
            frames, sep, groups = part.partition(":")
            m = re.fullmatch(r"\s*(\d{1,7})\s*(?:-\s*(\d{1,7})\s*)?", frames)
            if not sep or not m or not groups.strip():
                raise KeyframeError(f"{what}: cannot read {quote(part)}; expected FRAMES:GROUPS, e.g. 40:legs,root", param=what)
            lo = int(m.group(1))
            hi = int(m.group(2)) if m.group(2) else lo
            if hi < lo or hi - lo > 100_000:
                raise KeyframeError(f"{what}: bad frame range {quote(frames.strip())}", param=what)
            for f in range(lo, hi + 1):
                if f in out:
                    raise KeyframeError(f"{what}: frame {f} is given twice", param=what)
                out[f] = groups.strip()
    return out


def key_feature_mask(skeleton, layout: FeatureLayout, at, joints, what: str = "joints") -> np.ndarray:
    """(K, F) bool: the feature dims each key pose constrains. ``joints``: None (every key a whole pose); a
    (K, J) bool array, row i the joints keyed at ``at[i]`` (the trajectory joint's column keys its position and
    rotation); or {frame: groups} (``resolve_joints``), frames not listed staying whole poses."""
    at = [int(a) for a in at]
    K, F, J = len(at), layout.feature_dim, skeleton.num_joints
    full = np.ones((K, F), dtype=bool)
    if joints is None:
        return full
    if isinstance(joints, dict):
        row = {a: i for i, a in enumerate(at)}
        out = full.copy()
        for frame, spec in joints.items():
            try:
                f = int(frame)
            except (TypeError, ValueError):
                raise KeyframeError(f"{what}: {quote(frame)} is not a frame number", param=what) from None
            if f not in row:
                raise KeyframeError(f"{what}: frame {f} is not a key frame (key frames: "
                                    f"{_frames_text(sorted(at))})", param=what)
            out[row[f]] = resolve_joints(spec, skeleton, layout, f"{what}: frame {f}")
        return out
    mask = np.asarray(joints)
    if mask.dtype != bool or mask.shape != (K, J):
        raise KeyframeError(f"{what}: expected a ({K}, {J}) boolean mask (key poses x joints), got "
                            f"{mask.dtype} {tuple(mask.shape)}", param=what)
    slot = {j: k for k, j in enumerate(layout.feature_joints)}
    out = np.zeros((K, F), dtype=bool)
    for j in range(J):
        if j in slot:
            k = slot[j]
            out[:, 3 + 6 * k:9 + 6 * k] = mask[:, j, None]
            if j == layout.trajectory_joint:
                out[:, :3] = mask[:, j, None]
    return out  # a static joint (outside the features) has nothing to constrain or generate


def _frames_text(frames) -> str:
    text = ",".join(str(f) for f in frames[:12])
    return text + (",..." if len(frames) > 12 else "")


def feature_joint_mask(dims: np.ndarray, skeleton, layout: FeatureLayout) -> np.ndarray:
    """(..., F) dims -> (..., J) joints whose rotation is constrained (trajectory joint: position and rotation)."""
    dims = np.asarray(dims)
    out = np.zeros((*dims.shape[:-1], skeleton.num_joints), dtype=bool)
    for k, j in enumerate(layout.feature_joints):
        out[..., j] = dims[..., 3 + 6 * k:9 + 6 * k].all(-1)
        if j == layout.trajectory_joint:
            out[..., j] &= dims[..., :3].all(-1)
    return out


# --------------------------------------------------------------------------------------- root paths

@dataclass(frozen=True)
class RootPath:
    """The trajectory joint's ground trajectory: output ``frames`` (K,) at the model's rate, world ``xz`` (K, 2)
    in the motion's units, optional world facing ``yaw`` (K,) in radians about +Y (0 = facing +Z; NaN = free)."""

    frames: np.ndarray
    xz: np.ndarray
    yaw: np.ndarray | None = None

    def __post_init__(self):
        f = np.asarray(self.frames)
        if f.ndim != 1 or np.asarray(self.xz).shape != (len(f), 2) or (
                self.yaw is not None and np.asarray(self.yaw).shape != (len(f),)):
            raise KeyframeError(f"path: frames (K,), xz (K, 2) and yaw (K,) must agree, got {f.shape}, "
                                f"{np.asarray(self.xz).shape}, {None if self.yaw is None else np.asarray(self.yaw).shape}", param="path")
        if len(f) == 0:
            raise KeyframeError("path: no frame given", param="path")
        if (f < 0).any():
            raise KeyframeError(f"path: frame {int(f.min())} is negative", param="path")
        values, counts = np.unique(f, return_counts=True)
        if (counts > 1).any():
            raise KeyframeError(f"path: frame {int(values[np.argmax(counts > 1)])} is given twice", param="path")
        if not np.isfinite(self.xz).all() or np.abs(self.xz).max() > 1e7:
            raise KeyframeError("path: x and z must be finite and within 1e7", param="path")


MAX_PATH_BYTES = 16 * 1024 * 1024


def read_path_csv(path) -> RootPath:
    """A path file: one ``frame, x, z[, yaw]`` row per line (commas or whitespace; an optional header line; ``#``
    comments); frames are output frames at the model's rate, x and z in the motion's units (world coordinates
    of the clip or poses), yaw in degrees about +Y (0 = facing +Z). All rows have the yaw column or none do.
    Raises KinetweenError naming the file and line."""
    from kinetween.fileio import read_bytes_limited

    try:
        text = read_bytes_limited(path, MAX_PATH_BYTES, "path file").decode("utf-8")
    except OSError as err:
        raise KinetweenError(f"{path}: cannot read the path file ({err.strerror or err})") from None
    except UnicodeDecodeError as err:
        raise KinetweenError(f"{path}: not a CSV path file (not UTF-8 text: byte {err.start})") from None
    rows, width, seen = [], None, set()
    for n, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c for c in re.split(r"[,\s;]+", line) if c]
        if not rows and width is None and cells and not _is_number(cells[0]):
            if [_norm(c) for c in cells] not in (["frame", "x", "z"], ["frame", "x", "z", "yaw"]):
                raise KinetweenError(f"{path}:{n}: header must be frame,x,z[,yaw], got {quote(line)}")
            width = len(cells)
            continue
        if len(cells) not in (3, 4):
            raise KinetweenError(f"{path}:{n}: expected 3 or 4 values (frame, x, z[, yaw]), got {len(cells)}")
        if width is not None and len(cells) != width:
            raise KinetweenError(f"{path}:{n}: expected {width} values like the lines before, got {len(cells)}")
        width = len(cells)
        if not re.fullmatch(r"\d{1,7}", cells[0]):
            raise KinetweenError(f"{path}:{n}: frame must be a non-negative integer, got {quote(cells[0])}")
        try:
            values = [float(c) for c in cells[1:]]
        except ValueError:
            bad = next(c for c in cells[1:] if not _is_number(c))
            raise KinetweenError(f"{path}:{n}: not a number: {quote(bad)}") from None
        if not all(math.isfinite(v) and abs(v) <= 1e7 for v in values):
            raise KinetweenError(f"{path}:{n}: values must be finite and within 1e7, got {quote(line)}")
        frame = int(cells[0])
        if frame in seen:
            raise KinetweenError(f"{path}:{n}: frame {frame} is given twice")
        seen.add(frame)
        rows.append((frame, *values))
    if not rows:
        raise KinetweenError(f"{path}: no path rows (expected lines of frame, x, z[, yaw])")
    a = np.asarray(rows, dtype=np.float64)
    yaw = np.deg2rad(a[:, 3]) if width == 4 else None
    return RootPath(a[:, 0].astype(np.int64), a[:, 1:3].copy(), yaw)


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def path_from_motion(motion, layout: FeatureLayout, fps: float, *, facing: bool = True,
                     length: int | None = None) -> RootPath:
    """The trajectory joint's ground path (and facing) of a clip, resampled to ``fps``: output frame i is the
    clip's time i / fps; at most ``length`` frames."""
    from kinetween.data.features import facing_yaw
    from kinetween.data.kinematics import forward_kinematics

    m = motion.resample(fps) if abs(motion.fps - fps) > 1e-9 else motion
    if length is not None:
        m = m.slice(0, min(length, m.num_frames))
    g_rot, g_pos = forward_kinematics(m.local_rotations, m.local_positions, m.skeleton.parents)
    traj = layout.trajectory_joint
    yaw = facing_yaw(g_pos, g_rot[:, traj], layout) if facing else None
    return RootPath(np.arange(m.num_frames), g_pos[:, traj][:, [0, 2]].copy(), yaw)


def path_in_frame(path: RootPath, frame) -> tuple[np.ndarray, np.ndarray | None]:
    """World path -> (xz (K, 2), yaw (K,) or None) in the canonical frame ``frame`` (features.CanonicalFrame)."""
    yaw0, origin = float(frame.yaw), np.asarray(frame.origin, dtype=np.float64)
    c, s = math.cos(-yaw0), math.sin(-yaw0)
    d = np.asarray(path.xz, dtype=np.float64) - origin[[0, 2]]
    xz = np.stack([c * d[:, 0] + s * d[:, 1], c * d[:, 1] - s * d[:, 0]], axis=1)
    yaw = None if path.yaw is None else wrap_angle(np.asarray(path.yaw, dtype=np.float64) - yaw0)
    return xz, yaw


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
