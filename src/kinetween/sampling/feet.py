"""Planted feet: foot contacts detected on a motion, and foot locking with analytic two-bone IK.

Contacts (``foot_contacts``): a foot is planted in a frame when its lowest point (ankle or toe) is below
``height_cm`` (5 cm) above the ground plane (y = 0), as ``evaluation.metrics.foot_skating_ratio`` measures, and that
point moves horizontally slower than ``speed_mps`` (1 m/s) — the two quantities the foot-skate metric thresholds
(it counts a low foot faster than 0.5 m/s as skating). One-frame gaps in a contact are filled and one-frame
contacts dropped. The defaults were chosen on the validation split (``benchmarks/constraints.py --contact-sweep``):
a faster threshold locks more sliding but moves feet the model had rightly lifted (L2P +8-11% at 1.5-2 m/s
against +1.6% at 1 m/s).

Locking (``fix_feet``): in each contact the toe's ground position is held at an anchor — the mean of its
positions over the contact, or, where key frames fall inside the contact, a line through the key poses' own
positions, so keys need no change — and the displacement is faded in and out over ``blend`` frames on either
side (smoothstep). The foot is moved rigidly (its global rotation is kept) and the leg chain hip-knee-ankle is
solved with analytic two-bone IK (``two_bone_ik``): bone lengths are untouched (only rotations change), the
knee stays in its own bending plane, and a target out of reach is approached as far as the leg allows. Frames in
``protect`` (key poses) are never changed, and the fade reaches zero at them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinetween.data.features import FeatureLayout, find_hip_joints
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion
from kinetween.data.rotations import axis_angle_to_rotmat, rotmat_to_quat
from kinetween.errors import KinetweenError

UP = 1  # Y up, as the BVH data


@dataclass(frozen=True)
class LegChain:
    """Joint indices of one leg: hip (upper leg), knee, ankle and toe (None when the ankle is the last joint)."""

    hip: int
    knee: int
    ankle: int
    toe: int | None

    @property
    def joints(self) -> tuple[int, ...]:
        return (self.hip, self.knee, self.ankle) + ((self.toe,) if self.toe is not None else ())


def leg_chains(skeleton, layout: FeatureLayout | None = None) -> list[LegChain]:
    """(left, right) leg chains from the hip joints the layout (or the joint names) names: the knee is the hip's
    child, the ankle the knee's, the toe the ankle's first child if any. KinetweenError when there is none."""
    hips = layout.hip_joints if layout is not None and layout.hip_joints else find_hip_joints(skeleton.names)
    if hips is None:
        raise KinetweenError("fix feet: cannot find the legs (no left/right upper-leg joints by name)")
    chains = []
    for h in hips:
        knee = skeleton.children(h)
        ankle = skeleton.children(knee[0]) if knee else []
        if not knee or not ankle:
            raise KinetweenError(f"fix feet: leg {skeleton.names[h]!r} has no knee and ankle below it")
        toe = skeleton.children(ankle[0])
        chains.append(LegChain(h, knee[0], ankle[0], toe[0] if toe else None))
    return chains


def _segments(flags: np.ndarray) -> list[tuple[int, int]]:
    """(T,) bool -> [(first, last)] of each run of True."""
    d = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def _ground_speed(p: np.ndarray, fps: float) -> np.ndarray:
    """(T, 3) -> (T,) horizontal speed per second, central differences (one-sided at the ends)."""
    h = p[:, [a for a in range(3) if a != UP]]
    if len(h) < 2:
        return np.zeros(len(h))
    v = np.gradient(h, axis=0)
    return np.linalg.norm(v, axis=1) * fps


def foot_contacts(motion: Motion, layout: FeatureLayout | None = None, *, height_cm: float = 5.0,
                  speed_mps: float = 1.0, unit_to_m: float = 0.01, ground: float = 0.0) -> np.ndarray:
    """(T, legs) bool: the frames in which each foot is planted (module docstring)."""
    chains = leg_chains(motion.skeleton, layout)
    _, g = forward_kinematics(motion.local_rotations, motion.local_positions, motion.skeleton.parents)
    out = np.zeros((motion.num_frames, len(chains)), dtype=bool)
    for i, c in enumerate(chains):
        pts = [c.ankle] + ([c.toe] if c.toe is not None else [])
        heights = g[:, pts, UP] - ground  # (T, P)
        low_pt = np.argmin(heights, axis=1)
        low = heights.min(axis=1) * unit_to_m < height_cm / 100.0
        speed = np.stack([_ground_speed(g[:, j], motion.fps) for j in pts], axis=1)
        slow = speed[np.arange(len(speed)), low_pt] * unit_to_m < speed_mps
        flags = low & slow
        for a, b in _segments(~flags):  # fill one-frame gaps
            if b == a and 0 < a < len(flags) - 1:
                flags[a] = True
        for a, b in _segments(flags):  # drop one-frame contacts
            if a == b:
                flags[a] = False
        out[:, i] = flags
    return out


def _hinge_normal(g_rot, g_pos, c: LegChain) -> np.ndarray:
    """(T, 3) the normal of each frame's leg plane (thigh x shin); where the leg is almost straight, the mean
    normal of the bent frames expressed in the hip joint's frame (the knee's hinge axis, estimated)."""
    a, b, k = g_pos[:, c.hip], g_pos[:, c.knee], g_pos[:, c.ankle]
    n = np.cross(b - a, k - b)
    size = np.linalg.norm(n, axis=1)
    scale = np.linalg.norm(b - a, axis=1) * np.linalg.norm(k - b, axis=1) + 1e-12
    bent = size / scale > 0.05  # sin of the knee angle
    local = np.einsum("tji,tj->ti", g_rot[:, c.hip], n / np.maximum(size, 1e-12)[:, None])
    if bent.any():
        mean = local[bent].mean(axis=0)
    else:
        mean = np.array([1.0, 0.0, 0.0])
    mean = mean / max(np.linalg.norm(mean), 1e-12)
    fallback = np.einsum("tij,j->ti", g_rot[:, c.hip], mean)
    return np.where(bent[:, None], n / np.maximum(size, 1e-12)[:, None], fallback)


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def two_bone_ik(a, b, c, target, normal):
    """Analytic two-bone IK, batched: hip ``a``, knee ``b``, ankle ``c``, ``target`` (N, 3) and the leg plane's
    ``normal`` (N, 3) -> world rotations (R_hip, R_knee) (N, 3, 3) to apply (pre-multiply) to the hip's and the
    knee's global rotations, and the ankle position reached (N, 3).

    The thigh keeps its length l1 and the shin l2; the ankle goes to the target (or as near as |l1 - l2|..l1 + l2
    allows), the knee stays in a plane with the old plane's normal (turned minimally toward the new direction)."""
    l1 = np.linalg.norm(b - a, axis=1)
    l2 = np.linalg.norm(c - b, axis=1)
    dv = target - a
    d = np.clip(np.linalg.norm(dv, axis=1), np.abs(l1 - l2) + 1e-6 * (l1 + l2), (l1 + l2) * (1 - 1e-6))
    u = _unit(dv)
    n = _unit(normal - np.sum(normal * u, axis=1, keepdims=True) * u)
    v = np.cross(u, n)  # the knee's side of the line hip -> ankle
    cos_a = np.clip((l1 ** 2 + d ** 2 - l2 ** 2) / (2 * l1 * d), -1.0, 1.0)
    b_new = a + l1[:, None] * (cos_a[:, None] * u + np.sqrt(1 - cos_a ** 2)[:, None] * v)
    c_new = a + d[:, None] * u

    def frame(e1, e3):  # columns e1, e3 x e1, e3 with e3 made orthogonal to e1
        e1 = _unit(e1)
        e3 = _unit(e3 - np.sum(e3 * e1, axis=1, keepdims=True) * e1)
        return np.stack([e1, np.cross(e3, e1), e3], axis=2)

    old_n = _unit(normal)
    R_hip = frame(b_new - a, n) @ np.swapaxes(frame(b - a, old_n), 1, 2)
    s1 = np.einsum("nij,nj->ni", R_hip, c - b)
    s2 = c_new - b_new
    angle = np.arctan2(np.sum(np.cross(s1, s2) * n, axis=1), np.sum(s1 * s2, axis=1))
    R_knee = axis_angle_to_rotmat(n * angle[:, None])
    return R_hip, R_knee, c_new


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _lock_offsets(p: np.ndarray, contact: np.ndarray, protect: np.ndarray, blend: int) -> np.ndarray:
    """Ground displacement (T, 3) that holds the foot point ``p`` (T, 3) still in each contact, faded out over
    ``blend`` frames, zero on protected frames and fading to zero toward protected frames outside contacts."""
    T = len(p)
    disp = np.zeros((T, 3))
    weight = np.zeros(T)
    horiz = [a for a in range(3) if a != UP]
    for a, b in _segments(contact):
        frames = np.arange(a, b + 1)
        keys = frames[protect[frames]]
        anchor = np.zeros((len(frames), 3))
        if len(keys):  # through the key poses' own ground positions
            for ax in horiz:
                anchor[:, ax] = np.interp(frames, keys, p[keys, ax])
        else:
            anchor[:, horiz] = p[frames][:, horiz].mean(axis=0)
        seg = np.zeros((len(frames), 3))
        seg[:, horiz] = anchor[:, horiz] - p[frames][:, horiz]
        disp[frames], weight[frames] = seg, 1.0
        for k in range(1, blend + 1):  # fade the end displacements out, where no other contact holds the foot
            w = _smoothstep(1 - k / (blend + 1))
            for t, src in ((a - k, 0), (b + k, -1)):
                if 0 <= t < T and not contact[t] and w > weight[t]:
                    disp[t], weight[t] = seg[src], w
    # toward protected frames outside contacts the lock fades to zero (keys inside a contact anchor it instead)
    free_keys = np.flatnonzero(protect & ~contact)
    if len(free_keys):
        dist = np.abs(np.arange(T)[:, None] - free_keys[None, :]).min(axis=1)
        weight = weight * _smoothstep(dist / (blend + 1))
    weight[protect] = 0.0
    return disp * weight[:, None]


