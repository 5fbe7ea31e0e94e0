"""Partial key poses: which joints a key pose constrains, as feature dims.

Named joint groups come from the skeleton's joint names (``joint_groups``: legs, arms, root, ...); a group or
joint list ("legs,root") becomes a (F,) feature mask (``resolve_joints``); ``--joints`` text
("40:legs,root;45-47:arms") becomes {frame: groups} (``parse_joints_spec``); and ``key_feature_mask`` gives the
(K, F) dims every key pose constrains, ``feature_joint_mask`` the joints back from dims. How the constrained dims
are then imposed while sampling is ``sampling/constraints.py``.
"""

from __future__ import annotations

import re

import numpy as np

from kinetween.data.features import FeatureLayout, body_subtree, find_hip_joints
from kinetween.errors import KeyframeError, quote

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