def fix_feet(motion: Motion, layout: FeatureLayout | None = None, protect=None, *, blend: int = 3,
             height_cm: float = 5.0, speed_mps: float = 1.0, unit_to_m: float = 0.01, ground: float = 0.0) -> Motion:
    """The motion with planted feet locked (module docstring). ``protect``: (T,) or (T, legs) bool, frames (per
    leg) that must stay exactly as they are (key poses), or None. Only the hip, knee and ankle rotations of the
    legs change."""
    chains = leg_chains(motion.skeleton, layout)
    T = motion.num_frames
    prot = np.zeros((T, len(chains)), dtype=bool) if protect is None else np.asarray(protect, dtype=bool)
    if prot.ndim == 1:
        prot = np.repeat(prot[:, None], len(chains), axis=1)
    if prot.shape != (T, len(chains)):
        raise KinetweenError(f"fix feet: protect must be ({T},) or ({T}, {len(chains)}), got {prot.shape}")
    contacts = foot_contacts(motion, layout, height_cm=height_cm, speed_mps=speed_mps, unit_to_m=unit_to_m,
                             ground=ground)
    parents = motion.skeleton.parents
    rot, pos = motion.local_rotations.copy(), motion.local_positions
    g_rot, g_pos = forward_kinematics(rot, pos, parents)
    for i, c in enumerate(chains):
        point = c.toe if c.toe is not None else c.ankle
        offset = _lock_offsets(g_pos[:, point], contacts[:, i], prot[:, i], blend)
        sel = np.flatnonzero(np.linalg.norm(offset, axis=1) > 1e-9)
        if not len(sel):
            continue
        normal = _hinge_normal(g_rot, g_pos, c)[sel]
        a, b, k = g_pos[sel, c.hip], g_pos[sel, c.knee], g_pos[sel, c.ankle]
        R_hip, R_knee, _ = two_bone_ik(a, b, k, k + offset[sel], normal)
        G_hip = R_hip @ g_rot[sel, c.hip]
        G_knee = R_knee @ R_hip @ g_rot[sel, c.knee]
        G_parent = g_rot[sel, parents[c.hip]]
        local_hip = np.swapaxes(G_parent, 1, 2) @ G_hip
        local_knee = np.swapaxes(G_hip, 1, 2) @ G_knee
        local_ankle = np.swapaxes(G_knee, 1, 2) @ g_rot[sel, c.ankle]  # the foot keeps its global rotation
        rot[sel, c.hip] = rotmat_to_quat(local_hip)
        rot[sel, c.knee] = rotmat_to_quat(local_knee)
        rot[sel, c.ankle] = rotmat_to_quat(local_ankle)
    return Motion(motion.skeleton, motion.fps, rot, pos.copy())


def protected_frames(skeleton, layout: FeatureLayout, frames, key_dims: np.ndarray, length: int) -> np.ndarray:
    """(length, legs) bool: whole key frames for every leg; a partial key for the legs whose hip, knee or ankle
    it constrains. ``frames`` (K,) output frames, ``key_dims`` (K, F) their constrained feature dims."""
    chains = leg_chains(skeleton, layout)
    slot = {j: k for k, j in enumerate(layout.feature_joints)}
    out = np.zeros((length, len(chains)), dtype=bool)
    for f, dims in zip(frames, key_dims):
        for i, c in enumerate(chains):
            keyed = [dims[3 + 6 * slot[j]:9 + 6 * slot[j]].any() for j in (c.hip, c.knee, c.ankle) if j in slot]
            out[f, i] = bool(dims.all() or any(keyed))
    return out
